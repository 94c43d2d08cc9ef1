"""Fixtures for `weights import --format pytorch`: the official YOLOv7 graphs, small.

Builds YOLOv7 as WongKinYiu/yolov7 lays it out (cfg/training/yolov7.yaml: a flat list of 106
layers, so every tensor is named `model.N....` exactly as in the official state_dicts; Conv's
`conv`/`bn`, SPPCSPC's `cv1..cv7`, RepConv's `rbr_dense`/`rbr_1x1`, IDetect's `m`/`ia`/`im`)
at the width of a citrus config, with seeded random weights and BatchNorm statistics taken
from a few training-mode batches, then writes into OUT (default
crates/model/tests/fixtures/weights/):

- yolov7_train.pt     the training graph's state_dict (IDetect, RepConv with its branches)
- yolov7_deploy.pt    the deploy graph's state_dict after the official reparameterisation and
                      `Model.fuse()`: implicit folded into a plain Detect, RepConv fused into
                      `rbr_reparam` (conv with bias), every Conv's BatchNorm folded into a
                      conv bias
- yolov7_released.pt  a released-style checkpoint: `{"model": <pickled deploy Model, fp16>,
                      "optimizer": None, "training_results": None, "epoch": -1}` as the
                      official reparameterisation notebook saves it (Conv+BN and RepConv not
                      yet fused)
  All three in fp16, as the released checkpoints are (and so the fixtures stay small).
- input.npy           the input, [1, 3, 32, 64] float32 in 0..1
- {train,deploy,released}_out{0,1,2}.npy
                      the raw head maps of each graph's eval-mode forward (before the
                      sigmoid), [B, 3, H, W, 5 + nc], stride 8 first; the fp16 files'
                      references are computed from their fp16 weights widened to f32

Usage: $PYTHON benches/weights/yolov7_fixture.py [--config C] [--out DIR] (PYTHON defaults
to python3; needs torch and numpy).
"""

import argparse
import copy
import math
import os
import tomllib

import numpy as np
import torch
from torch import nn

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.normpath(os.path.join(HERE, "..", ".."))
FIXTURES = os.path.join(ROOT, "crates", "model", "tests", "fixtures", "weights")
# yolov7.py's initialize_weights sets every BatchNorm2d to this eps (and citrus uses it too).
BN_EPS = 1e-3
# One activation module shared by every layer (stateless): the pickled released-style
# checkpoint then holds it once, which keeps the fixture small.
SILU = nn.SiLU()


class Conv(nn.Module):
    """The official Conv: conv (no bias) + bn + SiLU; after fusing, conv with bias only."""

    def __init__(self, c1, c2, k=1, s=1):
        super().__init__()
        self.conv = nn.Conv2d(c1, c2, k, s, k // 2, bias=False)
        self.bn = nn.BatchNorm2d(c2, eps=BN_EPS)
        self.act = SILU

    def forward(self, x):
        if hasattr(self, "bn"):
            return self.act(self.bn(self.conv(x)))
        return self.act(self.conv(x))


def fold_bn(conv, bn):
    """A conv with bias computing bn(conv(x)) at inference."""
    std = (bn.running_var + bn.eps).sqrt()
    out = nn.Conv2d(conv.in_channels, conv.out_channels, conv.kernel_size, conv.stride,
                    conv.padding, groups=conv.groups, bias=True)
    with torch.no_grad():
        out.weight.copy_(conv.weight * (bn.weight / std).reshape(-1, 1, 1, 1))
        bias = conv.bias if conv.bias is not None else torch.zeros_like(bn.bias)
        out.bias.copy_(bn.bias + (bias - bn.running_mean) * bn.weight / std)
    return out


class SPPCSPC(nn.Module):
    def __init__(self, c1, c2):
        super().__init__()
        self.cv1, self.cv2 = Conv(c1, c2), Conv(c1, c2)
        self.cv3, self.cv4 = Conv(c2, c2, 3), Conv(c2, c2)
        self.m = nn.ModuleList(nn.MaxPool2d(k, 1, k // 2) for k in (5, 9, 13))
        self.cv5, self.cv6, self.cv7 = Conv(4 * c2, c2), Conv(c2, c2, 3), Conv(2 * c2, c2)

    def forward(self, x):
        x1 = self.cv4(self.cv3(self.cv1(x)))
        y1 = self.cv6(self.cv5(torch.cat([x1] + [m(x1) for m in self.m], 1)))
        return self.cv7(torch.cat([y1, self.cv2(x)], 1))


class RepConv(nn.Module):
    """3x3 conv+bn beside 1x1 conv+bn (no identity branch in yolov7.yaml), then SiLU."""

    def __init__(self, c1, c2):
        super().__init__()
        self.act = SILU
        self.rbr_identity = None
        self.rbr_dense = nn.Sequential(nn.Conv2d(c1, c2, 3, 1, 1, bias=False),
                                       nn.BatchNorm2d(c2, eps=BN_EPS))
        self.rbr_1x1 = nn.Sequential(nn.Conv2d(c1, c2, 1, 1, 0, bias=False),
                                     nn.BatchNorm2d(c2, eps=BN_EPS))

    def forward(self, x):
        if hasattr(self, "rbr_reparam"):
            return self.act(self.rbr_reparam(x))
        return self.act(self.rbr_dense(x) + self.rbr_1x1(x))

    def fuse(self):
        """What the official fuse_repvgg_block leaves: rbr_reparam, and rbr_dense naming the
        same fused conv (so both appear in the state_dict); rbr_1x1 gone."""
        dense = fold_bn(self.rbr_dense[0], self.rbr_dense[1])
        point = fold_bn(self.rbr_1x1[0], self.rbr_1x1[1])
        with torch.no_grad():
            dense.weight += nn.functional.pad(point.weight, [1, 1, 1, 1])
            dense.bias += point.bias
        self.rbr_dense = dense
        self.rbr_reparam = dense
        self.rbr_1x1 = None


class ImplicitA(nn.Module):
    def __init__(self, c):
        super().__init__()
        self.implicit = nn.Parameter(torch.zeros(1, c, 1, 1))


class ImplicitM(nn.Module):
    def __init__(self, c):
        super().__init__()
        self.implicit = nn.Parameter(torch.ones(1, c, 1, 1))


class Detect(nn.Module):
    """Detect (plain) or IDetect (`implicit`): a 1x1 conv per level, raw maps out."""

    def __init__(self, nc, anchors, strides, ch, implicit):
        super().__init__()
        self.na, self.no = len(anchors[0]), nc + 5
        a = torch.tensor(anchors, dtype=torch.float32)  # [nl, na, 2] pixels
        s = torch.tensor(strides, dtype=torch.float32).view(-1, 1, 1)
        self.register_buffer("anchors", a / s)  # grid units, as Model.__init__ leaves them
        self.register_buffer("anchor_grid", a.clone().view(len(ch), 1, -1, 1, 1, 2))
        self.m = nn.ModuleList(nn.Conv2d(c, self.no * self.na, 1) for c in ch)
        if implicit:
            self.ia = nn.ModuleList(ImplicitA(c) for c in ch)
            self.im = nn.ModuleList(ImplicitM(self.no * self.na) for _ in ch)

    def forward(self, xs):
        out = []
        for i, x in enumerate(xs):
            if hasattr(self, "ia"):
                y = self.im[i].implicit * self.m[i](self.ia[i].implicit + x)
            else:
                y = self.m[i](x)
            b, _, h, w = y.shape
            out.append(y.view(b, self.na, self.no, h, w).permute(0, 1, 3, 4, 2).contiguous())
        return out


class Concat(nn.Module):
    def forward(self, xs):
        return torch.cat(xs, 1)


class Model(nn.Module):
    """`self.model` is the flat layer list; each layer has `f`, the layer(s) it reads."""

    def __init__(self, cfg, implicit):
        super().__init__()
        # Channel counts as citrus derives them (crates/model/src/config.rs `ch`): halved
        # widths (MP-1 branches, ELAN-H chains) are half the scaled width, where yolov7's
        # parse_model would round each up to a multiple of 8 on its own. The two agree from
        # width 1/8 up; at the fixture's 1/16 only citrus' counts give a graph it can load.
        ch = lambda c: max(math.ceil(c * cfg["width"] / 8) * 8, 8)
        layers, outs = [], []

        def add(f, m, c):
            m.f = f
            layers.append(m)
            outs.append(c)

        def c_of(f):
            return outs[f] if f >= 0 else outs[len(outs) + f]

        def elan(h, chain, o, head):
            # cv1 from the input, cv2 from the input (-2), four 3x3s from cv2, concat, fuse.
            c_in = outs[-1]
            add(-1, Conv(c_in, h), h)
            add(-2, Conv(c_in, h), h)
            for k in range(4):
                add(-1, Conv(h if k == 0 else chain, chain, 3), chain)
            cat = [-1, -2, -3, -4, -5, -6] if head else [-1, -3, -5, -6]
            add(cat, Concat(), sum(c_of(j) for j in cat))
            add(-1, Conv(outs[-1], o), o)

        def mp(c, skip):
            # MP then 1x1 (pool path); 1x1 from the block's input then 3x3 stride 2; concat.
            c_in = outs[-1]
            add(-1, nn.MaxPool2d(2, 2), c_in)
            add(-1, Conv(c_in, c), c)
            add(-3, Conv(c_in, c), c)
            add(-1, Conv(c, c, 3, 2), c)
            cat = [-1, -3] + ([skip] if skip is not None else [])
            add(cat, Concat(), sum(c_of(j) for j in cat))

        add(-1, Conv(3, ch(32), 3, 1), ch(32))
        add(-1, Conv(ch(32), ch(64), 3, 2), ch(64))
        add(-1, Conv(ch(64), ch(64), 3, 1), ch(64))
        add(-1, Conv(ch(64), ch(128), 3, 2), ch(128))
        elan(ch(64), ch(64), ch(256), False)  # 11
        for h, o in [(128, 512), (256, 1024), (256, 1024)]:
            mp(outs[-1] // 2, None)
            elan(ch(h), ch(h), ch(o), False)  # 24, 37, 50
        add(-1, SPPCSPC(outs[-1], ch(512)), ch(512))  # 51
        for c, lateral in [(256, 37), (128, 24)]:
            add(-1, Conv(outs[-1], ch(c)), ch(c))
            add(-1, nn.Upsample(None, 2, "nearest"), ch(c))
            add(lateral, Conv(outs[lateral], ch(c)), ch(c))
            add([-1, -2], Concat(), 2 * ch(c))
            elan(ch(c), ch(c) // 2, ch(c), True)  # 63, 75
        for c, skip in [(128, 63), (256, 51)]:
            mp(ch(c), skip)
            elan(ch(2 * c), ch(c), ch(2 * c), True)  # 88, 101
        for f, c in [(75, 256), (88, 512), (101, 1024)]:
            add(f, RepConv(outs[f], ch(c)), ch(c))  # 102, 103, 104
        strides = [1 << lvl for lvl in cfg["levels"]]
        add([102, 103, 104],
            Detect(cfg["num_classes"], cfg["anchors"], strides, outs[102:105], implicit),
            None)  # 105
        assert len(layers) == 106, len(layers)
        self.model = nn.Sequential(*layers)

    def forward(self, x):
        y = []
        for m in self.model:
            if m.f != -1:
                x = y[m.f] if isinstance(m.f, int) else [x if j == -1 else y[j] for j in m.f]
            x = m(x)
            y.append(x)
        return x


def randomize(model, seed):
    """Seeded weights, BN affine terms and implicit values away from their defaults, then
    BN running statistics from training-mode batches (so eval-mode activations stay in a
    sane range through 100 layers), then perturbed so they are not exactly batch stats."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for mod in model.modules():
            if isinstance(mod, nn.Conv2d):
                fan_in = mod.weight[0].numel()
                mod.weight.copy_(torch.randn(mod.weight.shape, generator=g) / math.sqrt(fan_in))
                if mod.bias is not None:
                    mod.bias.copy_(0.2 * torch.randn(mod.bias.shape, generator=g))
            elif isinstance(mod, nn.BatchNorm2d):
                mod.weight.copy_(0.5 + torch.rand(mod.weight.shape, generator=g))
                mod.bias.copy_(0.2 * torch.randn(mod.bias.shape, generator=g))
                mod.momentum = None  # cumulative average over the calibration batches
                mod.reset_running_stats()
            elif isinstance(mod, ImplicitA):
                mod.implicit.copy_(0.3 * torch.randn(mod.implicit.shape, generator=g))
            elif isinstance(mod, ImplicitM):
                mod.implicit.copy_(1.0 + 0.2 * torch.randn(mod.implicit.shape, generator=g))
        model.train()
        for _ in range(4):
            model(torch.rand((2, 3, 64, 96), generator=g))
        model.eval()
        for mod in model.modules():
            if isinstance(mod, nn.BatchNorm2d):
                mod.momentum = 0.03
                n = mod.running_var.shape
                mod.running_var.mul_(0.8 + 0.45 * torch.rand(n, generator=g))
                mod.running_mean.add_(0.1 * mod.running_var.sqrt() * torch.randn(n, generator=g))


def to_deploy(train, cfg):
    """The official reparameterisation notebook: the deploy graph (plain Detect) takes every
    tensor of the training graph but IDetect's, and the implicit terms are folded into the
    output convs: W' = W * im, b' = (b + W . ia) * im."""
    deploy = Model(cfg, implicit=False)
    sd = train.state_dict()
    own = deploy.state_dict()
    deploy.load_state_dict({k: v for k, v in sd.items() if k in own}, strict=True)
    det_t, det_d = train.model[105], deploy.model[105]
    with torch.no_grad():
        for i, conv in enumerate(det_d.m):
            w, b = det_t.m[i].weight, det_t.m[i].bias
            ia = det_t.ia[i].implicit.reshape(-1)
            im = det_t.im[i].implicit.reshape(-1)
            conv.weight.copy_(w * im.view(-1, 1, 1, 1))
            conv.bias.copy_((b + (w.flatten(1) @ ia)) * im)
    return deploy.eval()


def fuse(model):
    """`Model.fuse()`: RepConv into rbr_reparam, each Conv's BN into its conv's bias."""
    for mod in model.modules():
        if isinstance(mod, RepConv):
            mod.fuse()
        elif isinstance(mod, Conv) and hasattr(mod, "bn"):
            mod.conv = fold_bn(mod.conv, mod.bn)
            del mod.bn
    return model


def save_outputs(out, prefix, outs):
    for i, o in enumerate(outs):
        np.save(os.path.join(out, f"{prefix}_out{i}.npy"), o.detach().numpy().astype(np.float32))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--config", default=os.path.join(FIXTURES, "yolov7-fixture.toml"))
    ap.add_argument("--out", default=FIXTURES)
    ap.add_argument("--seed", type=int, default=7)
    a = ap.parse_args()
    with open(a.config, "rb") as f:
        cfg = tomllib.load(f)["model"]
    assert cfg["family"] == "yolov7" and cfg.get("backbone", "elan") == "elan"
    assert not cfg.get("coord_attention", False) and cfg.get("depth", 1.0) == 1.0
    torch.manual_seed(a.seed)
    os.makedirs(a.out, exist_ok=True)
    x = torch.rand((1, 3, 32, 64), generator=torch.Generator().manual_seed(a.seed + 1))
    np.save(os.path.join(a.out, "input.npy"), x.numpy())

    train = Model(cfg, implicit=True)
    randomize(train, a.seed)
    # fp16 as the released checkpoints are (and so the fixtures stay small); the references
    # are computed from the fp16 values widened back to f32.
    train.half().float()
    torch.save(train.half().state_dict(), os.path.join(a.out, "yolov7_train.pt"))
    with torch.no_grad():
        save_outputs(a.out, "train", train.float()(x))

    deploy = to_deploy(train, cfg)
    released = copy.deepcopy(deploy).half()
    torch.save({"model": released, "optimizer": None, "training_results": None, "epoch": -1},
               os.path.join(a.out, "yolov7_released.pt"))
    with torch.no_grad():
        save_outputs(a.out, "released", copy.deepcopy(released).float()(x))

    fused = fuse(deploy).half()
    torch.save(fused.state_dict(), os.path.join(a.out, "yolov7_deploy.pt"))
    with torch.no_grad():
        save_outputs(a.out, "deploy", fused.float()(x))
    n = sum(p.numel() for p in train.parameters())
    print(f"wrote {a.out}: training graph {n} parameters")


if __name__ == "__main__":
    main()
