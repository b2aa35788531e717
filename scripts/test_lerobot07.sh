#!/usr/bin/env bash
# The LeRobot 0.7 tests in their own environment, .venv-lerobot07 (Python >= 3.12, which
# LeRobot 0.5 and later require): tests/integrations/test_lerobot.py (the same attach tests
# the 0.4 environment runs) and tests/integrations/test_lerobot_plugin.py (lerobot-eval with
# --policy.type=nudge, through the plugin distribution plugins/lerobot_policy_nudge).
# torch 2.13.0 and torchvision 0.28.0 (LeRobot 0.7.1's own modules need a torch newer than
# 2.9): CPU builds from https://download.pytorch.org/whl/cpu where that index is reachable,
# otherwise PyPI's (CUDA builds, about 3 GB). NUDGE_TORCH_INDEX overrides the index probed,
# NUDGE_PYTHON312 the interpreter (default: the first Python >= 3.12 found, pyenv's included).
set -euo pipefail
HERE="$(cd "$(dirname "$0")" && pwd)"
export NUDGE_VENV="${NUDGE_LEROBOT07_VENV:-$HERE/../.venv-lerobot07}"

is_312() { "$@" -c 'import sys; sys.exit(sys.version_info < (3, 12))' >/dev/null 2>&1; }
if [ ! -x "$NUDGE_VENV/bin/python" ]; then
  PY=()
  for cand in ${NUDGE_PYTHON312:-} python3.12 python3.13 python3; do
    if is_312 "$cand"; then PY=("$cand"); break; fi
  done
  if [ ${#PY[@]} -eq 0 ] && command -v pyenv >/dev/null 2>&1; then
    for v in $(pyenv versions --bare 2>/dev/null | grep -E '^3\.(1[2-9])(\.|$)' || true); do
      if is_312 env PYENV_VERSION="$v" python3; then PY=(env PYENV_VERSION="$v" python3); break; fi
    done
  fi
  if [ ${#PY[@]} -eq 0 ]; then
    echo "LeRobot 0.7 needs Python >= 3.12 and none was found: install one (e.g. pyenv install 3.12)" \
         "or point NUDGE_PYTHON312 at its interpreter" >&2
    exit 1
  fi
  echo "creating virtual environment in $NUDGE_VENV with $("${PY[@]}" --version)"
  "${PY[@]}" -m venv "$NUDGE_VENV"
fi

source "$HERE/_torch_index.sh"
torch_from_index "torch==2.13.0 torchvision==0.28.0" "about 3 GB"
source "$HERE/_env.sh" lerobot07
python -m pip install --quiet --no-deps -e "$ROOT/plugins/lerobot_policy_nudge"
python -c "import lerobot, torch; print(f'LeRobot {lerobot.__version__}, torch {torch.__version__}')"
python -m pytest -q tests/integrations/test_lerobot.py tests/integrations/test_lerobot_plugin.py
