#!/usr/bin/env bash
# Thesis ch. 3 (the stereo flight stack) from Kestrel's own figures, on the synthetic stereo
# hall: object depth error with and without depth_fill and the invalid pixels before and
# after it; the avoidance graph over ten seeds (collisions, least clearance, progress; with
# and without the obstacle memory); the
# yaw setpoint facing two poles (time to |delta yaw| < 3 deg, the setpoint's error); the
# landmark odometry with and without erect under +-15 deg of roll and pitch; and the speed
# of the avoidance graph at 672x376 on one core (sequential executor, unpaced) with each
# node's CPU per frame. Builds nothing: uses the build tree. Reports go to
# BUILD/bench-stereo.
#
#   tests/bench/stereo.sh [BUILD]
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
build=$(cd "${1:-$root/build}" && pwd)
kestrel="$build/bin/kestrel"
out="$build/bench-stereo"
rm -rf "$out"
mkdir -p "$out"
# run REPORT GRAPH ARGS...: one run, its report kept.
run() {
  local report=$1
  shift
  "$kestrel" run "$@" --log-level warn --stats-interval 0 --report "$report" >/dev/null
}
# js REPORT EXPRESSION: evaluates EXPRESSION with r = the report.
js() { node -e 'const r = require(process.argv[1]); console.log(eval(process.argv[2]))' "$@"; }
pct() { js "$1" "(100 * $2).toFixed(2)"; }

echo "machine: $(nproc) cores; a Python loop of 10^7 additions takes" \
  "$(/usr/bin/python3 -c 'import time; t = time.time(); s = 0
for i in range(10**7): s += i
print(round(time.time() - t, 2))') s (0.7 s on a quiet machine of this kind)"

echo
echo "== Depth (avoidance graph, seed 1, 300 frames): object depth error, true depth 1-10 m"
printf '%-16s %14s %10s %16s %15s\n' depth_fill "median err %" "p90 err %" "invalid before %" "invalid after %"
for fill in on off; do
  args=()
  [[ $fill == off ]] && args=(--set fill.close_size=1 --set fill.max_fill_px=0)
  r="$out/depth_$fill.json"
  run "$r" "$root/graphs/stereo_avoidance.json" --set camera.count=300 "${args[@]}"
  printf '%-16s %14s %10s %16s %15s\n' "$fill" "$(pct "$r" r.nodes.objects.metrics.depth_rel_error_median)" \
    "$(pct "$r" r.nodes.objects.metrics.depth_rel_error_p90)" \
    "$(pct "$r" r.nodes.fill.metrics.invalid_before)" "$(pct "$r" r.nodes.fill.metrics.invalid_after)"
done

echo
echo "== Closed loop: stereo_avoidance.json over ten seeds (15 s each at 1 m/s), and each"
echo "   without the obstacle memory (avoid.memory_s=0: a side is closed only while it is seen)"
printf '%-6s %10s %16s %11s %9s %13s | %18s %16s\n' seed collisions "min clearance m" "progress m" \
  warnings "side closed" "no memory: coll." "min clearance m"
for seed in 1 2 3 4 5 6 7 8 9 10; do
  r="$out/avoid_$seed.json"
  run "$r" "$root/graphs/stereo_avoidance.json" --set camera.seed=$seed
  f="$out/avoid_${seed}_forgetful.json"
  run "$f" "$root/graphs/stereo_avoidance.json" --set camera.seed=$seed --set avoid.memory_s=0
  m=r.nodes.score.metrics
  printf '%-6s %10s %16s %11s %9s %13s | %18s %16s\n' $seed "$(js "$r" $m.collisions)" \
    "$(js "$r" "$m.min_clearance_m.toFixed(2)")" "$(js "$r" "$m.progress_m.toFixed(1)")" \
    "$(js "$r" r.nodes.avoid.metrics.warnings)" "$(js "$r" r.nodes.avoid.metrics.closed_frames)" \
    "$(js "$f" $m.collisions)" "$(js "$f" "$m.min_clearance_m.toFixed(2)")"
done

echo
echo "== Yaw setpoint: stereo_yaw.json (two poles, 80 deg from side by side), five seeds"
printf '%-6s %18s %20s %19s\n' seed "converged after s" "error mean deg" "error std deg"
for seed in 1 2 3 4 5; do
  r="$out/yaw_$seed.json"
  run "$r" "$root/graphs/stereo_yaw.json" --set camera.seed=$seed
  m=r.nodes.score.metrics
  printf '%-6s %18s %20s %19s\n' $seed "$(js "$r" $m.yaw_converged_s)" \
    "$(js "$r" "$m.yaw_error_deg_mean.toFixed(2)")" "$(js "$r" "$m.yaw_error_deg_std.toFixed(2)")"
done

echo
echo "== Landmark odometry: landmark_odometry.json, roll and pitch +-15 deg, 10 s"
echo "   (one run: the same depth maps through erect, and through nothing)"
r="$out/odometry.json"
run "$r" "$root/graphs/landmark_odometry.json"
printf '%-8s %14s %13s %15s\n' erect "error mean m" "error max m" "landmark seen %"
for chain in "on score odometry" "off score_raw odometry_raw"; do
  read -r name score odometry <<<"$chain"
  printf '%-8s %14s %13s %15s\n' $name "$(js "$r" "r.nodes.$score.metrics.odometry_error_m_mean.toFixed(3)")" \
    "$(js "$r" "r.nodes.$score.metrics.odometry_error_m_max.toFixed(3)")" \
    "$(pct "$r" "r.nodes.$odometry.metrics.landmark_seen_fraction")"
done

# One core: the process is pinned to the first core it may use, so OpenCV's parallel_for_
# (which Kestrel runs on its own workers and accounts to the node) has no second one.
one_core=()
if command -v taskset >/dev/null; then
  one_core=(taskset -c "$(taskset -pc $$ | sed 's/.*: //; s/[,-].*//')")
fi

echo
echo "== Matcher: the avoidance graph (seed 1, 300 frames, one core) with each disparity matcher"
printf '%-22s %14s %10s %16s %18s %6s\n' matcher "median err %" "p90 err %" "invalid before %" "disparity ms/frame" fps
for m in "bm 15" "sgbm sgbm_3way 5" "sgbm sgbm 5"; do
  read -r algorithm mode block <<<"$m"
  [[ -z $block ]] && { block=$mode; mode=sgbm_3way; }
  r="$out/matcher_${algorithm}_$mode.json"
  "${one_core[@]}" "$kestrel" run "$root/graphs/stereo_avoidance.json" --log-level warn --stats-interval 0 \
    --report "$r" --set camera.count=300 --set disparity.algorithm=$algorithm \
    --set disparity.mode=$mode --set disparity.block_size=$block >/dev/null
  name=$algorithm
  [[ $algorithm == sgbm ]] && name="$algorithm $mode"
  printf '%-22s %14s %10s %16s %18s %6s\n' "$name $block" "$(pct "$r" r.nodes.objects.metrics.depth_rel_error_median)" \
    "$(pct "$r" r.nodes.objects.metrics.depth_rel_error_p90)" "$(pct "$r" r.nodes.fill.metrics.invalid_before)" \
    "$(js "$r" '(1000 * r.nodes.disparity.cpu_s / r.nodes.disparity.calls).toFixed(1)')" \
    "$(js "$r" 'r.process.achieved_fps.toFixed(1)')"
done

echo
echo "== Speed: stereo_avoidance.json at 672x376, sequential, one core, unpaced, 300 frames,"
echo "   three runs; the per-node table is the median run's. vehicle: every node but the"
echo "   simulator (camera) and the scoring (score), i.e. what runs on a vehicle with a real camera"
for i in 1 2 3; do
  "${one_core[@]}" "$kestrel" run "$root/graphs/stereo_avoidance.json" --log-level warn --stats-interval 0 \
    --report "$out/speed_$i.json" --set camera.count=300 >/dev/null
done
median=$(for i in 1 2 3; do echo "$(js "$out/speed_$i.json" r.process.achieved_fps) $i"; done | sort -n | sed -n 2p)
r="$out/speed_${median#* }.json"
vehicle='Object.entries(r.nodes).filter(([id]) => id != "camera" && id != "score")
  .reduce((s, [, n]) => s + 1000 * n.cpu_s / n.calls, 0)'
for i in 1 2 3; do
  f="$out/speed_$i.json"
  echo "run $i: fps $(js "$f" 'r.process.achieved_fps.toFixed(1)'), CPU $(js "$f" '(100 * r.process.cpu_share).toFixed(0)')% of a core," \
    "vehicle $(js "$f" "($vehicle).toFixed(1)") ms a frame ($(js "$f" "(1000 / ($vehicle)).toFixed(0)") fps)"
done
printf '%-10s %-18s %14s\n' node type "cpu ms/frame"
js "$r" 'Object.entries(r.nodes).map(([id, n]) =>
  id.padEnd(10) + " " + n.type.padEnd(18) + " " + (1000 * n.cpu_s / Math.max(1, n.calls)).toFixed(2).padStart(14)).join("\n")'
