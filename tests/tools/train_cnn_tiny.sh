#!/bin/bash
# CI's proof of the CNN path: toy patches -> tools/train_cnn.py (one epoch, a few dozen
# patches) -> ONNX with metadata, figures, summary and PyTorch reference outputs -> the cnn
# node (cv::dnn) on them, within 1e-4 of PyTorch (CnnParity). Exit 77 (skipped) where
# /usr/bin/python3 has no PyTorch.
# Usage: train_cnn_tiny.sh SOURCE_DIR CNN_TEST_BINARY WORK_DIR
set -euo pipefail
src=$1 test_bin=$2 work=$3
if ! /usr/bin/python3 -c "import torch, onnx, numpy, PIL, matplotlib" 2>/dev/null; then
  echo "skipped: /usr/bin/python3 lacks torch, onnx, numpy, PIL or matplotlib (Debian:"
  echo "python3-torch python3-onnx python3-matplotlib)"
  exit 77
fi
rm -rf "$work"
mkdir -p "$work"
# Toy patches: noisy gray squares, the crack class with a dark random walk across.
/usr/bin/python3 - "$work" <<'PY'
import os, sys
import numpy as np
from PIL import Image
rng = np.random.default_rng(7)
for split in ("train", "val"):
    for cls in ("crack", "no_crack"):
        os.makedirs(f"{sys.argv[1]}/{split}/{cls}")
        for i in range(24):
            p = 140 + rng.normal(0, 10, (64, 64))
            if cls == "crack":
                y = rng.uniform(16, 48)
                for x in range(64):
                    y = min(62.0, max(1.0, y + rng.normal(0, 0.8)))
                    p[int(y) - 1:int(y) + 2, x] -= 70
            Image.fromarray(np.clip(p, 0, 255).astype(np.uint8)).save(
                f"{sys.argv[1]}/{split}/{cls}/{i:03d}.png")
PY
/usr/bin/python3 "$src/tools/train_cnn.py" "$work/train" "$work/val" --widths 8 --gap \
  --epochs 1 --name tiny --out "$work/model" --export-reference 3
for f in tiny_fc8.onnx tiny_gap.onnx summary.json reference/reference.json figures/loss.png \
  figures/val_accuracy.png figures/convergence.png figures/kernels_fc8.png figures/cam_gap.png; do
  [ -s "$work/model/$f" ] || { echo "train_cnn.py wrote no $f"; exit 1; }
done
KESTREL_CNN_MODELS="$work/model" "$test_bin" --gtest_filter='CnnParity.*'
