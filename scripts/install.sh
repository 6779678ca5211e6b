#!/usr/bin/env bash
# Install WCD and everything it needs on a fresh Debian machine (CI uses Python 3.11; wcd
# supports 3.10 and newer, see docs/install.md).
#   bash scripts/install.sh          the library, the simulator and the server
#   bash scripts/install.sh --dev    the same plus the test and lint tools and Ray
# The exact versions come from constraints/ci.txt; pyproject.toml itself only states ranges.
set -euo pipefail
cd "$(dirname "$0")/.."

extras="sim,serve,report"
[ "${1:-}" = "--dev" ] && extras="dev"
constraints=constraints/ci.txt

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

# torch first, the CPU build the constraints pin: wcd's range alone would let pip take PyPI's
# multi-GB CUDA build. With it installed, the second command installs no other torch.
if ! python3 -m pip install -q -c "$constraints" torch; then
  echo "install.sh: no CPU build of torch found; add PyTorch's CPU index and run again:" >&2
  echo "  PIP_EXTRA_INDEX_URL=https://download.pytorch.org/whl/cpu bash scripts/install.sh" >&2
  exit 1
fi
# the robot side's distribution (packages/wcd-client), which wcd depends on: installed first, so
# that pip takes this checkout's and does not look for it in the index
python3 -m pip install -q -c "$constraints" -e packages/wcd-client
python3 -m pip install -q -c "$constraints" -e ".[${extras}]"
# the LeRobot plugin's planner side is tested without LeRobot (its own distribution)
if [ "${1:-}" = "--dev" ]; then
  python3 -m pip install -q -c "$constraints" -e packages/lerobot-policy-wcd
fi
