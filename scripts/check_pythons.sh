#!/usr/bin/env bash
# wcd on the Pythons it supports besides CI's 3.11, and next to LingBot-VA. For each version:
#   syntax    every file of src/ and tests/ compiles
#   resolve   PyPI has torch wheels for this Python at wcd's torch floor, and pip's resolver
#             accepts wcd with every extra next to that torch (a dry run)
#   client    in a venv without torch and without wcd: packages/wcd-client installs with its
#             dependencies, brings no torch, imports, and the tests marked torch_free pass
# and once:
#   lingbot   wcd[serve,lingbot,sim] resolves in LingBot-VA's documented environment
#             (Python 3.10, constraints/lingbot-va.txt: torch 2.9.0, numpy < 2)
#   lerobot   wcd[sim,serve] and lerobot[metaworld,lingbot-va]==0.6.1 resolve together
#             (Python 3.12, LeRobot 0.6's floor; its metaworld 3.0.0 pin is kept)
# One PASS/FAIL line per version and check; exits 1 if any check failed.
#
# The resolver runs next to an installed torch: this registry serves no wheel metadata of its
# own (PEP 658), so a dry run that has to choose a torch downloads the whole wheel (0.9 GB and
# more). The resolve venvs hold torch's metadata alone (a dist-info folder, no module): pip takes
# it as installed, as it takes the real torch of a user who installed it first. A download of a
# torch wheel all the same fails the check.
#
#   bash scripts/check_pythons.sh                       3.10, 3.12, 3.13 and LingBot-VA's env
#   WCD_CHECK_PYTHONS="3.12" bash scripts/check_pythons.sh
#
# The venvs are kept in ${WCD_CHECK_CACHE:-~/.cache/wcd-check} and reused; pip's own cache keeps
# the metadata. Interpreters are found as pythonX.Y or under pyenv's versions folder.
set -uo pipefail
cd "$(dirname "$0")/.."
root=$PWD
cache=${WCD_CHECK_CACHE:-$HOME/.cache/wcd-check}
versions=${WCD_CHECK_PYTHONS:-3.10 3.12 3.13}
logs=$(mktemp -d "${TMPDIR:-/tmp}/wcd-check.XXXXXX")
mkdir -p "$cache"
failures=0

result() { # check version ok(0/1) detail [log]
  if [ "$3" = 0 ]; then
    printf 'PASS %-5s %-8s %s\n' "$2" "$1" "$4"
  else
    printf 'FAIL %-5s %-8s %s\n' "$2" "$1" "$4"
    failures=$((failures + 1))
    [ -n "${5:-}" ] && tail -n 25 "$5" | sed 's/^/    | /'
  fi
}

find_python() { # X.Y -> the path of a working interpreter of that version
  local v=$1 p pyenv_root
  pyenv_root=$(pyenv root 2>/dev/null || echo "$HOME/.pyenv")
  for p in "$pyenv_root"/versions/"$v".*/bin/python"$v" "$(command -v "python$v")"; do
    # a pyenv shim exists for every installed version but runs only the active ones
    if [ -x "$p" ] && "$p" -c 'import sys, venv' >/dev/null 2>&1; then
      echo "$p"
      return 0
    fi
  done
  return 1
}

client_venv() { # X.Y python -> a venv without torch and without wcd, pip up to date
  local v=$1 py=$2 venv="$cache/py$v"
  if ! "$venv/bin/python" -c pass >/dev/null 2>&1; then
    rm -rf "$venv"
    "$py" -m venv "$venv" || return 1
  fi
  if [ ! -e "$venv/.pip-upgraded" ]; then
    # the bundled pip of older Pythons may fetch whole wheels where a new one reads metadata
    "$venv/bin/python" -m pip install -q --upgrade pip && touch "$venv/.pip-upgraded" || return 1
  fi
  # venvs made before the robot side had a distribution of its own hold wcd (--no-deps)
  if "$venv/bin/python" -c 'import wcd' >/dev/null 2>&1; then
    "$venv/bin/python" -m pip uninstall -q -y wcd || return 1
  fi
  echo "$venv"
}

resolve_venv() { # X.Y python torch-version -> a venv with pip and torch's metadata only
  local v=$1 py=$2 torch=$3 venv="$cache/py$1-resolve" site
  if ! "$venv/bin/python" -c pass >/dev/null 2>&1; then
    rm -rf "$venv"
    "$py" -m venv "$venv" || return 1
  fi
  if [ ! -e "$venv/.pip-upgraded" ]; then
    "$venv/bin/python" -m pip install -q --upgrade pip && touch "$venv/.pip-upgraded" || return 1
  fi
  site=$("$venv/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
  rm -rf "$site"/torch-*.dist-info
  mkdir -p "$site/torch-$torch.dist-info"
  printf 'Metadata-Version: 2.1\nName: torch\nVersion: %s\n' "$torch" \
    >"$site/torch-$torch.dist-info/METADATA"
  echo wcd-check >"$site/torch-$torch.dist-info/INSTALLER"
  : >"$site/torch-$torch.dist-info/RECORD"
  echo "$venv"
}

resolve() { # venv-python report log extras [pip args...]: a dry run next to the venv's torch
  local py=$1 report=$2 log=$3 extras=$4
  shift 4
  # wcd depends on wcd-client, which comes from this checkout as well
  "$py" -m pip install --dry-run --report "$report" "$@" "$root/packages/wcd-client" "$root[$extras]" \
    >"$log" 2>&1 || return 1
  # pip names what it downloads: a torch wheel (GBs) instead of its metadata fails the check
  if grep -E 'Downloading torch-[^ ]*\.whl( |$)' "$log" >/dev/null; then
    echo "pip downloaded a torch wheel, not only its metadata" >>"$log"
    return 1
  fi
}

versions_of() { # venv-python report names... -> "name version, ..." as resolved
  "$1" - "$2" "${@:3}" <<'EOF'
import json, sys
found = {i["metadata"]["name"].lower(): i["metadata"]["version"]
         for i in json.load(open(sys.argv[1]))["install"]}
print(", ".join(f"{n} {found.get(n, '-')}" for n in sys.argv[2:]))
EOF
}

# the torch floor, as pyproject.toml states it (read by CI's Python: tomllib is 3.11+)
torch_floor=$(python3 -c '
import re, tomllib
deps = tomllib.load(open("pyproject.toml", "rb"))["project"]["dependencies"]
floor = next(re.search(r">=\s*([\w.]+)", d).group(1) for d in deps if d.startswith("torch"))
print(floor + ".0" * (2 - floor.count(".")))  # as the index spells it: 2.9 -> 2.9.0')
mapfile -t torch_free_tests < <(grep -rl '^pytestmark = pytest.mark.torch_free' tests | sort)

for v in $versions; do
  log="$logs/$v"
  if ! py=$(find_python "$v"); then
    result python "$v" 1 "no python$v found (pyenv install $v, or set WCD_CHECK_PYTHONS)"
    continue
  fi

  "$py" - "$root" >"$log.syntax" 2>&1 <<'EOF'
import pathlib, sys
root = pathlib.Path(sys.argv[1])
files = sorted(p for d in ("src", "tests", "scripts") for p in (root / d).rglob("*.py"))
for p in files:
    compile(p.read_text(encoding="utf-8"), str(p), "exec")  # a SyntaxError names the file
print(len(files))
EOF
  result syntax "$v" $? "$(tail -n 1 "$log.syntax") files compile" "$log.syntax"

  if ! venv=$(client_venv "$v" "$py" 2>"$log.venv"); then
    result client "$v" 1 "could not make the venv $cache/py$v" "$log.venv"
    continue
  fi
  vpy="$venv/bin/python"

  # torch wheels for this Python at the floor (the index lists them; nothing is downloaded)
  "$vpy" -m pip index versions torch >"$log.index" 2>&1
  available=$(grep -m 1 '^Available versions:' "$log.index" | tr -d ',')
  newest=$(echo "$available" | awk '{print $3}')
  if ! echo "$available " | grep -q " $torch_floor "; then
    result resolve "$v" 1 "no torch $torch_floor wheel for Python $v" "$log.index"
  elif ! rpy=$(resolve_venv "$v" "$py" "$torch_floor" 2>"$log.venv")/bin/python; then
    result resolve "$v" 1 "could not make the venv $cache/py$v-resolve" "$log.venv"
  else
    resolve "$rpy" "$log.json" "$log.resolve" dev,lingbot
    ok=$?
    detail="wcd[dev,lingbot] next to torch $torch_floor (newest for $v: $newest)"
    [ $ok = 0 ] && detail="$detail: $(versions_of "$rpy" "$log.json" numpy pyarrow metaworld mujoco gymnasium ray transformers)"
    result resolve "$v" $ok "$detail" "$log.resolve"
  fi

  # the robot side's numpy floor where LingBot-VA's robot side runs (3.10, numpy < 2)
  numpy_cap=()
  [ "$v" = 3.10 ] && numpy_cap=("numpy<2")
  extra=(pytest)
  [ "$v" = 3.10 ] && extra+=("tomli>=2")
  {
    # with its dependencies (no --no-deps): they must bring neither torch nor wcd
    "$vpy" -m pip install -q -e "$root/packages/wcd-client" "${numpy_cap[@]}" "${extra[@]}" &&
      ! "$vpy" -c 'import torch' 2>/dev/null &&
      ! "$vpy" -c 'import wcd' 2>/dev/null &&
      "$vpy" -m pip check &&
      "$vpy" -c 'import numpy, wcd_client.client, wcd_client.loop, wcd_client.runtime, wcd_client.wire
from wcd_client import PolicyClient, run_remote_episode
print("numpy", numpy.__version__)' &&
      # the fresh-venv test (network) is this check itself
      "$vpy" -m pytest -q -p no:cacheprovider -m "torch_free and not network" "${torch_free_tests[@]}"
  } >"$log.client" 2>&1
  ok=$?
  summary=$(grep -E '^[0-9]+ passed' "$log.client" | tail -n 1)
  result client "$v" $ok "no torch, $(grep '^numpy ' "$log.client"): ${summary:-no test ran} (${#torch_free_tests[@]} files)" "$log.client"
done

# LingBot-VA's environment: Python 3.10, its torch and numpy (constraints/lingbot-va.txt)
log="$logs/lingbot"
lingbot_torch=$(sed -n 's/^torch==//p' constraints/lingbot-va.txt)
if py=$(find_python 3.10) && venv=$(resolve_venv 3.10 "$py" "$lingbot_torch" 2>"$log.venv"); then
  resolve "$venv/bin/python" "$log.json" "$log.resolve" serve,lingbot,sim -c constraints/lingbot-va.txt
  ok=$?
  detail="wcd[serve,lingbot,sim] next to torch $lingbot_torch, constraints/lingbot-va.txt"
  [ $ok = 0 ] && detail="$detail: $(versions_of "$venv/bin/python" "$log.json" numpy pyarrow transformers diffusers accelerate)"
  result lingbot 3.10 $ok "$detail" "$log.resolve"
else
  result lingbot 3.10 1 "no Python 3.10 venv" "$log.venv"
fi

# next to LeRobot 0.6 (Python >= 3.12; its extra pins metaworld 3.0.0, which must stay)
log="$logs/lerobot"
lerobot_spec="lerobot[metaworld,lingbot-va]==0.6.1"
# LeRobot 0.6.1 takes torch < 2.12, and its torchvision pins the torch it was built for
lerobot_torch=2.11.0
if py=$(find_python 3.12) && venv=$(resolve_venv 3.12 "$py" "$lerobot_torch" 2>"$log.venv"); then
  resolve "$venv/bin/python" "$log.json" "$log.resolve" sim,serve "$lerobot_spec"
  ok=$?
  detail="wcd[sim,serve] with $lerobot_spec next to torch $lerobot_torch"
  if [ $ok = 0 ]; then
    found=$(versions_of "$venv/bin/python" "$log.json" lerobot metaworld mujoco numpy pyarrow)
    detail="$detail: $found"
    if ! echo "$found" | grep -q 'metaworld 3.0.0'; then
      echo "LeRobot's metaworld pin was not kept: $found" >>"$log.resolve"
      ok=1
    fi
  fi
  result lerobot 3.12 $ok "$detail" "$log.resolve"
else
  result lerobot 3.12 1 "no Python 3.12 venv" "$log.venv"
fi

rm -rf "$logs"
if [ $failures -gt 0 ]; then
  echo "check_pythons: $failures check(s) failed"
  exit 1
fi
echo "check_pythons: every check passed"
