#!/usr/bin/env bash
# Peak resident memory of a 10^6-trial SSA sweep of the paper-size Example 1
# (SSA1: N = 102, open loop, t_end = 100), and trials/s with 1 and 2 threads.
# Needs GNU time (/usr/bin/time; Debian package `time`). Prints one line per run.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --quiet
bin=target/release/ensemble
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
trials=${TRIALS:-1000000}
for threads in ${THREADS:-1 2}; do
  out="$tmp/mem_$threads"
  /usr/bin/time -f "%M %e" -o "$tmp/time_$threads" \
    "$bin" sweep sweeps/ssa1.toml --replicates "$trials" --threads "$threads" --out "$out" --quiet
  read -r kb secs < "$tmp/time_$threads"
  awk -v kb="$kb" -v s="$secs" -v n="$trials" -v t="$threads" \
    'BEGIN { printf "trials=%d threads=%d peak_rss_mb=%.1f wall_s=%.2f trials_per_s=%.0f\n", n, t, kb/1024, s, n/s }'
done
