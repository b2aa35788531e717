#!/usr/bin/env bash
# Install nudge with its test dependencies and run the test suite plus the quick benchmarks.
set -euo pipefail
source "$(dirname "$0")/_env.sh" dev
python -m pytest -q
python benchmarks/bench_cost.py --quick --no-compile
python benchmarks/bench_guide.py --quick --no-compile
python benchmarks/bench_ik.py --quick
python benchmarks/bench_esdf.py --quick
python benchmarks/bench_service.py --quick
python benchmarks/bench_latency.py --quick
nudge bench sphere --quick --out out/sphere-quick
nudge demo --out out/demo
"$(dirname "$0")/test_lerobot.sh"
