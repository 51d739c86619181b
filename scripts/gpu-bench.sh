#!/usr/bin/env bash
# The GPU sweep of `caql bench` on MIT, for a machine with a GPU: under 5 minutes, one JSON.
# Usage: scripts/gpu-bench.sh [out.json]
set -euo pipefail
cd "$(dirname "$0")/.."
out="${1:-gpu-bench.json}"
export NODEVICE_SELECT=1
cargo build --release --quiet
timeout 280 ./target/release/caql --backend gpu bench --scenarios mit \
  --envs 1,64,1024,4096,16384,65536 --seconds 1.5 --out "$out"
echo "wrote $out"
