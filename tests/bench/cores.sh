#!/usr/bin/env bash
# The cap tracker (graphs/cap_tracker.json) under each executor, in one run of this script:
# sequential, pipelined, the pool with its default workers (the cores this process may use)
# and the pool with one worker. First uncapped (max_fps 0, 3000 frames), then capped at
# 30 fps (150 frames). Runs alternate between the executors, RUNS rounds; each figure is the
# median of its runs, from the run report: fps (process.achieved_fps), CPU share
# (process.phases.run cpu_s / wall_s, 1.00 = one core) and CPU per frame (run cpu_s / frames).
# Ratios are against sequential measured in the same rounds. Prints PASS or FAIL for each of
# issue #11's targets and exits 0 either way: timings are not tests.
#
#   tests/bench/cores.sh [BUILD]                 BUILD: the build tree (default: build)
#   RUNS=5 FRAMES=3000 CAPPED_FRAMES=150 tests/bench/cores.sh BUILD
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
build=$(cd "${1:-$root/build}" && pwd)
kestrel="$build/bin/kestrel"
[[ -x "$kestrel" ]] || { echo "no $kestrel: build first (make build)" >&2; exit 1; }
command -v jq >/dev/null || bash "$root/.ci/install-deps" --bench
runs=${RUNS:-5}
frames=${FRAMES:-3000}
capped_frames=${CAPPED_FRAMES:-150}
graph="$root/graphs/cap_tracker.json"
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT

configs=(sequential pipelined pool pool1)
label() {
  case $1 in
    pool) echo "pool, default threads" ;;
    pool1) echo "pool, threads 1" ;;
    *) echo "$1" ;;
  esac
}
sets_of() {  # config -> its --set arguments
  case $1 in
    pool) echo "--set executor.kind=pool" ;;
    pool1) echo "--set executor.kind=pool --set executor.threads=1" ;;
    *) echo "--set executor.kind=$1" ;;
  esac
}
median() { sort -g | awk '{a[NR]=$1} END {if (NR) print a[int((NR+1)/2)]; else print "nan"}'; }

# One run: appends "fps cpu_share cpu_us_per_frame" to $tmp/<phase>.<config>, or nothing
# (and a note on stderr) if the run failed.
one_run() {  # phase config max_fps frames
  local phase=$1 config=$2 fps=$3 n=$4 report="$tmp/report.json"
  # shellcheck disable=SC2046
  if ! "$kestrel" run "$graph" --log-level warn --report "$report" \
      --set executor.max_fps="$fps" --set camera.count="$n" $(sets_of "$config") \
      >"$tmp/out.txt" 2>&1; then
    echo "  $(label "$config") failed: $(tail -n 3 "$tmp/out.txt" | tr "\n" " ")" >&2
    return 0
  fi
  jq -r --argjson n "$n" '.process | [.achieved_fps, .phases.run.cpu_s / .phases.run.wall_s,
      1e6 * .phases.run.cpu_s / $n] | @tsv' "$report" >>"$tmp/$phase.$config"
}

# RUNS rounds of every config, alternating; then the medians into fig[phase,config,what].
declare -A fig
measure() {  # phase max_fps frames
  local phase=$1 fps=$2 n=$3 r c col
  for ((r = 1; r <= runs; r++)); do
    for c in "${configs[@]}"; do one_run "$phase" "$c" "$fps" "$n"; done
  done
  for c in "${configs[@]}"; do
    for col in 1 2 3; do
      fig[$phase,$c,$col]=$( (cut -f$col "$tmp/$phase.$c" 2>/dev/null || true) | median)
    done
  done
}

table() {  # phase title
  printf '\n%s\n' "$2"
  printf '%-24s %10s %10s %14s %10s %10s\n' "executor" "fps" "CPU share" "CPU us/frame" \
    "fps/seq" "CPU/f/seq"
  local c
  for c in "${configs[@]}"; do
    printf '%-24s %10.1f %10.2f %14.1f %10s %10s\n' "$(label "$c")" "${fig[$1,$c,1]}" \
      "${fig[$1,$c,2]}" "${fig[$1,$c,3]}" "$(ratio "${fig[$1,$c,1]}" "${fig[$1,sequential,1]}")" \
      "$(ratio "${fig[$1,$c,3]}" "${fig[$1,sequential,3]}")"
  done
}
ratio() { awk -v a="$1" -v b="$2" 'BEGIN {if (a == "nan" || b == "nan" || b == 0) print "n/a"; else printf "%.3f", a / b}'; }
# target label value op bound: PASS when `value op bound`, FAIL otherwise (or n/a).
target() {
  local verdict
  verdict=$(awk -v v="$2" -v op="$3" -v b="$4" 'BEGIN {
    if (v == "n/a") print "n/a";
    else if ((op == ">=" && v >= b) || (op == "<=" && v <= b)) print "PASS"; else print "FAIL" }')
  printf '  %-58s %8s %s %-5s %s\n' "$1" "$2" "$3" "$4" "$verdict"
}

cores=$(nproc)
echo "machine: $cores cores this process may use ($(nproc --all) online), $(uname -m)"
echo "graph: $graph; $runs alternating rounds of ${configs[*]}"
measure uncapped 0 "$frames"
measure capped 30 "$capped_frames"
table uncapped "uncapped (max_fps 0), $frames frames, medians of $runs"
table capped "capped (max_fps 30), $capped_frames frames, medians of $runs"

echo
echo "targets (issue #11, on 2 cores):"
target "pool fps / sequential fps" "$(ratio "${fig[uncapped,pool,1]}" "${fig[uncapped,sequential,1]}")" ">=" 1.7
target "pool CPU per frame / sequential's" "$(ratio "${fig[uncapped,pool,3]}" "${fig[uncapped,sequential,3]}")" "<=" 1.15
target "pool threads 1 fps / sequential fps (within 5%)" "$(ratio "${fig[uncapped,pool1,1]}" "${fig[uncapped,sequential,1]}")" ">=" 0.95
target "pool CPU share at 30 fps / sequential's" "$(ratio "${fig[capped,pool,2]}" "${fig[capped,sequential,2]}")" "<=" 1.1
exit 0
