#!/usr/bin/env bash
# The LeRobot integration tests (tests/integrations/test_lerobot.py) in their own environment,
# .venv-lerobot: LeRobot 0.4.x pins torch < 2.11 and imports torchvision, while the core
# package is tested with torch 2.13 (scripts/test.sh). LeRobot's code runs on torch 2.13, but
# PyPI's torchvision wheels are CUDA builds that do not load on a CPU torch, and a CPU
# torchvision exists only on PyTorch's own index; so this environment takes LeRobot's pinned
# torch 2.9.1 and torchvision 0.24.1, as CPU builds from https://download.pytorch.org/whl/cpu
# where that index is reachable, otherwise from PyPI (CUDA builds, about 8 GB).
# NUDGE_TORCH_INDEX overrides the index probed for the CPU builds.
set -euo pipefail
HERE="$(cd "$(dirname "$0")" && pwd)"
export NUDGE_VENV="${NUDGE_LEROBOT_VENV:-$HERE/../.venv-lerobot}"
source "$HERE/_torch_index.sh"
torch_from_index "torch==2.9.1 torchvision==0.24.1" "about 8 GB"
source "$HERE/_env.sh" lerobot
python -m pytest -q tests/integrations/test_lerobot.py
