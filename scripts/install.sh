#!/usr/bin/env bash
# Install WCD and everything it needs on a fresh Debian machine with Python 3.11.
#   bash scripts/install.sh          the library, the simulator and the server
#   bash scripts/install.sh --dev    the same plus the test and lint tools
set -euo pipefail
cd "$(dirname "$0")/.."

extras="sim,serve,report"
[ "${1:-}" = "--dev" ] && extras="dev"

# Headless MuJoCo rendering: EGL (Mesa) first, OSMesa as the fallback.
debs="libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6"
missing=$(for p in $debs; do dpkg -s "$p" >/dev/null 2>&1 || echo "$p"; done)
if [ -n "$missing" ]; then
  if [ "$(id -u)" = 0 ]; then
    apt-get update -qq && apt-get install -y -qq $missing >/dev/null
  else
    echo "install.sh: missing Debian packages (run as root or install them): $missing" >&2
    exit 1
  fi
fi

# torch first and exactly: a looser requirement would pull a multi-GB CUDA build.
python3 -m pip install -q torch==2.13.0
python3 -m pip install -q -e ".[${extras}]"
