#!/bin/bash
# CI's proof of the circle-target CNN path (thesis section 2.4): toy 28x28 patches (rings and
# discs against squares and noise) -> tools/train_cnn.py --arch circle (a couple of epochs,
# seconds) -> the k10/k4/k3 selective-kernel models with metadata, ranking, summary, figures
# and PyTorch reference outputs -> the cnn node (cv::dnn) on them through its `patches` input,
# within 1e-4 of PyTorch (CnnCircle.*, CnnParity.*). Exit 77 (skipped) where /usr/bin/python3
# has no PyTorch.
# Usage: train_circle_cnn_tiny.sh SOURCE_DIR CNN_TEST_BINARY WORK_DIR [PATCHES_PER_CLASS EPOCHS]
set -euo pipefail
src=$1 test_bin=$2 work=$3 per_class=${4:-40} epochs=${5:-2}
if ! /usr/bin/python3 -c "import torch, onnx, numpy, PIL, matplotlib" 2>/dev/null; then
  echo "skipped: /usr/bin/python3 lacks torch, onnx, numpy, PIL or matplotlib (Debian:"
  echo "python3-torch python3-onnx python3-matplotlib)"
  exit 77
fi
rm -rf "$work"
mkdir -p "$work"
/usr/bin/python3 - "$work" "$per_class" <<'PY'
import os, sys
import numpy as np
from PIL import Image, ImageDraw
rng = np.random.default_rng(11)
n = int(sys.argv[2])
for split in ("train", "val"):
    for cls in ("target", "other"):
        os.makedirs(f"{sys.argv[1]}/{split}/{cls}")
        for i in range(n):
            img = Image.new("L", (28, 28), int(rng.uniform(90, 170)))
            d = ImageDraw.Draw(img)
            cx, cy = rng.uniform(11, 17, 2)
            r = rng.uniform(6, 11)
            ink = int(rng.choice([20, 235]))
            box = [cx - r, cy - r, cx + r, cy + r]
            if cls == "target":  # a ring or a disc
                if i % 2:
                    d.ellipse(box, outline=ink, width=int(rng.integers(2, 4)))
                else:
                    d.ellipse(box, fill=ink)
            elif i % 3:  # a square, outline or filled
                if i % 2:
                    d.rectangle(box, outline=ink, width=int(rng.integers(2, 4)))
                else:
                    d.rectangle(box, fill=ink)
            p = np.asarray(img, dtype=np.float64) + rng.normal(0, 8, (28, 28))
            Image.fromarray(np.clip(p, 0, 255).astype(np.uint8)).save(
                f"{sys.argv[1]}/{split}/{cls}/{i:03d}.png")
PY
/usr/bin/python3 "$src/tools/train_cnn.py" "$work/train" "$work/val" --arch circle \
  --epochs "$epochs" --finetune-epochs 1 --name tiny_circle --out "$work/model" \
  --export-reference 6
for f in tiny_circle_k10.onnx tiny_circle_k4.onnx tiny_circle_k3.onnx summary.json \
  reference/reference.json figures/circle_training.png figures/circle_kernels.png \
  figures/circle_kept_accuracy.png; do
  [ -s "$work/model/$f" ] || { echo "train_cnn.py --arch circle wrote no $f"; exit 1; }
done
# The summary and the metadata, from the files themselves.
/usr/bin/python3 - "$work/model" <<'PY'
import json, sys
import onnx
d = sys.argv[1]
s = json.load(open(f"{d}/summary.json"))
assert s["arch"] == "circle", s["arch"]
rank = s["kernel_rank"]
assert sorted(rank) == list(range(10)), rank
assert len(s["kernel_accuracy_lost"]) == 10
for k in (10, 4, 3):
    m = s["models"][f"k{k}"]
    # The best subset together: k distinct trained kernels, in ranking order (all of them for
    # k = 10).
    kept = m["kernels_kept"]
    assert m["kernels"] == k and len(set(kept)) == k, m
    assert kept == sorted(kept, key=rank.index), (kept, rank)
    assert k < 10 or kept == rank, (kept, rank)
    assert 0 <= m["val_accuracy"] <= 1 and m["bytes"] > 0, m
    meta = {p.key: p.value for p in onnx.load(f"{d}/tiny_circle_k{k}.onnx").metadata_props}
    assert meta["kestrel.arch"] == "circle", meta
    assert meta["kestrel.kernels"] == str(k), meta
    assert meta["kestrel.kernel_rank"] == ",".join(map(str, kept)), meta
    assert meta["kestrel.input_size"] == "28,28", meta
    assert meta["kestrel.classes"] == "other,target", meta
# Sliced, not zeroed: fewer parameters with fewer kernels.
p = [s["models"][f"k{k}"]["parameters"] for k in (10, 4, 3)]
assert p[0] > p[1] > p[2], p
print("summary and metadata: ok", p)
PY
KESTREL_CNN_MODELS="$work/model" KESTREL_CNN_CIRCLE=tiny_circle "$test_bin" \
  --gtest_filter='CnnParity.*:CnnCircle.*'
