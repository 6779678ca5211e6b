#!/usr/bin/env bash
# WCD from LeRobot 0.6.1's own commands: lerobot-eval with --policy.type=wcd (the plugin in
# packages/lerobot-policy-wcd) on --env.type=wcd_metaworld, Base and WCD, one episode each, and
# WCD over a LeRobot LingBot-VA checkpoint folder (a tiny random one); the tests that need
# LeRobot (wcd's LingBot-VA adapter against LeRobot's own loop, the plugin over a checkpoint).
#
#   bash scripts/check_lerobot_eval.sh            builds or reuses the venv, then checks
#   WCD_LEROBOT_VENV=/path/venv bash scripts/check_lerobot_eval.sh
#
# LeRobot 0.6 needs Python >= 3.12, and torch from the package registry for it (this machine's
# local CPU wheel is for 3.11 only): the venv (${WCD_LEROBOT_VENV:-~/.cache/wcd-check/
# lerobot-0.6.1}, about 6 GB) takes about 3 minutes to build cold (torch 90 s, LeRobot 70 s
# here) and is reused after. Not part of CI. One PASS/FAIL line per check; exits 1 on a FAIL.
set -uo pipefail
cd "$(dirname "$0")/.."
root=$PWD
venv=${WCD_LEROBOT_VENV:-$HOME/.cache/wcd-check/lerobot-0.6.1}
out=$(mktemp -d "${TMPDIR:-/tmp}/wcd-lerobot-eval.XXXXXX")
failures=0

result() { # name ok(0/1) detail [log]
  if [ "$2" = 0 ]; then
    echo "PASS $1 $3"
  else
    echo "FAIL $1 $3"
    failures=$((failures + 1))
    [ -n "${4:-}" ] && tail -n 20 "$4" | sed 's/^/    | /'
  fi
}

py312=$(ls -d /root/.pyenv/versions/3.12*/bin/python3.12 2>/dev/null | head -n 1)
py312=${py312:-$(command -v python3.12)}
start=$(date +%s)
if ! "$venv/bin/python" -c 'import lerobot, diffusers' >/dev/null 2>&1; then  # lingbot-va's extra too
  {
    "$py312" -m venv "$venv" &&
      "$venv/bin/python" -m pip install -q --upgrade pip &&
      "$venv/bin/python" -m pip install -q "torch==2.11.*" &&
      "$venv/bin/python" -m pip install -q "lerobot[metaworld,lingbot-va]==0.6.1"
  } >"$out/venv.log" 2>&1
  result venv $? "built $venv in $(($(date +%s) - start)) s" "$out/venv.log"
fi
# this checkout's wcd next to LeRobot (its metaworld 3.0.0 kept; mujoco below 3.17)
"$venv/bin/python" -m pip install -q -e packages/wcd-client -e ".[sim,serve]" \
  -e packages/lerobot-policy-wcd >"$out/install.log" 2>&1
result install $? "wcd and lerobot_policy_wcd into $venv ($(($(date +%s) - start)) s so far)" \
  "$out/install.log"
versions=$("$venv/bin/python" -c '
import importlib.metadata as md
print(", ".join(f"{n} {md.version(n)}" for n in ("lerobot", "metaworld", "mujoco", "torch")))')
"$venv/bin/python" - >"$out/registry.log" 2>&1 <<'PY'
from lerobot.configs.policies import PreTrainedConfig
from lerobot.envs.configs import EnvConfig
from lerobot.utils.import_utils import register_third_party_plugins

register_third_party_plugins()  # what lerobot-eval does at start-up
assert "wcd" in PreTrainedConfig.get_known_choices(), PreTrainedConfig.get_known_choices()
assert "wcd_metaworld" in EnvConfig.get_known_choices(), EnvConfig.get_known_choices()
PY
result plugin $? "LeRobot discovers --policy.type=wcd and --env.type=wcd_metaworld ($versions)" \
  "$out/registry.log"

# the adapter over LeRobot's LingBot-VA against LeRobot's own loop, and the plugin's planner side
"$venv/bin/python" -m pip install -q pytest >"$out/pytest-install.log" 2>&1
"$venv/bin/python" -m pytest -q -p no:cacheprovider tests/wam/test_lingbot_lerobot.py \
  tests/lerobot_policy_wcd >"$out/pytest.log" 2>&1
ok=$?
if grep -q skipped "$out/pytest.log"; then ok=1; fi  # LeRobot is there: nothing may skip
result tests $ok "$(tail -n 1 "$out/pytest.log")" "$out/pytest.log"

for variant in base wcd; do
  n=4
  [ $variant = base ] && n=1
  "$venv/bin/lerobot-eval" --policy.type=wcd --policy.n_candidates=$n --policy.device=cpu \
    --env.type=wcd_metaworld --env.task=drawer-close --env.scene=hard --env.max_steps=120 \
    --eval.batch_size=1 --eval.n_episodes=1 --eval.use_async_envs=false --seed=7 \
    --output_dir="$out/$variant" >"$out/$variant.log" 2>&1
  ok=$?
  detail=""
  if [ $ok = 0 ]; then
    detail=$("$venv/bin/python" - "$out/$variant/eval_info.json" <<'PY'
import json, sys
info = json.load(open(sys.argv[1]))
overall = info["overall"]
assert overall["n_episodes"] == 1, overall
print(f"success {overall['pc_success']:.0f} %, {overall['eval_ep_s']:.1f} s per episode")
PY
    ) || ok=1
  fi
  result "eval-$variant" $ok "lerobot-eval --policy.n_candidates=$n, 1 episode: $detail" \
    "$out/$variant.log"
done

# the plugin over a LeRobot LingBot-VA checkpoint folder (a tiny random one, saved by LeRobot's
# own save_pretrained with its postprocessor and a local wan_pretrained_path; no download)
"$venv/bin/python" -c "
import sys; from pathlib import Path
sys.path.insert(0, '.')
from tests.lerobot_policy_wcd.test_lingbot_checkpoint import save_tiny_checkpoint
print(save_tiny_checkpoint(Path(sys.argv[1])))" "$out/lingbot" >"$out/lingbot-save.log" 2>&1
ok=$?
if [ $ok = 0 ]; then
  "$venv/bin/lerobot-eval" --policy.type=wcd --policy.backbone="$out/lingbot/ckpt" \
    --policy.n_candidates=2 --policy.device=cpu --env.type=wcd_metaworld --env.task=drawer-close \
    --env.scene=easy --env.max_steps=40 --eval.batch_size=1 --eval.n_episodes=1 \
    --eval.use_async_envs=false --seed=7 --output_dir="$out/lingbot-eval" \
    >"$out/lingbot-eval.log" 2>&1
  ok=$?
fi
detail=""
[ $ok = 0 ] && detail=$("$venv/bin/python" -c "
import json, sys
o = json.load(open(sys.argv[1]))['overall']
assert o['n_episodes'] == 1, o
print(f'{o[\"eval_ep_s\"]:.1f} s per episode')" "$out/lingbot-eval/eval_info.json") || ok=1
result eval-lingbot $ok "lerobot-eval --policy.backbone=<LingBot-VA checkpoint>, 1 episode: $detail" \
  "$out/lingbot-eval.log"

rm -rf "$out"
if [ $failures -gt 0 ]; then
  echo "check_lerobot_eval: $failures check(s) failed"
  exit 1
fi
echo "check_lerobot_eval: every check passed"
