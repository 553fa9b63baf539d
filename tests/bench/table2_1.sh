#!/usr/bin/env bash
# Thesis Table 2.1 (§2.1: saliency detection, CPU only against GPU) from Kestrel's own
# accounting: graphs/saliency.json (640x480 synthetic floor -> saliency -> mask overlay),
# unpaced on the sequential executor, with the salient node's spectral residual on the cpu
# and on opencl, and fine_grained on the cpu for reference. Runs alternate between the
# configurations, RUNS rounds; each figure is the median of its runs, from the run report:
# fps (process.achieved_fps), the process's CPU share (process.phases.run cpu_s / wall_s,
# 1.00 = one core, every thread of the process counted: an OpenCL runtime's own threads, such
# as PoCL's, included; and that over the machine's cores, as the thesis's CPU avg), the
# saliency node's median wall time per frame (nodes.salient.wall_ns p50) and the device it
# reported (its metric `device`). One opencl run first, not counted, so that PoCL's kernel
# cache is warm (its first compile takes seconds); each opencl run still builds its kernels
# from that cache on its first frame, which counts. The image writers are set to write the
# first frame only. Builds nothing; exits 0 whatever the figures: timings are not tests.
#
#   tests/bench/table2_1.sh [BUILD]                  BUILD: the build tree (default: build)
#   RUNS=3 FRAMES=100 tests/bench/table2_1.sh BUILD
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
build=$(cd "${1:-$root/build}" && pwd)
kestrel="$build/bin/kestrel"
[[ -x "$kestrel" ]] || { echo "no $kestrel: build first (make build)" >&2; exit 1; }
command -v jq >/dev/null || bash "$root/.ci/install-deps" --bench
runs=${RUNS:-3}
frames=${FRAMES:-100}
graph="$root/graphs/saliency.json"
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT

configs=(cpu opencl fine)
label() {
  case $1 in
    cpu) echo "spectral_residual, cpu" ;;
    opencl) echo "spectral_residual, opencl" ;;
    fine) echo "fine_grained, cpu" ;;
  esac
}
sets_of() {
  case $1 in
    cpu) echo "--set salient.device=cpu" ;;
    opencl) echo "--set salient.device=opencl" ;;
    fine) echo "--set salient.method=fine_grained --set salient.device=cpu" ;;
  esac
}
median() { sort -g | awk '{a[NR]=$1} END {if (NR) print a[int((NR+1)/2)]; else print "nan"}'; }

# One run: appends "fps cpu_share node_ms" to $tmp/<config> and the device to $tmp/<config>.dev.
one_run() {
  local config=$1 report="$tmp/report.json"
  # shellcheck disable=SC2046
  if ! "$kestrel" run "$graph" --log-level warn --stats-interval 0 --report "$report" \
      --set camera.count="$frames" --set save_map.dir="$tmp/out" --set save_overlay.dir="$tmp/out" \
      --set save_map.every=1000000000 --set save_overlay.every=1000000000 $(sets_of "$config") \
      >"$tmp/out.txt" 2>&1; then
    echo "  $(label "$config") failed: $(tail -n 3 "$tmp/out.txt" | tr "\n" " ")" >&2
    return 0
  fi
  jq -r '[.process.achieved_fps, .process.phases.run.cpu_s / .process.phases.run.wall_s,
      .nodes.salient.wall_ns.p50 / 1e6] | @tsv' "$report" >>"$tmp/$config"
  jq -r '.nodes.salient.metrics.device' "$report" >"$tmp/$config.dev"
}

one_run opencl
rm -f "$tmp/opencl"
for ((r = 1; r <= runs; r++)); do
  for c in "${configs[@]}"; do one_run "$c"; done
done

echo "graphs/saliency.json, 640x480, $frames frames, sequential, unpaced; median of $runs runs"
echo "$(nproc) cores: $(sed -nE 's/^model name\s*:\s*//p' /proc/cpuinfo | head -n 1)"
cores=$(nproc)
printf '| %-26s | %6s | %13s | %13s | %13s | %s |\n' "saliency" "fps" "CPU % of core" "CPU % of all" "node ms/frame" "device"
printf '|%s|%s|%s|%s|%s|%s|\n' "----------------------------" "-------:" "--------------:" "--------------:" "--------------:" "---"
for c in "${configs[@]}"; do
  fps=$( (cut -f1 "$tmp/$c" 2>/dev/null || true) | median)
  cpu=$( (cut -f2 "$tmp/$c" 2>/dev/null || true) | median)
  ms=$( (cut -f3 "$tmp/$c" 2>/dev/null || true) | median)
  printf '| %-26s | %6.1f | %13.1f | %13.1f | %13.2f | %s |\n' "$(label "$c")" "$fps" \
    "$(awk -v c="$cpu" 'BEGIN {print 100 * c}')" "$(awk -v c="$cpu" -v n="$cores" 'BEGIN {print 100 * c / n}')" \
    "$ms" "$(cat "$tmp/$c.dev" 2>/dev/null || echo '?')"
done
echo
echo "CPU %: the process's, every thread; of one core (100 = one core busy) and of all $cores."
