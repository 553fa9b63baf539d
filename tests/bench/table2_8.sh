#!/usr/bin/env bash
# The thesis's Table 2.8 for our synthetic targets, from Kestrel's own accounting: per model
# (10, 4 and 3 selected kernels, tools/train_cnn.py --arch circle) the convolution and
# fully-connected milliseconds per proposal (the cnn node's layer_ms_per_item.* metrics,
# cv::dnn's getPerfProfile), the patch accuracy on the held-out test patches
# (graphs/eval_circle_cnn.json), the detection precision and recall of graphs/circle_targets.json
# on its held-out scenes, and the process's CPU share at the graph's 10 fps; the conv times
# again with cv::dnn's own convolution layer (the cnn node's convolution: dnn). Then the CNN
# stage's latency against the proposals per frame (1, 20, 50): the thesis's "no delay with
# more than 20". Builds nothing: uses the build tree. Data and reports go to
# BUILD/bench-table2_8.
#
#   tests/bench/table2_8.sh [BUILD] [--retrain]
#
# --retrain trains the three models afresh into BUILD/bench-table2_8/models (minutes) instead
# of reading the shipped graphs/models/circle_cnn_k*.onnx.
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
build=$(cd "${1:-$root/build}" && pwd)
retrain=${2:-}
kestrel="$build/bin/kestrel"
out="$build/bench-table2_8"
rm -rf "$out"
mkdir -p "$out"
q() { "$kestrel" run "$@" --log-level warn --stats-interval 0 >/dev/null; }

q "$root/graphs/make_target_dataset.json" --set "train_set.dir=$out/data/train" \
  --set "val_set.dir=$out/data/val" --set "test_set.dir=$out/data/test"
models="$root/graphs/models"
if [[ $retrain == --retrain ]]; then
  models="$out/models"
  /usr/bin/python3 "$root/tools/train_cnn.py" "$out/data/train" "$out/data/val" \
    --test "$out/data/test" --arch circle --name circle_cnn --out "$models" --no-figures >"$out/train.log"
fi

# js REPORT EXPRESSION: evaluates EXPRESSION with r = the report.
js() { node -e 'const r = require(process.argv[1]); console.log(eval(process.argv[2]))' "$@"; }
# Sum of the cnn node's per-proposal layer times whose layer name matches REGEX.
layers='(re) => { let t = 0; const m = r.nodes.cnn.metrics;
  for (const k in m) if (k.startsWith("layer_ms_per_item.") && re.test(k.slice(18))) t += m[k];
  return t.toFixed(4); }'

# conv_times MODEL ENGINE TAG: runs circle_targets.json with the cnn node's `convolution`
# ENGINE on MODEL, uncapped, on its 100 held-out scenes (about 3.4 proposals a frame) and on
# 50 scenes of 20 targets (batches of 20, the per-pass overheads shared); sets conv, pool, fc
# and conv20, pool20, fc20 (ms per proposal) and leaves the reports as $out/times_TAG.json
# and $out/times20_TAG.json. Uncapped, because at 10 fps every frame's pass starts with caches
# that 100 ms of other work has emptied, and that costs the same for 3 kernels as for 10 (the
# ratio of 3 to 10 kernels came out 0.36-0.43 capped against 0.29-0.36 uncapped).
conv_times() {
  local model=$1 engine=$2 tag=$3
  q "$root/graphs/circle_targets.json" --frames 100 --set executor.max_fps=0 \
    --set "cnn.model=$model" --set "cnn.convolution=$engine" --report "$out/times_$tag.json"
  q "$root/graphs/circle_targets.json" --frames 50 --set executor.max_fps=0 \
    --set "cnn.model=$model" --set "cnn.convolution=$engine" --set 'camera.targets=[20,20]' \
    --set 'camera.decoys=[0,0]' --set 'camera.radius_px=[10,24]' --set 'hough.radius_px=[8,28]' \
    --report "$out/times20_$tag.json"
  local r=$out/times_$tag.json r20=$out/times20_$tag.json
  conv=$(js "$r" "($layers)(/^conv/i)")
  pool=$(js "$r" "($layers)(/^pool/i)")
  fc=$(js "$r" "($layers)(/^(fc|out|softmax|flatten)/i)")
  fwd=$(js "$r" 'r.nodes.cnn.metrics.forward_ms_per_item.toFixed(4)')
  conv20=$(js "$r20" "($layers)(/^conv/i)")
  pool20=$(js "$r20" "($layers)(/^pool/i)")
  fc20=$(js "$r20" "($layers)(/^(fc|out|softmax|flatten)/i)")
}
ratio() { node -e 'const d = +process.argv[2]; console.log(d > 0 ? (+process.argv[1] / d).toFixed(2) : "-")' "$1" "$2"; }

echo "Table 2.8 (circle_targets.json: 100 held-out 640x480 scenes, sequential; times uncapped,"
echo "CPU share at the graph's max_fps 10)"
echo
row='| %-7s | %7s | %6s | %7s | %7s | %10s | %10s | %12s | %10s | %9s | %9s | %6s | %9s | %5s |\n'
printf "$row" "kernels" "conv ms" "x 10's" "pool ms" "FC ms" "forward ms" "conv at 20" \
  "x 10's at 20" "pool at 20" "FC at 20" "accuracy" "recall" "precision" "CPU %"
printf '|%s|%s|%s|%s|%s|%s|%s|%s|%s|%s|%s|%s|%s|%s|\n' "---------" "--------:" "-------:" \
  "--------:" "--------:" "-----------:" "-----------:" "-------------:" "-----------:" \
  "----------:" "----------:" "-------:" "----------:" "------:"
for k in 10 4 3; do
  model="$models/circle_cnn_k$k.onnx"
  q "$root/graphs/eval_circle_cnn.json" --set "data.dir=$out/data/test" --set "cnn.model=$model" \
    --report "$out/eval_k$k.json"
  conv_times "$model" auto "k$k"
  if ((k == 10)); then conv_10=$conv conv20_10=$conv20; fi
  # Accuracy and CPU share at the graph's own 10 fps.
  r="$out/run_k$k.json"
  q "$root/graphs/circle_targets.json" --frames 100 --set "cnn.model=$model" --report "$r"
  acc=$(js "$out/eval_k$k.json" '(100 * r.nodes.eval.metrics.accuracy).toFixed(2) + "%"')
  rec=$(js "$r" 'r.nodes.score.metrics.recall.toFixed(3)')
  prec=$(js "$r" 'r.nodes.score.metrics.precision.toFixed(3)')
  cpu=$(js "$r" '(100 * r.process.cpu_share).toFixed(1)')
  printf "$row" "$k" "$conv" "$(ratio "$conv" "$conv_10")" "$pool" "$fc" "$fwd" "$conv20" \
    "$(ratio "$conv20" "$conv20_10")" "$pool20" "$fc20" "$acc" "$rec" "$prec" "$cpu"
done
echo
echo "ms: per proposal, the mean over an uncapped run of the cnn node's batched forward passes"
echo "(about 3.4 proposals a frame; \"at 20\": scenes of 20 targets)"
echo "divided by the proposals in each (cv::dnn's getPerfProfile); conv = the conv layer and"
echo "its ReLU (fused into it), the thesis's convolution time; x 10's: conv ms against the"
echo "10-kernel model's; pool = the 2x2 max pooling (ours, not the thesis's: it keeps the"
echo "hidden layer small); FC = the hidden and output layers with their"
echo "sigmoid and softmax; forward = the whole pass; accuracy: the held-out"
echo "test patches (seed 301); recall and precision: boxes at IoU >= 0.5; CPU %: the"
echo "process's CPU share of one core at the graph's 10 fps (every node, the source's drawing"
echo "included). The cnn node's default convolution (auto) computes the 7x7 layer directly"
echo "from its taps (kestrel/vision/conv2d.hpp)."
echo

echo "The same models with cv::dnn's own convolution layer (cnn.convolution=dnn: im2col and a"
echo "matrix product, on OpenCV's threads), same scenes:"
echo
row='| %-7s | %7s | %6s | %7s | %10s | %12s | %10s |\n'
printf "$row" "kernels" "conv ms" "x 10's" "pool ms" "conv at 20" "x 10's at 20" "pool at 20"
printf '|%s|%s|%s|%s|%s|%s|%s|\n' "---------" "--------:" "-------:" "--------:" "-----------:" \
  "-------------:" "-----------:"
for k in 10 4 3; do
  conv_times "$models/circle_cnn_k$k.onnx" dnn "dnn_k$k"
  if ((k == 10)); then conv_10=$conv conv20_10=$conv20; fi
  printf "$row" "$k" "$conv" "$(ratio "$conv" "$conv_10")" "$pool" "$conv20" \
    "$(ratio "$conv20" "$conv20_10")" "$pool20"
done
echo

# The CNN stage's latency against the proposals per frame: scenes with N targets and no
# look-alikes (small ones for N = 50, so that they fit), at 10 fps.
echo "CNN stage latency against proposals per frame (max_fps 10: a frame every 100 ms)"
echo
printf '| %-9s | %19s | %13s | %13s | %17s |\n' "targets" "proposals per frame" \
  "cnn p50 ms" "cnn p99 ms" "frame latency p99"
printf '|%s|%s|%s|%s|%s|\n' "-----------" "--------------------:" "--------------:" \
  "--------------:" "------------------:"
for n in 1 20 50; do
  size=()
  if ((n > 20)); then
    size=(--set 'camera.radius_px=[8,12]' --set 'hough.radius_px=[6,16]' --set hough.min_dist_px=10)
  elif ((n > 1)); then
    size=(--set 'camera.radius_px=[10,24]' --set 'hough.radius_px=[8,28]')
  fi
  r="$out/proposals_$n.json"
  q "$root/graphs/circle_targets.json" --frames 50 --set "camera.targets=[$n,$n]" \
    --set 'camera.decoys=[0,0]' "${size[@]}" --report "$r"
  printf '| %-9s | %19s | %13s | %13s | %17s |\n' "$n" \
    "$(js "$r" 'r.nodes.patches.metrics.patches.toFixed(1)')" \
    "$(js "$r" '(r.nodes.cnn.wall_ns.p50 / 1e6).toFixed(3)')" \
    "$(js "$r" '(r.nodes.cnn.wall_ns.p99 / 1e6).toFixed(3)')" \
    "$(js "$r" '(r.process.sinks.score.latency_p99_ns / 1e6).toFixed(1) + " ms"')"
done
echo
echo "cnn ms: the node's wall time per call (one batched forward pass over the frame's"
echo "proposals); frame latency: capture to the score sink, every stage of the graph."
