#!/usr/bin/env bash
# The full test suite on wcd's numpy floor (numpy 1.26), in a venv of its own on CI's Python
# (the main interpreter has numpy 2; its editable install of wcd is left as it is).
#   bash scripts/test_numpy126.sh              pytest -q -m "not slow" -x
#   bash scripts/test_numpy126.sh tests/data   any pytest arguments instead
# The venv is kept in ${WCD_CHECK_CACHE:-~/.cache/wcd-check}/numpy126 and reused. Takes 5 to 8
# minutes on 2 cores; not part of .ci/run.
set -euo pipefail
cd "$(dirname "$0")/.."
venv=${WCD_CHECK_CACHE:-$HOME/.cache/wcd-check}/numpy126
[ -x "$venv/bin/python" ] || python3 -m venv "$venv"
# torch first (the CPU build of constraints/ci.txt), then wcd with the oldest numpy it allows
"$venv/bin/python" -m pip install -q -c constraints/ci.txt torch
"$venv/bin/python" -m pip install -q -c constraints/ci.txt -e '.[dev]' 'numpy==1.26.*'
"$venv/bin/python" -c 'import numpy, pyarrow; print("numpy", numpy.__version__, "pyarrow", pyarrow.__version__)'
[ $# -gt 0 ] || set -- -q -m "not slow" -x
exec nice -n 10 "$venv/bin/python" -m pytest -p no:cacheprovider "$@"
