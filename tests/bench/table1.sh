#!/usr/bin/env bash
# The AR.Drone paper's Table I for our synthetic data: PCA components, accuracy on the
# held-out test set (and, as the paper's experiment 5, on the training caps), whether the
# tracker still finds the cap, and the per-window classification time (mean wall time per
# call of the nodes a window goes through: grayscale, slice, crop, CCD, PCA, GLVQ). Builds
# nothing: uses the build tree. Data, models and reports go to BUILD/bench-table1.
#
#   tests/bench/table1.sh [BUILD]
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
build=$(cd "${1:-$root/build}" && pwd)
kestrel="$build/bin/kestrel"
out="$build/bench-table1"
rm -rf "$out"
mkdir -p "$out"
q() { "$kestrel" run "$@" --log-level warn --stats-interval 0 >/dev/null; }

q "$root/graphs/make_cap_dataset.json" --set "train_set.dir=$out/train" --set "test_set.dir=$out/test"
# metric FILE NODE NAME, or per-window microseconds with: window_us FILE
metric() { node -e 'const r = require(process.argv[1]); console.log(r.nodes[process.argv[2]].metrics[process.argv[3]])' "$@"; }
window_us() {
  node -e 'const r = require(process.argv[1]); let t = 0;
    for (const id of ["gray", "slice", "patch", "ccd", "pca", "glvq"]) t += r.nodes[id].wall_ns.mean;
    console.log((t / 1000).toFixed(1))' "$1"
}

printf '| %-10s | %-26s | %5s | %8s | %11s | %15s |\n' "experiment" "testing data" "PCA" "accuracy" "detected" "us per window"
printf '|%s|%s|%s|%s|%s|%s|\n' "------------" "----------------------------" "-------" "----------" "-------------" "-----------------"
row=0
for spec in "360 test" "1 test" "300 test" "200 test" "200 train"; do
  read -r k set <<<"$spec"
  model="$out/model_$k.json"
  [[ -f $model ]] || q "$root/graphs/train_cap_glvq.json" --set "data.dir=$out/train" \
    --set "train.pca_components=$k" --set "train.out=$model"
  data="$out/$set"
  label="test other + test caps"
  if [[ $set == train ]]; then
    # The paper's experiment 5: test non-caps with the training caps.
    data="$out/mixed"
    mkdir -p "$data"
    rm -rf "$data"/*
    cp -r "$out/test/other" "$data/other"
    cp -r "$out/train/cap" "$data/cap"
    label="test other + train caps"
  fi
  q "$root/graphs/eval_cap_glvq.json" --set "data.dir=$data" --set "pca.model=$model" \
    --set "glvq.model=$model" --report "$out/eval_${k}_$set.json"
  q "$root/graphs/cap_tracker.json" --executor sequential --frames 150 --set "pca.model=$model" \
    --set "glvq.model=$model" --report "$out/track_$k.json"
  acc=$(metric "$out/eval_${k}_$set.json" eval accuracy)
  recall=$(metric "$out/track_$k.json" score recall)
  detected=$(awk -v r="$recall" 'BEGIN {print (r >= 0.5) ? "yes" : "no"}')
  row=$((row + 1))
  printf '| %-10s | %-26s | %5s | %7.2f%% | %11s | %15s |\n' "$row" "$label" "$k" \
    "$(awk -v a="$acc" 'BEGIN {print 100 * a}')" "$detected ($(awk -v r="$recall" 'BEGIN {printf "%.2f", r}'))" "$(window_us "$out/eval_${k}_$set.json")"
done
echo
echo "detected: the tracker (cap_tracker.json, 150 frames, sequential) finds the cap in at least"
echo "half the frames with that model; in brackets, its recall."
