#!/usr/bin/python3
"""Trains the thesis's CNNs and exports them for the `cnn` node: the crack CNN (section 2.3,
Table 2.2/2.4) and, with --arch circle, the circular-target CNN (section 2.4, Table 2.6).

The net: three convolution layers (5x5 x3, 3x3 x3, 3x3 x5 kernels), each followed by ReLU and
2x2 max pooling, then a fully connected layer of 64, 128 or 256 sigmoid neurons and a linear
layer to the classes (Table 2.4). One model is trained per --widths entry. With --gap a variant
for class activation maps is trained too (section 2.3.2, Fig 2.19): the same convolution layers
(with batch normalisation, which cv::dnn folds into them) without the last pooling, so the maps
keep a quarter of the input's resolution, then global average pooling and one linear layer to
the classes, so that CAM_c = sum_k w_{c,k} A_k over the last convolution maps A_k.
Training: Adam (--lr, --weight-decay) with a cosine decay over --epochs, cross-entropy, random
flips and quarter turns; the weights of the epoch with the best validation accuracy are kept;
seeded (--seed), deterministic on the CPU.

Data: the class folders that image_writer writes in "classes" mode, DIR/crack/*.png and
DIR/no_crack/*.png (any other class folders are classes too, sorted by name). Patches are read
as grayscale.

Writes to --out:
  <name>_fc<W>.onnx, <name>_gap.onnx   ONNX (opset 11, what OpenCV 4.6's cv::dnn reads), input
                                       "input" (N x C x H x W, (pixel - mean) * scale), output
                                       "prob" (softmax over the classes). The GAP model takes any
                                       input height and width (fully convolutional up to GAP).
  summary.json                         per model: accuracy on val (and --test), epochs, seconds,
                                       convergence seconds, parameters, file size.
  figures/*.png                        loss and validation accuracy per epoch per width (Fig
                                       2.13-2.15), convergence time per width (Fig 2.17), first
                                       layer kernels and the convolved images of one patch per
                                       model (Fig 2.16, 2.18), the GAP model's CAM (Fig 2.19).
  reference/ (--export-reference N)    N validation patches as PNG and one frame made of tiled
                                       patches, with every model's PyTorch output on them in
                                       reference.json, for the cv::dnn parity test.

ONNX metadata_props the `cnn` node reads (all strings):
  kestrel.input_size "W,H"   kestrel.channels "1"   kestrel.mean "m[,m,m]"   kestrel.scale "s"
  kestrel.swap_rb "0"|"1"    kestrel.classes "crack,no_crack"   kestrel.head "fc"|"gap"
  kestrel.fc_width "64" (fc head)   kestrel.trainer "tools/train_cnn.py"

--arch circle (thesis section 2.4, Table 2.6-2.8): the classifier of circular-target region
proposals. 28x28 gray patches (DIR/target/*.png, DIR/other/*.png, as synthetic_targets writes
them), one convolution layer of --kernels 7x7 kernels with ReLU, a 2x2 max pooling (ours, not
the thesis's: without it the hidden layer would hold 22*22*K*64 weights, over 1 MB for K = 10;
with it 11*11*K*64), a hidden layer of 64 sigmoid neurons, a linear layer to the 2 classes.
Training per Table 2.7: SGD (--lr 0.001, --momentum 0.9), cross-entropy, until the training
accuracy reaches --goal (0.98) or --epochs run out; the best validation epoch's weights kept.
Selective kernels (Fig 2.27-2.28): the trained kernels are ranked by the validation accuracy
lost when each alone is zeroed (ties: the larger L2 norm first), and for each k of --keep one
model keeps the k that together keep the most validation accuracy with the others zeroed
(every subset tried while there are at most 300, else the best k of the ranking): the same
kernels and the hidden layer's weights of their channels only (sliced: the k-kernel model
is smaller and cheaper), then up to --finetune-epochs (200) of training of the whole smaller
net from there, to the same --goal (--finetune all, the default), or of its FC layers alone
with the convolution frozen (--finetune fc). Its channel c is the trained kernel
kestrel.kernel_rank[c] (the kept kernels in ranking order). ONNX layers are named conv, conv_relu, pool, flatten, fc,
fc_sigmoid, out, softmax, so that the cnn node's layer_ms.<layer> metrics sum to Table 2.8's
convolution (conv) and fully connected (fc, fc_sigmoid, out) times.
Writes <name>_k<k>.onnx per k (input 1 x 1 x 28 x 28, dynamic batch, output "prob"),
summary.json (per model: validation and --test accuracy before and after the fine-tune,
kernels kept, parameters, bytes; the ranking and the accuracy lost per zeroed kernel),
figures/circle_training.png (loss, training and validation accuracy per epoch),
figures/circle_kernels.png (the kernels with their rank), figures/circle_kept_accuracy.png
(accuracy per kept-kernel count) and, with --export-reference, the reference patches.
Extra metadata: kestrel.arch "circle", kestrel.kernels "k", kestrel.kernel_rank "i,j,...".

Quick run (CI): --epochs 1 --limit 40 --widths 8 trains in seconds.
Example:
  /usr/bin/python3 tools/train_cnn.py data/crack/train data/crack/val --test data/crack/test \
      --widths 64 128 256 --gap --out build/crack_cnn
  /usr/bin/python3 tools/train_cnn.py data/targets/train data/targets/val --arch circle \
      --kernels 10 --keep 10 4 3 --name circle_cnn --out build/circle_cnn
"""

import argparse
import json
import os
import random
import sys
import time

import numpy as np

try:
    import torch
    import torch.nn as nn
    import torch.nn.functional as F
except ImportError:  # the ctest treats exit code 77 as "skipped"
    print("train_cnn.py: PyTorch is not installed (Debian: python3-torch)", file=sys.stderr)
    sys.exit(77)
try:
    import onnx
    from PIL import Image
except ImportError as e:  # the ctest treats exit code 77 as "skipped"
    print(f"train_cnn.py: {e.name} is not installed (Debian: python3-torch python3-onnx "
          "python3-pil python3-matplotlib)", file=sys.stderr)
    sys.exit(77)

PATCH = 64


def log(*args):
    print("train_cnn:", *args, flush=True)


# ---- data ---------------------------------------------------------------------------------


def read_folder(root, classes=None, limit=0, seed=0, size=PATCH):
    """Patches of the class folders of `root` as uint8 arrays N x H x W, labels, class names."""
    if not os.path.isdir(root):
        sys.exit(f"train_cnn.py: '{root}' is not a folder")
    if classes is None:
        classes = sorted(d for d in os.listdir(root) if os.path.isdir(os.path.join(root, d)))
    if len(classes) < 2:
        sys.exit(f"train_cnn.py: '{root}' needs at least two class folders, has {classes}")
    images, labels = [], []
    rng = random.Random(seed)
    for label, name in enumerate(classes):
        folder = os.path.join(root, name)
        files = sorted(f for f in os.listdir(folder) if f.lower().endswith(".png")) \
            if os.path.isdir(folder) else []
        if not files:
            sys.exit(f"train_cnn.py: no PNG patches in '{folder}'")
        if limit and len(files) > limit:
            files = sorted(rng.sample(files, limit))
        for f in files:
            img = np.asarray(Image.open(os.path.join(folder, f)).convert("L"))
            if img.shape != (size, size):
                sys.exit(f"train_cnn.py: '{os.path.join(folder, f)}' is {img.shape[1]}x"
                         f"{img.shape[0]}, the net takes {size}x{size} patches")
            images.append(img)
            labels.append(label)
    return np.stack(images), np.array(labels, dtype=np.int64), classes


def load_sets(args, size):
    """The training, validation and (--test) test sets as tensors, with the validation images
    as read (for the figures and the reference), the class names and the pixel mean and scale.
    One mean and scale for all pixels, from the training set, stored in the model; rounded as
    the metadata stores them, so PyTorch and cv::dnn see the same inputs."""
    xi, y, classes = read_folder(args.train, limit=args.limit, seed=args.seed, size=size)
    xvi, yv, _ = read_folder(args.val, classes, limit=args.limit, seed=args.seed, size=size)
    mean = float(f"{float(xi.mean()):.6g}")
    scale = float(f"{1.0 / max(1.0, float(xi.std())):.6g}")
    x, xv = to_tensor(xi, mean, scale), to_tensor(xvi, mean, scale)
    y, yv = torch.from_numpy(y), torch.from_numpy(yv)
    log(f"{len(x)} training and {len(xv)} validation patches, classes {classes}, "
        f"mean {mean:.2f}, scale {scale:.5f}")
    test = None
    if args.test:
        xti, yt, _ = read_folder(args.test, classes, size=size)
        test = (to_tensor(xti, mean, scale), torch.from_numpy(yt))
    return x, y, xv, yv, xvi, test, classes, mean, scale


def to_tensor(images, mean, scale):
    return (torch.from_numpy(images.astype(np.float32))[:, None] - mean) * scale


def augment(x):
    """Random flips and quarter turns: a crack stays a crack under all of them."""
    if random.random() < 0.5:
        x = torch.flip(x, [3])
    if random.random() < 0.5:
        x = torch.flip(x, [2])
    return torch.rot90(x, random.randrange(4), [2, 3])


# ---- the nets (Table 2.4) -----------------------------------------------------------------


class Features(nn.Module):
    """Table 2.4's convolution layers: 5x5 x3, 3x3 x3, 3x3 x5, ReLU, 2x2 max pooling (the last
    pooling left out when `last_pool` is False: the GAP variant keeps the maps at stride 4).

    `batch_norm` puts a batch normalisation before each ReLU (the GAP variant): with five
    maps averaged over the whole patch, plain ReLUs often all die in the first epoch and the
    net stays at chance; cv::dnn folds the normalisation into the convolution."""

    def __init__(self, channels=1, last_pool=True, batch_norm=False):
        super().__init__()
        self.conv1 = nn.Conv2d(channels, 3, 5, padding=2)
        self.conv2 = nn.Conv2d(3, 3, 3, padding=1)
        self.conv3 = nn.Conv2d(3, 5, 3, padding=1)
        norm = nn.BatchNorm2d if batch_norm else (lambda c: nn.Identity())
        self.bn1, self.bn2, self.bn3 = norm(3), norm(3), norm(5)
        self.last_pool = last_pool

    def forward(self, x, keep=None):
        x = F.max_pool2d(F.relu(self.bn1(self.conv1(x))), 2)
        if keep is not None:
            keep.append(x)
        x = F.max_pool2d(F.relu(self.bn2(self.conv2(x))), 2)
        if keep is not None:
            keep.append(x)
        x = F.relu(self.bn3(self.conv3(x)))
        if self.last_pool:
            x = F.max_pool2d(x, 2)
        if keep is not None:
            keep.append(x)
        return x


class FcNet(nn.Module):
    """Table 2.4: the convolution layers, `width` sigmoid neurons, a linear layer to classes."""

    def __init__(self, width, classes, channels=1):
        super().__init__()
        self.features = Features(channels)
        self.fc = nn.Linear(5 * (PATCH // 8) ** 2, width)
        self.out = nn.Linear(width, classes)

    def forward(self, x):
        return self.out(torch.sigmoid(self.fc(torch.flatten(self.features(x), 1))))


class GapNet(nn.Module):
    """Section 2.3.2: convolution layers, global average pooling, one linear layer, so the
    class scores are the average over the maps of CAM_c = sum_k w_{c,k} A_k (plus the bias)."""

    def __init__(self, classes, channels=1):
        super().__init__()
        self.features = Features(channels, last_pool=False, batch_norm=True)
        self.out = nn.Linear(5, classes)

    def forward(self, x):
        return self.out(torch.flatten(F.adaptive_avg_pool2d(self.features(x), 1), 1))

    def cam(self, x):
        """Per-class maps sum_k w_{c,k} A_k + b_c at the feature resolution."""
        a = self.features(x)
        return torch.einsum("ck,nkhw->nchw", self.out.weight, a) + self.out.bias[None, :, None, None]


class WithSoftmax(nn.Module):
    def __init__(self, net):
        super().__init__()
        self.net = net

    def forward(self, x):
        return torch.softmax(self.net(x), 1)


# ---- training -----------------------------------------------------------------------------


def accuracy(net, x, y, batch=512):
    net.eval()
    hits = 0
    predicted = []
    with torch.no_grad():
        for i in range(0, len(x), batch):
            p = net(x[i:i + batch]).argmax(1)
            predicted.append(p)
            hits += int((p == y[i:i + batch]).sum())
    net.train()
    return hits / max(1, len(x)), torch.cat(predicted) if predicted else torch.empty(0)


def train(net, x, y, xv, yv, args, name):
    opt = torch.optim.Adam(net.parameters(), lr=args.lr, weight_decay=args.weight_decay)
    # Cosine decay to 0 over the run: the last epochs settle instead of jumping around.
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, max(1, args.epochs))
    history = {"loss": [], "val_accuracy": [], "seconds": []}
    start = time.perf_counter()
    n = len(x)
    best_acc, best_state = -1.0, None
    for epoch in range(args.epochs):
        order = torch.randperm(n)
        total = 0.0
        for i in range(0, n, args.batch):
            idx = order[i:i + args.batch]
            out = net(augment(x[idx]))
            loss = F.cross_entropy(out, y[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss) * len(idx)
        sched.step()
        acc, _ = accuracy(net, xv, yv)
        history["loss"].append(total / n)
        history["val_accuracy"].append(acc)
        history["seconds"].append(time.perf_counter() - start)
        if acc > best_acc:
            best_acc, history["best_epoch"] = acc, epoch + 1
            best_state = {k: v.clone() for k, v in net.state_dict().items()}
        log(f"{name} epoch {epoch + 1}/{args.epochs}: loss {total / n:.4f}, val accuracy "
            f"{100 * acc:.2f}%")
    # The weights of the best validation epoch: the accuracy of these small nets swings by a
    # few points from one epoch to the next.
    if best_state is not None:
        net.load_state_dict(best_state)
    return history


def convergence_seconds(history):
    """Fig 2.17's convergence time: seconds until the validation accuracy first comes within
    0.5 percentage points of its best."""
    best = max(history["val_accuracy"])
    for acc, s in zip(history["val_accuracy"], history["seconds"]):
        if acc >= best - 0.005:
            return s
    return history["seconds"][-1]


# ---- export -------------------------------------------------------------------------------


def export(net, path, meta, dynamic, size=PATCH, rename=None):
    """`net` with a softmax as ONNX at `path` (a dynamic batch; with `dynamic` also any height
    and width, else size x size), `rename(path)` run on the file, then `meta` as its
    metadata_props."""
    net.eval()
    dummy = torch.zeros(1, 1, size, size)
    axes = {"input": {0: "batch", 2: "height", 3: "width"}, "prob": {0: "batch"}} if dynamic \
        else {"input": {0: "batch"}, "prob": {0: "batch"}}
    torch.onnx.export(WithSoftmax(net), dummy, path, opset_version=11, input_names=["input"],
                      output_names=["prob"], dynamic_axes=axes, do_constant_folding=True)
    if rename:
        rename(path)
    model = onnx.load(path)
    for k, v in meta.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = k, str(v)
    onnx.checker.check_model(model)
    onnx.save(model, path)
    net.train()


# ---- figures ------------------------------------------------------------------------------


def figures(results, models, sample, mean, scale, out):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    os.makedirs(out, exist_ok=True)
    for key, ylabel, fname, title in (
            ("loss", "training loss (cross-entropy)", "loss.png", "Error drop during training (Fig 2.13)"),
            ("val_accuracy", "validation accuracy", "val_accuracy.png",
             "Accuracy on the validation set (Fig 2.14-2.15)")):
        fig, ax = plt.subplots(figsize=(6, 4))
        for name, r in results.items():
            h = r["history"]
            ax.plot(range(1, len(h[key]) + 1), h[key], marker=".", label=name)
        ax.set_xlabel("epoch")
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        ax.grid(True, alpha=0.3)
        ax.legend()
        fig.tight_layout()
        fig.savefig(os.path.join(out, fname), dpi=100)
        plt.close(fig)

    fig, ax = plt.subplots(figsize=(5, 4))
    names = list(results)
    ax.bar(names, [results[n]["convergence_seconds"] for n in names], color="tab:blue")
    ax.set_ylabel("seconds to converge")
    ax.set_title("Convergence time per FC width (Fig 2.17)")
    fig.tight_layout()
    fig.savefig(os.path.join(out, "convergence.png"), dpi=100)
    plt.close(fig)

    x = to_tensor(sample[None], mean, scale)
    for name, net in models.items():
        maps = []
        with torch.no_grad():
            net.features(x, keep=maps)
        k = net.features.conv1.weight.detach()[:, 0]
        cols = max(1 + k.shape[0], max(m.shape[1] for m in maps))
        fig, axes = plt.subplots(1 + len(maps), cols, figsize=(1.6 * cols, 1.6 * (1 + len(maps))))
        for a in axes.flat:
            a.axis("off")
        axes[0, 0].imshow(sample, cmap="gray", vmin=0, vmax=255)
        axes[0, 0].set_title("patch", fontsize=8)
        for i in range(k.shape[0]):
            axes[0, 1 + i].imshow(k[i], cmap="gray", interpolation="nearest")
            axes[0, 1 + i].set_title(f"conv1 kernel {i + 1}", fontsize=8)
        for row, m in enumerate(maps, start=1):
            for i in range(m.shape[1]):
                axes[row, i].imshow(m[0, i], cmap="gray")
                axes[row, i].set_title(f"layer {row} map {i + 1}", fontsize=8)
        fig.suptitle(f"{name}: first layer kernels and convolved images (Fig 2.16, 2.18)",
                     fontsize=9)
        fig.tight_layout()
        fig.savefig(os.path.join(out, f"kernels_{name}.png"), dpi=100)
        plt.close(fig)
        if isinstance(net, GapNet):
            with torch.no_grad():
                cam = net.cam(x)[0]
            fig, axes = plt.subplots(1, 1 + cam.shape[0], figsize=(2.2 * (1 + cam.shape[0]), 2.4))
            axes[0].imshow(sample, cmap="gray", vmin=0, vmax=255)
            axes[0].set_title("patch", fontsize=8)
            for c in range(cam.shape[0]):
                axes[1 + c].imshow(cam[c], cmap="jet")
                axes[1 + c].set_title(f"CAM class {c}", fontsize=8)
            for a in axes:
                a.axis("off")
            fig.tight_layout()
            fig.savefig(os.path.join(out, f"cam_{name}.png"), dpi=100)
            plt.close(fig)


# ---- the circle-target net (thesis section 2.4, Table 2.6-2.8) ----------------------------

CIRCLE_PATCH = 28


class CircleNet(nn.Module):
    """Table 2.6: a 28x28 gray patch, one convolution layer of K 7x7 kernels (ReLU), a hidden
    layer of 64 sigmoid neurons (as Table 2.4's) and a linear layer to the 2 classes.

    The 2x2 max pooling after the convolution is ours, not the thesis's: without it the hidden
    layer takes the 22x22 maps whole, 22*22*K*64 weights (over 1 MB of floats for K = 10);
    with it 11*11*K*64. Module names are the ONNX layer names (conv, fc, out), so the node's
    per-layer metrics add up to Table 2.8's convolution and fully-connected times."""

    def __init__(self, kernels, classes):
        super().__init__()
        self.conv = nn.Conv2d(1, kernels, 7)
        side = (CIRCLE_PATCH - 6) // 2
        self.fc = nn.Linear(kernels * side * side, 64)
        self.out = nn.Linear(64, classes)

    def maps(self, x):
        return F.relu(self.conv(x))

    def forward(self, x):
        h = F.max_pool2d(self.maps(x), 2)
        return self.out(torch.sigmoid(self.fc(torch.flatten(h, 1))))


def keep_kernels(net, keep):
    """A CircleNet with only the kernels `keep` (indices into net's, in that order): the same
    trained kernels, and the hidden layer's weights of those channels only, so the smaller net
    computes what `net` computes with the other kernels zeroed, at k/K of the cost."""
    k, classes = len(keep), net.out.out_features
    small = CircleNet(k, classes)
    idx = torch.tensor(keep, dtype=torch.long)
    with torch.no_grad():
        small.conv.weight.copy_(net.conv.weight[idx])
        small.conv.bias.copy_(net.conv.bias[idx])
        w = net.fc.weight.reshape(net.fc.out_features, net.conv.out_channels, -1)
        small.fc.weight.copy_(w[:, idx].reshape(net.fc.out_features, -1))
        small.fc.bias.copy_(net.fc.bias)
        small.out.load_state_dict(net.out.state_dict())
    return small


def rank_kernels(net, xv, yv):
    """Kernels best first: by the validation accuracy lost when each alone is zeroed (its maps
    are then 0 after the ReLU, as if it were not there), ties by the kernel's L2 norm."""
    base, _ = accuracy(net, xv, yv)
    lost, norms = [], []
    for i in range(net.conv.out_channels):
        saved_w = net.conv.weight[i].detach().clone()
        saved_b = net.conv.bias[i].detach().clone()
        with torch.no_grad():
            net.conv.weight[i].zero_()
            net.conv.bias[i].zero_()
        acc, _ = accuracy(net, xv, yv)
        with torch.no_grad():
            net.conv.weight[i].copy_(saved_w)
            net.conv.bias[i].copy_(saved_b)
        lost.append(base - acc)
        norms.append(float(saved_w.norm()))
    order = sorted(range(len(lost)), key=lambda i: (-lost[i], -norms[i], i))
    return order, lost, norms


def best_subset(net, xv, yv, k, ranking, most=300):
    """The k kernels that together keep the most validation accuracy with the others zeroed:
    every subset when there are at most `most` of them (120 for 3 of 10), else the best k of
    `ranking`. Kernels that matter alone may repeat each other; the best three together need
    not be the best three apart. In ranking order; ties go to the subset ranked higher."""
    import itertools
    import math
    n = net.conv.out_channels
    if k >= n or math.comb(n, k) > most:
        return ranking[:k]
    saved_w = net.conv.weight.detach().clone()
    saved_b = net.conv.bias.detach().clone()
    position = {c: i for i, c in enumerate(ranking)}
    best, best_key = None, None
    for subset in itertools.combinations(range(n), k):
        with torch.no_grad():
            net.conv.weight.zero_()
            net.conv.bias.zero_()
            for c in subset:
                net.conv.weight[c].copy_(saved_w[c])
                net.conv.bias[c].copy_(saved_b[c])
        acc, _ = accuracy(net, xv, yv)
        key = (-acc, sorted(position[c] for c in subset))
        if best_key is None or key < best_key:
            best, best_key = subset, key
    with torch.no_grad():
        net.conv.weight.copy_(saved_w)
        net.conv.bias.copy_(saved_b)
    return sorted(best, key=lambda c: position[c])


def train_sgd(net, params, x, y, xv, yv, args, name, epochs, goal=None, keep_initial=False):
    """Table 2.7: SGD (--lr, --momentum), cross-entropy, until the training accuracy reaches
    `goal` or `epochs` have run; the weights of the best validation epoch are kept (with
    `keep_initial` the weights before the first epoch compete too: a fine-tune that only
    loses accuracy leaves the net as it was)."""
    opt = torch.optim.SGD(params, lr=args.lr, momentum=args.momentum)
    history = {"loss": [], "train_accuracy": [], "val_accuracy": [], "seconds": []}
    start = time.perf_counter()
    n = len(x)
    best_acc, best_state = -1.0, None
    if keep_initial:
        best_acc, _ = accuracy(net, xv, yv)
        best_state = {k: v.clone() for k, v in net.state_dict().items()}
        history["best_epoch"] = 0
    for epoch in range(epochs):
        order = torch.randperm(n)
        total = 0.0
        for i in range(0, n, args.batch):
            idx = order[i:i + args.batch]
            loss = F.cross_entropy(net(augment(x[idx])), y[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss) * len(idx)
        train_acc, _ = accuracy(net, x, y)
        acc, _ = accuracy(net, xv, yv)
        history["loss"].append(total / n)
        history["train_accuracy"].append(train_acc)
        history["val_accuracy"].append(acc)
        history["seconds"].append(time.perf_counter() - start)
        if acc > best_acc:
            best_acc, history["best_epoch"] = acc, epoch + 1
            best_state = {k: v.clone() for k, v in net.state_dict().items()}
        log(f"{name} epoch {epoch + 1}/{epochs}: loss {total / n:.4f}, training accuracy "
            f"{100 * train_acc:.2f}%, val accuracy {100 * acc:.2f}%")
        if goal is not None and train_acc >= goal:
            log(f"{name}: training accuracy goal {100 * goal:.1f}% reached")
            break
    if best_state is not None:
        net.load_state_dict(best_state)
    return history


def name_layers(path):
    """Renames the ONNX nodes after the modules (conv, fc, out and their activations), so that
    cv::dnn's layer names, and the cnn node's layer_ms.<layer> metrics, are recognisable."""
    model = onnx.load(path)
    names = {"Conv": "conv", "Relu": "conv_relu", "MaxPool": "pool", "Flatten": "flatten",
             "Sigmoid": "fc_sigmoid", "Softmax": "softmax"}
    gemms = iter(["fc", "out"])
    used = set()
    for node in model.graph.node:
        name = next(gemms) if node.op_type == "Gemm" else names.get(node.op_type)
        if name is None or name in used:
            name = node.name.strip("/").replace("/", "_") or node.op_type.lower()
        used.add(name)
        node.name = name
    onnx.save(model, path)


def circle_figures(trained, results, ranking, lost, out):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    os.makedirs(out, exist_ok=True)
    h = trained["history"]
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    epochs = range(1, len(h["loss"]) + 1)
    ax[0].plot(epochs, h["loss"], marker=".")
    ax[0].set_xlabel("epoch")
    ax[0].set_ylabel("training loss (cross-entropy)")
    ax[0].set_title("Error drop during training")
    ax[1].plot(epochs, h["train_accuracy"], marker=".", label="training")
    ax[1].plot(epochs, h["val_accuracy"], marker=".", label="validation")
    ax[1].set_xlabel("epoch")
    ax[1].set_ylabel("accuracy")
    ax[1].set_title("Accuracy per epoch (goal: Table 2.7)")
    ax[1].legend()
    for a in ax:
        a.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(os.path.join(out, "circle_training.png"), dpi=100)
    plt.close(fig)

    w = trained["net"].conv.weight.detach()[:, 0]
    cols = len(w)
    fig, axes = plt.subplots(1, cols, figsize=(1.6 * cols, 2.0), squeeze=False)
    rank_of = {k: r for r, k in enumerate(ranking)}
    for i in range(cols):
        a = axes[0, i]
        a.imshow(w[i], cmap="gray", interpolation="nearest")
        a.set_title(f"kernel {i}\nrank {rank_of[i] + 1}, {-100 * lost[i]:+.1f}%", fontsize=8)
        a.axis("off")
    fig.suptitle("Trained 7x7 kernels, their rank and the validation accuracy change without "
                 "each (Fig 2.27-2.28)", fontsize=9)
    fig.tight_layout()
    fig.savefig(os.path.join(out, "circle_kernels.png"), dpi=100)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 4))
    ks = [r["kernels"] for r in results.values()]
    before = [r["val_accuracy_before_finetune"] for r in results.values()]
    after = [r["val_accuracy"] for r in results.values()]
    pos = np.arange(len(ks))
    ax.bar(pos - 0.2, before, 0.4, label="kept kernels only")
    ax.bar(pos + 0.2, after, 0.4, label="after the fine-tune")
    ax.set_xticks(pos)
    ax.set_xticklabels([str(k) for k in ks])
    ax.set_xlabel("kernels kept")
    ax.set_ylabel("validation accuracy")
    ax.set_ylim(0, 1)
    ax.set_title("Selective kernels: accuracy per kept-kernel count")
    ax.legend(loc="lower right")
    ax.grid(True, alpha=0.3, axis="y")
    fig.tight_layout()
    fig.savefig(os.path.join(out, "circle_kept_accuracy.png"), dpi=100)
    plt.close(fig)


def main_circle(args):
    """--arch circle: trains the K-kernel net, ranks its kernels, writes the kept-k models."""
    if args.kernels < 1:
        sys.exit("train_cnn.py: --kernels must be at least 1")
    keep = list(dict.fromkeys(args.keep))  # in the order given, each once
    for k in keep:
        if not 1 <= k <= args.kernels:
            sys.exit(f"train_cnn.py: --keep {k} is not between 1 and --kernels {args.kernels}")
    x, y, xv, yv, xvi, test, classes, mean, scale = load_sets(args, CIRCLE_PATCH)
    os.makedirs(args.out, exist_ok=True)

    torch.manual_seed(args.seed)
    random.seed(args.seed)
    np.random.seed(args.seed)
    net = CircleNet(args.kernels, len(classes))
    history = train_sgd(net, net.parameters(), x, y, xv, yv, args, f"k{args.kernels}",
                        args.epochs, goal=args.goal)
    trained_acc, _ = accuracy(net, xv, yv)
    ranking, lost, norms = rank_kernels(net, xv, yv)
    log(f"kernel ranking {ranking}; validation accuracy lost per zeroed kernel "
        f"{[round(100 * v, 2) for v in lost]}%")

    base_meta = {"kestrel.input_size": f"{CIRCLE_PATCH},{CIRCLE_PATCH}", "kestrel.channels": "1",
                 "kestrel.mean": f"{mean:.6g}", "kestrel.scale": f"{scale:.6g}",
                 "kestrel.swap_rb": "0", "kestrel.classes": ",".join(classes),
                 "kestrel.head": "fc", "kestrel.fc_width": "64", "kestrel.arch": "circle",
                 "kestrel.trainer": "tools/train_cnn.py"}
    results, models = {}, {}
    for k in keep:
        tag = f"k{k}"
        kept = best_subset(net, xv, yv, k, ranking)
        small = keep_kernels(net, kept)
        before, _ = accuracy(small, xv, yv)
        tuned = None
        if k < args.kernels and args.finetune_epochs > 0:
            # fc: the kept kernels stay as trained and the FC layers adapt to the missing maps;
            # all: the kept kernels, as trained, are the start of a training of the whole
            # smaller net (with only 3 or 4 maps left the kernels must take over the work of
            # the dropped ones: FC alone recovers 5-10 points less).
            torch.manual_seed(args.seed)
            random.seed(args.seed)
            frozen = args.finetune == "fc"
            for p in small.conv.parameters():
                p.requires_grad_(not frozen)
            params = list(small.fc.parameters()) + list(small.out.parameters())
            if not frozen:
                params += list(small.conv.parameters())
            tuned = train_sgd(small, params, x, y, xv, yv, args, f"{tag} fine-tune",
                              args.finetune_epochs, goal=None if frozen else args.goal,
                              keep_initial=True)
            for p in small.conv.parameters():
                p.requires_grad_(True)
        after, _ = accuracy(small, xv, yv)
        path = os.path.join(args.out, f"{args.name}_{tag}.onnx")
        meta = dict(base_meta, **{"kestrel.kernels": str(k),
                                  "kestrel.kernel_rank": ",".join(str(i) for i in kept)})
        export(small, path, meta, dynamic=False, size=CIRCLE_PATCH, rename=name_layers)
        r = {"file": os.path.basename(path), "bytes": os.path.getsize(path),
             "parameters": sum(p.numel() for p in small.parameters()),
             "conv_parameters": sum(p.numel() for p in small.conv.parameters()),
             "fc_parameters": sum(p.numel() for p in small.fc.parameters()) +
             sum(p.numel() for p in small.out.parameters()),
             "kernels": k, "kernels_kept": kept,
             "val_accuracy_before_finetune": before, "val_accuracy": after,
             "finetune": tuned}
        log(f"{tag}: validation accuracy {100 * before:.2f}% with the kept kernels"
            + (f", {100 * after:.2f}% after the fine-tune ({args.finetune})" if tuned else ""))
        if test is not None:
            acc, pred = accuracy(small, *test)
            r["test_accuracy"] = acc
            r["test_confusion"] = {
                classes[t]: {classes[p]: int(((test[1] == t) & (pred == p)).sum())
                             for p in range(len(classes))}
                for t in range(len(classes))}
            log(f"{tag}: test accuracy {100 * acc:.2f}% on {len(test[0])} patches")
        results[tag] = r
        models[tag] = small

    summary = {"arch": "circle", "classes": classes, "mean": mean, "scale": scale,
               "train_patches": len(x), "val_patches": len(xv),
               "test_patches": len(test[0]) if test else 0, "seed": args.seed,
               "optimizer": {"name": "SGD", "lr": args.lr, "momentum": args.momentum,
                             "batch": args.batch, "goal": args.goal},
               "trained": {"kernels": args.kernels, "val_accuracy": trained_acc,
                           "epochs": len(history["loss"]),
                           "best_epoch": history.get("best_epoch"),
                           "training_accuracy": history["train_accuracy"][-1]
                           if history["train_accuracy"] else None,
                           "goal_reached": bool(history["train_accuracy"]) and
                           history["train_accuracy"][-1] >= args.goal,
                           "seconds": history["seconds"][-1] if history["seconds"] else 0.0,
                           "history": history},
               "kernel_rank": ranking, "kernel_accuracy_lost": lost, "kernel_norm": norms,
               "models": results}
    with open(os.path.join(args.out, "summary.json"), "w") as f:
        json.dump(summary, f, indent=1)
    if args.export_reference:
        write_reference(models, xvi, mean, scale, args)
    if not args.no_figures:
        circle_figures({"net": net, "history": history}, results, ranking, lost,
                       os.path.join(args.out, "figures"))
    log(f"wrote {', '.join(r['file'] for r in results.values())} and summary.json to {args.out}")


# ---- main ---------------------------------------------------------------------------------


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("train", help="training patches: class folders of PNGs")
    ap.add_argument("val", help="validation patches (accuracy per epoch)")
    ap.add_argument("--test", help="held-out patches, evaluated once at the end")
    ap.add_argument("--out", required=True, help="output folder")
    ap.add_argument("--name", default="crack_cnn", help="model file name prefix")
    ap.add_argument("--widths", type=int, nargs="*", default=[64, 128, 256],
                    help="FC widths to train (Table 2.4); none: only --gap")
    ap.add_argument("--gap", action="store_true", help="also train the GAP variant for CAM")
    ap.add_argument("--arch", choices=["crack", "circle"], default="crack",
                    help="crack: Table 2.4's nets (64x64); circle: Table 2.6's (28x28)")
    ap.add_argument("--epochs", type=int, default=None,
                    help="most epochs (default crack 30, circle 200)")
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--lr", type=float, default=None,
                    help="learning rate (default crack 3e-3 for Adam, circle 1e-3 for SGD)")
    ap.add_argument("--weight-decay", type=float, default=1e-4, help="crack: Adam's")
    ap.add_argument("--momentum", type=float, default=0.9, help="circle: SGD's (Table 2.7)")
    ap.add_argument("--goal", type=float, default=0.98,
                    help="circle: stop once the training accuracy reaches this (Table 2.7)")
    ap.add_argument("--kernels", type=int, default=10, help="circle: 7x7 kernels to train")
    ap.add_argument("--keep", type=int, nargs="+", default=[10, 4, 3],
                    help="circle: write a model with the best k kernels for each k")
    ap.add_argument("--finetune-epochs", type=int, default=200,
                    help="circle: epochs of fine-tune per kept-kernel model")
    ap.add_argument("--finetune", choices=["all", "fc"], default="all",
                    help="circle: what the fine-tune of a kept-kernel model trains: the whole "
                    "net from the kept kernels, or only the FC layers (conv frozen)")
    ap.add_argument("--limit", type=int, default=0, help="at most this many patches per class")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    ap.add_argument("--no-figures", action="store_true")
    ap.add_argument("--export-reference", type=int, default=0, metavar="N",
                    help="write N validation patches and PyTorch's outputs for the parity test")
    args = ap.parse_args()
    if args.epochs is None:
        args.epochs = 200 if args.arch == "circle" else 30
    if args.lr is None:
        args.lr = 1e-3 if args.arch == "circle" else 3e-3
    torch.set_num_threads(args.threads)
    torch.use_deterministic_algorithms(True)
    if args.arch == "circle":
        return main_circle(args)
    if not args.widths and not args.gap:
        sys.exit("train_cnn.py: nothing to train (no --widths and no --gap)")

    torch.manual_seed(args.seed)
    random.seed(args.seed)
    np.random.seed(args.seed)

    x, y, xv, yv, xvi, test, classes, mean, scale = load_sets(args, PATCH)

    os.makedirs(args.out, exist_ok=True)
    base_meta = {"kestrel.input_size": f"{PATCH},{PATCH}", "kestrel.channels": "1",
                 "kestrel.mean": f"{mean:.6g}", "kestrel.scale": f"{scale:.6g}",
                 "kestrel.swap_rb": "0", "kestrel.classes": ",".join(classes),
                 "kestrel.trainer": "tools/train_cnn.py"}
    plan = [(f"fc{w}", w) for w in args.widths] + ([("gap", None)] if args.gap else [])
    results, models = {}, {}
    for tag, width in plan:
        # The same initial draw and augmentation whatever came before.
        torch.manual_seed(args.seed)
        random.seed(args.seed)
        np.random.seed(args.seed)
        net = FcNet(width, len(classes)) if width else GapNet(len(classes))
        history = train(net, x, y, xv, yv, args, tag)
        path = os.path.join(args.out, f"{args.name}_{tag}.onnx")
        meta = dict(base_meta, **({"kestrel.head": "fc", "kestrel.fc_width": str(width)} if width
                                  else {"kestrel.head": "gap"}))
        export(net, path, meta, dynamic=width is None)
        r = {"file": os.path.basename(path), "bytes": os.path.getsize(path),
             "parameters": sum(p.numel() for p in net.parameters()),
             "fc_width": width, "head": "fc" if width else "gap", "epochs": args.epochs,
             "seconds": history["seconds"][-1] if history["seconds"] else 0.0,
             "convergence_seconds": convergence_seconds(history) if history["seconds"] else 0.0,
             "val_accuracy": max(history["val_accuracy"]) if history["val_accuracy"] else None,
             "best_epoch": history.get("best_epoch"),
             "history": history}
        if test is not None:
            acc, pred = accuracy(net, *test)
            r["test_accuracy"] = acc
            r["test_confusion"] = {classes[t]: {classes[p]: int(((test[1] == t) & (pred == p)).sum())
                                                for p in range(len(classes))}
                                   for t in range(len(classes))}
            log(f"{tag}: test accuracy {100 * acc:.2f}% on {len(test[0])} patches")
        results[tag] = r
        models[tag] = net

    summary = {"classes": classes, "mean": mean, "scale": scale, "train_patches": len(x),
               "val_patches": len(xv), "test_patches": len(test[0]) if test else 0,
               "seed": args.seed, "models": results}
    with open(os.path.join(args.out, "summary.json"), "w") as f:
        json.dump(summary, f, indent=1)

    if args.export_reference:
        write_reference(models, xvi, mean, scale, args)
    if not args.no_figures:
        figures(results, models, xvi[0] if yv[0] == 0 else xvi[int(yv.argmin())], mean, scale,
                os.path.join(args.out, "figures"))
    log(f"wrote {', '.join(r['file'] for r in results.values())} and summary.json to {args.out}")


def write_reference(models, images, mean, scale, args):
    """Patches and a tiled frame as PNG plus every model's PyTorch softmax on them: the C++
    parity test runs the same PNGs through the `cnn` node (cv::dnn) and compares."""
    folder = os.path.join(args.out, "reference")
    os.makedirs(folder, exist_ok=True)
    n = min(args.export_reference, len(images))
    pick = np.linspace(0, len(images) - 1, n).astype(int)
    names = []
    for i, j in enumerate(pick):
        names.append(f"patch_{i}.png")
        Image.fromarray(images[j]).save(os.path.join(folder, names[-1]))
    # A frame of 2 x 3 patches, 192 x 128: the GAP model on a whole frame (frame mode).
    tiles = [images[pick[i % n]] for i in range(6)]
    frame = np.vstack([np.hstack(tiles[0:3]), np.hstack(tiles[3:6])])
    Image.fromarray(frame).save(os.path.join(folder, "frame.png"))
    ref = {"patches": names, "frame": "frame.png", "models": {}}
    x = to_tensor(images[pick], mean, scale)
    xf = to_tensor(frame[None], mean, scale)
    for tag, net in models.items():
        net.eval()
        with torch.no_grad():
            entry = {"patch_prob": torch.softmax(net(x), 1).tolist()}
            if isinstance(net, GapNet):
                entry["frame_prob"] = torch.softmax(net(xf), 1)[0].tolist()
                entry["frame_cam_shape"] = list(net.cam(xf).shape[2:])
        ref["models"][f"{args.name}_{tag}.onnx"] = entry
    with open(os.path.join(folder, "reference.json"), "w") as f:
        json.dump(ref, f, indent=1)


if __name__ == "__main__":
    main()
