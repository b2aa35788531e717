#!/usr/bin/env bash
# Install nudge with its test dependencies (CPU PyTorch where none is installed), run the
# quick mode of every benchmark and the demo, then the test suite last (the viz extra too: the
# viewer's tests; its browser test skips where headless Chromium is missing, scripts/install_chromium.sh), so the output ends
# with pytest's "N passed, M skipped" line. The LeRobot and LIBERO tests need their own
# environments: scripts/test_lerobot.sh, scripts/test_lerobot07.sh, scripts/test_libero.sh
# (CI runs all four, .ci/run).
set -euo pipefail
source "$(dirname "$0")/_env.sh" dev,viz
python benchmarks/bench_cost.py --quick --no-compile
python benchmarks/bench_guide.py --quick --no-compile
python benchmarks/bench_ik.py --quick
python benchmarks/bench_esdf.py --quick
python benchmarks/bench_service.py --quick
python benchmarks/bench_latency.py --quick
nudge bench sphere --quick --out out/sphere-quick
nudge demo --out out/demo
python -m pytest -q  # last: ends with the "N passed, M skipped" line; skip reasons above it
