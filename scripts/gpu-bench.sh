#!/usr/bin/env bash
# Every GPU figure caql reports, in one short run on a machine with a GPU (under 8 minutes):
# the E sweep of `caql bench` on MIT (train step, No-Coord's step, ABAP search, belief + Q,
# each phase and kernel), then the seconds of training to 95% of QMDP's return on MIT.
# Writes one JSON file. CI runs it at a tiny size on lavapipe (the variables below), so it
# cannot rot.
# Usage: scripts/gpu-bench.sh [out.json]
set -euo pipefail
cd "$(dirname "$0")/.."
out="${1:-gpu-bench.json}"
envs="${GPU_BENCH_ENVS:-64,1024,4096,16384,65536}"
seconds="${GPU_BENCH_SECONDS:-1.5}"
# The point of learning the training steps are measured at, in transitions (the bench's
# default, half the config's run); the warm-up takes at / E steps, which at E = 1 on a GPU
# would outlast the part's time limit, so the sweep starts at 64.
at="${GPU_BENCH_AT:-500000}"
scenario="${GPU_BENCH_SCENARIO:-mit}"
quality_envs="${GPU_BENCH_QUALITY_ENVS:-4096,16384}"
budget="${GPU_BENCH_BUDGET:-1000000}"
every="${GPU_BENCH_EVERY:-200000}"
trials="${GPU_BENCH_TRIALS:-300}"
limit="${GPU_BENCH_LIMIT:-220}"
# The default memory limit (8 GiB) would skip E = 65 536, whose two dense beliefs per
# environment take 20 GB on MIT; a GPU machine has room for that.
memory="${GPU_BENCH_MEMORY:-42949672960}"
export NODEVICE_SELECT=1
cargo build --release --quiet
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
# Each part within its own time limit; a part that fails or runs out leaves a note in the JSON
# instead of the others' figures being lost.
part() {
  local name="$1" rc=0
  shift
  timeout "$limit" ./target/release/caql --quiet --backend gpu bench --scenarios "$scenario" \
    --set "memory_limit_bytes=$memory" "$@" --out "$tmp/$name.json" || rc=$?
  if [ "$rc" -ne 0 ]; then
    echo "{\"failed\": \"exit status $rc within ${limit} s\"}" > "$tmp/$name.json"
    status=1
  fi
}
status=0
part sweep --envs "$envs" --seconds "$seconds" --at "$at"
part quality --envs "$quality_envs" --quality 0.95 --quality-every "$every" \
  --quality-budget "$budget" --quality-trials "$trials"
{ printf '{"sweep": '; cat "$tmp/sweep.json"; printf ',\n"time_to_quality": '; cat "$tmp/quality.json"; printf '}\n'; } > "$out"
echo "wrote $out"
exit "$status"
