#!/usr/bin/env bash
# The thesis's Table 2.8 for our synthetic targets, from Kestrel's own accounting: per model
# (10, 4 and 3 selected kernels, tools/train_cnn.py --arch circle) the convolution and
# fully-connected milliseconds per proposal (the cnn node's layer_ms_per_item.* metrics,
# cv::dnn's getPerfProfile), the patch accuracy on the held-out test patches
# (graphs/eval_circle_cnn.json), the detection precision and recall of graphs/circle_targets.json
# on its held-out scenes, and the process's CPU share at the graph's 10 fps. Then the CNN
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
  return t.toFixed(3); }'

echo "Table 2.8 (circle_targets.json: 100 held-out 640x480 scenes at max_fps 10, sequential)"
echo
printf '| %-7s | %8s | %6s | %10s | %13s | %11s | %9s | %6s | %9s | %6s |\n' "kernels" \
  "conv ms" "FC ms" "forward ms" "conv ms at 20" "FC ms at 20" "accuracy" "recall" \
  "precision" "CPU %"
printf '|%s|%s|%s|%s|%s|%s|%s|%s|%s|%s|\n' "---------" "---------:" "-------:" \
  "-----------:" "--------------:" "------------:" "----------:" "-------:" "----------:" \
  "-------:"
for k in 10 4 3; do
  model="$models/circle_cnn_k$k.onnx"
  q "$root/graphs/eval_circle_cnn.json" --set "data.dir=$out/data/test" --set "cnn.model=$model" \
    --report "$out/eval_k$k.json"
  q "$root/graphs/circle_targets.json" --frames 100 --set "cnn.model=$model" \
    --report "$out/run_k$k.json"
  r="$out/run_k$k.json"
  conv=$(js "$r" "($layers)(/^(conv|pool)/i)")
  fc=$(js "$r" "($layers)(/^(fc|out|softmax|flatten)/i)")
  fwd=$(js "$r" 'r.nodes.cnn.metrics.forward_ms_per_item.toFixed(3)')
  acc=$(js "$out/eval_k$k.json" '(100 * r.nodes.eval.metrics.accuracy).toFixed(2) + "%"')
  rec=$(js "$r" 'r.nodes.score.metrics.recall.toFixed(3)')
  prec=$(js "$r" 'r.nodes.score.metrics.precision.toFixed(3)')
  cpu=$(js "$r" '(100 * r.process.cpu_share).toFixed(1)')
  # The same model on scenes of 20 targets: batches of 20, the per-pass overheads shared.
  r20="$out/run20_k$k.json"
  q "$root/graphs/circle_targets.json" --frames 50 --set executor.max_fps=0 \
    --set "cnn.model=$model" --set 'camera.targets=[20,20]' --set 'camera.decoys=[0,0]' \
    --set 'camera.radius_px=[10,24]' --set 'hough.radius_px=[8,28]' --report "$r20"
  conv20=$(js "$r20" "($layers)(/^(conv|pool)/i)")
  fc20=$(js "$r20" "($layers)(/^(fc|out|softmax|flatten)/i)")
  printf '| %-7s | %8s | %6s | %10s | %13s | %11s | %9s | %6s | %9s | %6s |\n' "$k" "$conv" \
    "$fc" "$fwd" "$conv20" "$fc20" "$acc" "$rec" "$prec" "$cpu"
done
echo
echo "ms: per proposal, the mean over the run of the cnn node's batched forward passes (about"
echo "3.4 proposals a frame; \"at 20\": scenes of 20 targets, uncapped)"
echo "divided by the proposals in each (cv::dnn's getPerfProfile); conv = the conv layer, its"
echo "ReLU (fused into it) and the pooling; FC = the hidden and output layers with their"
echo "sigmoid and softmax; forward = the whole pass; accuracy: the held-out"
echo "test patches (seed 301); recall and precision: boxes at IoU >= 0.5; CPU %: the"
echo "process's CPU share of one core at the graph's 10 fps (every node, the source's drawing"
echo "included)."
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
