#!/usr/bin/env bash
# The cost of accounting: the same graphs with per-node accounting on and off, in one run.
# Targets: <= 3% on an image pipeline (gray -> blur -> otsu on 640x480), <= 1.5x on the
# pass-through chain (K = 10). On and off runs alternate (7 each) and the medians are compared,
# since this machine's noise is larger than the effect. The allocation hook is process-wide
# and stays in either way; micro_bench's NewDeleteWithHook and MallocFree (both hooked) against
# LibcMallocFreeNoHook (glibc's own entry points) give its cost.
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
build=$(cd "${1:-$root/build}" && pwd)
bench="$build/bin/chain_bench"
median() { sort -n | awk '{a[NR]=$1} END {print a[int((NR+1)/2)]}'; }
frame_ns() { "$bench" "$@" 2>/dev/null | sed -nE 's/.*ns_per_frame=([0-9]+).*/\1/p'; }
printf '%-36s %14s %14s %8s\n' "graph" "on ns/frame" "off ns/frame" "on/off"
for exe in sequential pipelined; do
  for what in "passthrough K=10" "image pipeline"; do
    if [[ $what == image* ]]; then args=(--image --frames 1500); else args=(--k 10 --frames 200000 --queue 64); fi
    ons=() offs=()
    for _ in 1 2 3 4 5 6 7; do
      ons+=("$(frame_ns --executor $exe "${args[@]}")")
      offs+=("$(frame_ns --executor $exe "${args[@]}" --no-accounting)")
    done
    on=$(printf '%s\n' "${ons[@]}" | median)
    off=$(printf '%s\n' "${offs[@]}" | median)
    printf '%-36s %14s %14s %8s\n' "$exe, $what" "$on" "$off" "$(awk -v a="$on" -v b="$off" 'BEGIN {printf "%.3f", a / b}')"
  done
done
"$build/bin/micro_bench" --benchmark_filter='NewDelete|MallocFree|Memalign' --benchmark_min_time=0.2 2>/dev/null | grep -E "NewDelete|Malloc|Memalign"
