#!/usr/bin/env bash
# Install nudge with its test dependencies (CPU PyTorch where none is installed) and run the
# test suite, the quick mode of every benchmark and the demo. The LeRobot integration tests
# need LeRobot's own environment: scripts/test_lerobot.sh (CI runs both, .ci/run).
set -euo pipefail
source "$(dirname "$0")/_env.sh" dev
python -m pytest -q  # ends with the "N passed, M skipped" line; skip reasons above it
python benchmarks/bench_cost.py --quick --no-compile
python benchmarks/bench_guide.py --quick --no-compile
python benchmarks/bench_ik.py --quick
python benchmarks/bench_esdf.py --quick
python benchmarks/bench_service.py --quick
python benchmarks/bench_latency.py --quick
nudge bench sphere --quick --out out/sphere-quick
nudge demo --out out/demo
