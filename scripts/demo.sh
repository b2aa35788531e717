#!/usr/bin/env bash
# Install nudge and run the demo: the shipped sphere-manifold policy with and without NUDGE
# (prints a table, writes figures under out/demo/).
set -euo pipefail
source "$(dirname "$0")/_env.sh" benchmarks
nudge demo --out out/demo
