"""PyTorch mirror of crates/model: AC-YOLO (YOLOv4 family) and CA-YOLOv7 (YOLOv7 family).

Module for module the same layers, channel counts, order and attribute names as the Rust
crate (crates/model/src/{nn,ac_yolo,yolov7}), so the parameter count matches ours exactly and
the benchmark times the same arithmetic. Read from the same TOML configs.
"""

import math
import tomllib

import torch
import torch.nn.functional as F
from torch import nn


# --- config (crates/model/src/config.rs) ---------------------------------------------------


class Config:
    def __init__(self, path):
        with open(path, "rb") as f:
            m = tomllib.load(f)["model"]
        self.name = m["name"]
        self.family = m["family"]
        self.num_classes = m.get("num_classes", 1)
        self.width = float(m.get("width", 1.0))
        self.depth = float(m.get("depth", 1.0))
        self.act = m["act"]
        self.backbone_act = m["backbone_act"]
        self.levels = list(m["levels"])
        self.ac = m.get("ac", False)
        self.cbam = m.get("cbam", False)
        self.head_convs = m.get("head_convs", 3)
        self.backbone = m.get("backbone", "elan")
        self.coord_attention = m.get("coord_attention", False)
        self.implicit = m.get("implicit", True)
        self.anchors = m["anchors"]

    def ch(self, c):
        """`ceil(c * width / 8) * 8`, at least 8."""
        return max(math.ceil(c * self.width / 8.0) * 8, 8)

    def n(self, n):
        """`round(n * depth)` (half away from zero, like Rust's f64::round), at least 1."""
        return max(int(math.floor(n * self.depth + 0.5)), 1)

    def strides(self):
        return [1 << l for l in self.levels]


# --- nn (crates/model/src/nn) -------------------------------------------------------------


def make_act(kind):
    return {
        "mish": nn.Mish(),
        "leaky": nn.LeakyReLU(0.1),
        "silu": nn.SiLU(),
        "relu": nn.ReLU(),
        "relu6": nn.ReLU6(),
        "hard-swish": nn.Hardswish(),
        "identity": nn.Identity(),
    }[kind]


class ConvBnAct(nn.Module):
    """`act(bn(conv(x)))`, same padding, no conv bias, BN eps 1e-3 momentum 0.03."""

    def __init__(self, i, o, k=1, s=1, groups=1, act="mish"):
        super().__init__()
        self.conv = nn.Conv2d(i, o, k, s, k // 2, groups=groups, bias=False)
        self.bn = nn.BatchNorm2d(o, eps=1e-3, momentum=0.03)
        self.act = make_act(act)

    def forward(self, x):
        return self.act(self.bn(self.conv(x)))


class DeconvBnAct(nn.Module):
    def __init__(self, i, o, act):
        super().__init__()
        self.deconv = nn.ConvTranspose2d(i, o, 2, 2, bias=False)
        self.bn = nn.BatchNorm2d(o, eps=1e-3, momentum=0.03)
        self.act = make_act(act)

    def forward(self, x):
        return self.act(self.bn(self.deconv(x)))


class AcFusion(nn.Module):
    def __init__(self, channels, below, above, act):
        super().__init__()
        half = max(channels // 2, 1)
        self.from_below = ConvBnAct(below, half, 3, 2, act=act) if below is not None else None
        self.from_above = DeconvBnAct(above, half, act) if above is not None else None
        self.out_channels = channels + half * ((below is not None) + (above is not None))

    def forward(self, target, below=None, above=None):
        parts = [target]
        if self.from_below is not None and below is not None:
            parts.append(self.from_below(below))
        if self.from_above is not None and above is not None:
            parts.append(self.from_above(above))
        return torch.cat(parts, 1)


class ChannelAttention(nn.Module):
    def __init__(self, c, hidden):
        super().__init__()
        self.fc1 = nn.Conv2d(c, hidden, 1)
        self.fc2 = nn.Conv2d(hidden, c, 1)

    def forward(self, x):
        mlp = lambda t: self.fc2(F.relu(self.fc1(t)))
        avg = x.mean((2, 3), keepdim=True)
        mx = x.amax((2, 3), keepdim=True)
        return x * torch.sigmoid(mlp(avg) + mlp(mx))


class SpatialAttention(nn.Module):
    def __init__(self, k):
        super().__init__()
        self.conv = nn.Conv2d(2, 1, k, padding=k // 2)

    def forward(self, x):
        a = torch.cat([x.mean(1, keepdim=True), x.amax(1, keepdim=True)], 1)
        return x * torch.sigmoid(self.conv(a))


class Cbam(nn.Module):
    def __init__(self, channels, reduction=16, spatial_kernel=7):
        super().__init__()
        self.channel = ChannelAttention(channels, max(channels // reduction, 1))
        self.spatial = SpatialAttention(spatial_kernel)

    def forward(self, x):
        return self.spatial(self.channel(x))


class CoordAttention(nn.Module):
    def __init__(self, channels, reduction=32, act="hard-swish"):
        super().__init__()
        mip = max(channels // reduction, 8)
        self.conv1 = nn.Conv2d(channels, mip, 1)
        self.bn = nn.BatchNorm2d(mip)
        self.conv_h = nn.Conv2d(mip, channels, 1)
        self.conv_w = nn.Conv2d(mip, channels, 1)
        self.act = make_act(act)

    def forward(self, x):
        h, w = x.shape[2], x.shape[3]
        pool_h = x.mean(3, keepdim=True)  # [B, C, H, 1]
        pool_w = x.mean(2, keepdim=True).transpose(2, 3)  # [B, C, W, 1]
        z = self.act(self.bn(self.conv1(torch.cat([pool_h, pool_w], 2))))
        z_h, z_w = z[:, :, :h], z[:, :, h:].transpose(2, 3)
        return x * torch.sigmoid(self.conv_h(z_h)) * torch.sigmoid(self.conv_w(z_w))


class ResUnit(nn.Module):
    def __init__(self, c, hidden, act):
        super().__init__()
        self.cv1 = ConvBnAct(c, hidden, act=act)
        self.cv2 = ConvBnAct(hidden, c, 3, act=act)

    def forward(self, x):
        return x + self.cv2(self.cv1(x))


class CspStage(nn.Module):
    def __init__(self, i, c, blocks, first, act):
        super().__init__()
        part = c if first else c // 2
        hidden = c // 2 if first else part
        self.down = ConvBnAct(i, c, 3, 2, act=act)
        self.split_main = ConvBnAct(c, part, act=act)
        self.split_short = ConvBnAct(c, part, act=act)
        self.blocks = nn.ModuleList(ResUnit(part, hidden, act) for _ in range(blocks))
        self.post = ConvBnAct(part, part, act=act)
        self.fuse = ConvBnAct(2 * part, c, act=act)

    def forward(self, x):
        x = self.down(x)
        short = self.split_short(x)
        main = self.split_main(x)
        for b in self.blocks:
            main = b(main)
        return self.fuse(torch.cat([self.post(main), short], 1))


def pools():
    return nn.ModuleList(nn.MaxPool2d(k, 1, k // 2) for k in (5, 9, 13))


def pyramid(ps, x):
    return torch.cat([x] + [p(x) for p in ps], 1)


class SppBlock(nn.Module):
    def __init__(self, i, c, act):
        super().__init__()
        cba = lambda a, b, k: ConvBnAct(a, b, k, act=act)
        self.pre = nn.ModuleList([cba(i, c, 1), cba(c, 2 * c, 3), cba(2 * c, c, 1)])
        self.pools = pools()
        self.post = nn.ModuleList([cba(4 * c, c, 1), cba(c, 2 * c, 3), cba(2 * c, c, 1)])

    def forward(self, x):
        for c in self.pre:
            x = c(x)
        x = pyramid(self.pools, x)
        for c in self.post:
            x = c(x)
        return x


class Sppcspc(nn.Module):
    def __init__(self, i, c, act):
        super().__init__()
        cba = lambda a, b, k: ConvBnAct(a, b, k, act=act)
        self.cv1, self.cv2 = cba(i, c, 1), cba(i, c, 1)
        self.cv3, self.cv4 = cba(c, c, 3), cba(c, c, 1)
        self.pools = pools()
        self.cv5, self.cv6, self.cv7 = cba(4 * c, c, 1), cba(c, c, 3), cba(2 * c, c, 1)

    def forward(self, x):
        x1 = self.cv4(self.cv3(self.cv1(x)))
        y1 = self.cv6(self.cv5(pyramid(self.pools, x1)))
        return self.cv7(torch.cat([y1, self.cv2(x)], 1))


class Elan(nn.Module):
    def __init__(self, i, h, o, depth=4, head=False, act="silu"):
        super().__init__()
        w = max(h // 2, 1) if head else h
        self.keep_every = 1 if head else 2
        self.cv1 = ConvBnAct(i, h, act=act)
        self.cv2 = ConvBnAct(i, h, act=act)
        self.chain = nn.ModuleList(
            ConvBnAct(h if k == 0 else w, w, 3, act=act) for k in range(depth)
        )
        kept = sum(1 for k in range(depth) if (depth - 1 - k) % self.keep_every == 0)
        self.out = ConvBnAct(2 * h + kept * w, o, act=act)

    def forward(self, x):
        a, b = self.cv1(x), self.cv2(x)
        n, parts, y = len(self.chain), [], b
        for k, c in enumerate(self.chain):
            y = c(y)
            if (n - 1 - k) % self.keep_every == 0:
                parts.append(y)
        parts.reverse()
        return self.out(torch.cat(parts + [b, a], 1))


class Mp(nn.Module):
    def __init__(self, i, c, coord_attention=False, act="silu"):
        super().__init__()
        self.pool = nn.MaxPool2d(2, 2)
        self.pool_conv = ConvBnAct(i, c, act=act)
        self.conv1 = ConvBnAct(i, c, act=act)
        self.conv2 = ConvBnAct(c, c, 3, 2, act=act)
        self.ca = CoordAttention(c) if coord_attention else None

    def forward(self, x):
        pooled = self.pool_conv(self.pool(x))
        conv = self.conv2(self.conv1(x))
        if self.ca is not None:
            conv = self.ca(conv)
        return torch.cat([conv, pooled], 1)


class RepConv(nn.Module):
    def __init__(self, i, o, act):
        super().__init__()
        self.dense = ConvBnAct(i, o, 3, act="identity")
        self.point = ConvBnAct(i, o, 1, act="identity")
        self.identity = nn.BatchNorm2d(i) if i == o else None
        self.act = make_act(act)

    def forward(self, x):
        y = self.dense(x) + self.point(x)
        if self.identity is not None:
            y = y + self.identity(x)
        return self.act(y)


class InvertedResidual(nn.Module):
    def __init__(self, i, o, s, t, act="relu6"):
        super().__init__()
        hidden = i * t
        self.expand = ConvBnAct(i, hidden, act=act) if t != 1 else None
        self.depthwise = ConvBnAct(hidden, hidden, 3, s, groups=hidden, act=act)
        self.project = ConvBnAct(hidden, o, act="identity")
        self.residual = s == 1 and i == o

    def forward(self, x):
        y = self.expand(x) if self.expand is not None else x
        y = self.project(self.depthwise(y))
        return x + y if self.residual else y


class Implicit(nn.Module):
    def __init__(self, c, c_out):
        super().__init__()
        self.add = nn.Parameter(torch.zeros(1, c, 1, 1))
        self.mul = nn.Parameter(torch.ones(1, c_out, 1, 1))


class DetectHead(nn.Module):
    def __init__(self, in_channels, strides, nc, implicit):
        super().__init__()
        no = 5 + nc
        c_out = 3 * no
        self.outs = nn.ModuleList(nn.Conv2d(c, c_out, 1) for c in in_channels)
        with torch.no_grad():
            for conv, s in zip(self.outs, strides):
                b = conv.bias.view(3, no)
                b.zero_()
                b[:, 4] = math.log(8.0 / (640.0 / s) ** 2)
                b[:, 5:] = math.log(0.6 / (nc - 0.99))
        self.implicit = nn.ModuleList(Implicit(c, c_out) for c in in_channels) if implicit else []

    def forward(self, xs):
        out = []
        for i, x in enumerate(xs):
            if i < len(self.implicit):
                im = self.implicit[i]
                out.append(self.outs[i](x + im.add) * im.mul)
            else:
                out.append(self.outs[i](x))
        return out


# --- AC-YOLO (crates/model/src/ac_yolo) ---------------------------------------------------

CSP_WIDTHS = [64, 128, 256, 512, 1024]
CSP_BLOCKS = [1, 2, 8, 8, 4]
CSP_STEM = 32


class CspDarknet(nn.Module):
    def __init__(self, cfg):
        super().__init__()
        act = cfg.backbone_act
        self.stem = ConvBnAct(3, cfg.ch(CSP_STEM), 3, act=act)
        c_in, stages = cfg.ch(CSP_STEM), []
        for i in range(cfg.levels[-1]):
            c = cfg.ch(CSP_WIDTHS[i])
            stages.append(CspStage(c_in, c, cfg.n(CSP_BLOCKS[i]), i == 0, act))
            c_in = c
        self.stages = nn.ModuleList(stages)

    def forward(self, x):
        x, outs = self.stem(x), []
        for s in self.stages:
            x = s(x)
            outs.append(x)
        return outs


def conv_stack(i, c, n, act):
    convs, c_in = [], i
    for k in range(n):
        ks, o = (1, c) if k % 2 == 0 else (3, 2 * c)
        convs.append(ConvBnAct(c_in, o, ks, act=act))
        c_in = o
    return nn.Sequential(*convs)


def upsample2(x):
    return F.interpolate(x, scale_factor=2, mode="nearest")


class Panet(nn.Module):
    @staticmethod
    def width(cfg, l):
        return cfg.ch(CSP_WIDTHS[l - 1]) // 2

    def __init__(self, cfg):
        super().__init__()
        lv, act = cfg.levels, cfg.act
        w = lambda l: Panet.width(cfg, l)
        bc = lambda l: cfg.ch(CSP_WIDTHS[l - 1])
        cba = lambda i, o, k, s: ConvBnAct(i, o, k, s, act=act)
        self.levels = lv
        self.cbam = Cbam(bc(lv[0])) if cfg.cbam else None
        self.spp = SppBlock(bc(lv[-1]), w(lv[-1]), act)
        rev = list(reversed(lv))[1:]
        self.td_reduce = nn.ModuleList(cba(w(l + 1), w(l), 1, 1) for l in rev)
        self.td_lateral = nn.ModuleList(cba(bc(l), w(l), 1, 1) for l in rev)
        self.td_block = nn.ModuleList(conv_stack(2 * w(l), w(l), cfg.head_convs, act) for l in rev)
        self.bu_down = nn.ModuleList(cba(w(l - 1), w(l), 3, 2) for l in lv[1:])
        self.bu_block = nn.ModuleList(
            conv_stack(2 * w(l), w(l), cfg.head_convs, act) for l in lv[1:]
        )
        ac, head_conv = [], []
        for i, l in enumerate(lv):
            head_in = w(l)
            if cfg.ac:
                f = AcFusion(
                    w(l),
                    w(l - 1) if i > 0 else None,
                    w(l + 1) if i + 1 < len(lv) else None,
                    act,
                )
                head_in = f.out_channels
                ac.append(f)
            head_conv.append(cba(head_in, 2 * w(l), 3, 1))
        self.ac = nn.ModuleList(ac)
        self.head_conv = nn.ModuleList(head_conv)

    @staticmethod
    def out_channels(cfg):
        return [2 * Panet.width(cfg, l) for l in cfg.levels]

    def forward(self, feats):
        lv, n = self.levels, len(self.levels)
        c = [feats[l - 1] for l in lv]
        if self.cbam is not None:
            c[0] = self.cbam(c[0])
        td = [None] * n
        td[n - 1] = self.spp(c[n - 1])
        for j, i in enumerate(reversed(range(n - 1))):
            up = upsample2(self.td_reduce[j](td[i + 1]))
            lat = self.td_lateral[j](c[i])
            td[i] = self.td_block[j](torch.cat([lat, up], 1))
        p = [td[0]]
        for i in range(1, n):
            down = self.bu_down[i - 1](p[i - 1])
            p.append(self.bu_block[i - 1](torch.cat([down, td[i]], 1)))
        outs = []
        for i in range(n):
            x = p[i]
            if i < len(self.ac):
                x = self.ac[i](p[i], p[i - 1] if i > 0 else None, p[i + 1] if i + 1 < n else None)
            outs.append(self.head_conv[i](x))
        return outs


class AcYolo(nn.Module):
    def __init__(self, cfg):
        super().__init__()
        self.backbone = CspDarknet(cfg)
        self.neck = Panet(cfg)

    def forward(self, x):
        return self.neck(self.backbone(x))


# --- YOLOv7 (crates/model/src/yolov7) -----------------------------------------------------

ELAN_STAGES = [(128, 512), (256, 1024), (256, 1024)]
MOBILENET_V2 = [(1, 16, 1, 1), (6, 24, 2, 2), (6, 32, 3, 2), (6, 64, 4, 2), (6, 96, 3, 1),
                (6, 160, 3, 2), (6, 320, 1, 1)]
NECK_WIDTHS = [128, 256, 512]


class ElanBackbone(nn.Module):
    def __init__(self, cfg):
        super().__init__()
        act, ch, depth = cfg.backbone_act, cfg.ch, 2 * cfg.n(2)
        cba = lambda i, o, k, s: ConvBnAct(i, o, k, s, act=act)
        self.stem = nn.ModuleList([
            cba(3, ch(32), 3, 1), cba(ch(32), ch(64), 3, 2),
            cba(ch(64), ch(64), 3, 1), cba(ch(64), ch(128), 3, 2),
        ])
        elan = lambda i, h, o: Elan(i, h, o, depth, act=act)
        self.elan1 = elan(ch(128), ch(64), ch(256))
        c_in, mp, elans = ch(256), [], []
        for h, o in ELAN_STAGES:
            mp.append(Mp(c_in, c_in // 2, act=act))
            elans.append(elan(c_in, ch(h), ch(o)))
            c_in = ch(o)
        self.mp, self.elans = nn.ModuleList(mp), nn.ModuleList(elans)

    def forward(self, x):
        for c in self.stem:
            x = c(x)
        x, outs = self.elan1(x), []
        for mp, elan in zip(self.mp, self.elans):
            x = elan(mp(x))
            outs.append(x)
        return outs


class MobileNet(nn.Module):
    def __init__(self, cfg):
        super().__init__()
        act, c_in = cfg.backbone_act, cfg.ch(32)
        self.stem = ConvBnAct(3, c_in, 3, 2, act=act)
        blocks, self.taps = [], []
        for row, (t, c, n, s) in enumerate(MOBILENET_V2):
            c = cfg.ch(c)
            for i in range(cfg.n(n)):
                blocks.append(InvertedResidual(c_in, c, s if i == 0 else 1, t, act))
                c_in = c
            if row in (2, 4, 6):
                self.taps.append(len(blocks) - 1)
        self.blocks = nn.ModuleList(blocks)

    def forward(self, x):
        x, outs = self.stem(x), []
        for i, b in enumerate(self.blocks):
            x = b(x)
            if i in self.taps:
                outs.append(x)
        return outs


def backbone_channels(cfg):
    if cfg.backbone == "elan":
        return [cfg.ch(o) for _, o in ELAN_STAGES]
    return [cfg.ch(32), cfg.ch(96), cfg.ch(320)]


class Yolov7Neck(nn.Module):
    def __init__(self, cfg, in_ch):
        super().__init__()
        act, depth = cfg.act, 2 * cfg.n(2)
        w = [cfg.ch(c) for c in NECK_WIDTHS]
        cba = lambda i, o: ConvBnAct(i, o, act=act)
        elan_h = lambda i, h, o: Elan(i, h, o, depth, head=True, act=act)
        self.sppcspc = Sppcspc(in_ch[2], w[2], act)
        self.td_reduce = nn.ModuleList(cba(w[i + 1], w[i]) for i in (1, 0))
        self.td_lateral = nn.ModuleList(cba(in_ch[i], w[i]) for i in (1, 0))
        self.td_elan = nn.ModuleList(elan_h(2 * w[i], w[i], w[i]) for i in (1, 0))
        self.bu_mp = nn.ModuleList(
            Mp(w[i - 1], w[i - 1], cfg.coord_attention, act) for i in (1, 2)
        )
        self.bu_elan = nn.ModuleList(elan_h(2 * w[i], w[i], w[i]) for i in (1, 2))
        self.rep = nn.ModuleList(RepConv(w[i], 2 * w[i], act) for i in range(3))

    @staticmethod
    def out_channels(cfg):
        return [2 * cfg.ch(c) for c in NECK_WIDTHS]

    def forward(self, feats):
        td = [self.sppcspc(feats[2])]
        for j, i in enumerate((1, 0)):
            up = upsample2(self.td_reduce[j](td[j]))
            lat = self.td_lateral[j](feats[i])
            td.append(self.td_elan[j](torch.cat([lat, up], 1)))
        p = [td[2]]
        for j in range(2):
            down = self.bu_mp[j](p[j])
            p.append(self.bu_elan[j](torch.cat([down, td[1 - j]], 1)))
        return [r(x) for x, r in zip(p, self.rep)]


class Yolov7(nn.Module):
    def __init__(self, cfg):
        super().__init__()
        self.backbone = ElanBackbone(cfg) if cfg.backbone == "elan" else MobileNet(cfg)
        self.neck = Yolov7Neck(cfg, backbone_channels(cfg))

    def forward(self, x):
        return self.neck(self.backbone(x))


# --- the detector (crates/model/src/detector.rs) ------------------------------------------


class Detector(nn.Module):
    def __init__(self, cfg):
        super().__init__()
        self.config = cfg
        if cfg.family == "ac-yolo":
            self.net, head_in, implicit = AcYolo(cfg), Panet.out_channels(cfg), False
        else:
            self.net, head_in, implicit = Yolov7(cfg), Yolov7Neck.out_channels(cfg), cfg.implicit
        self.head = DetectHead(head_in, cfg.strides(), cfg.num_classes, implicit)

    def forward(self, x):
        return self.head(self.net(x))


def num_params(m):
    """Parameters plus BatchNorm running mean and variance: burn's `num_params` counts every
    float tensor of a module, its running statistics included, and so do we, to compare."""
    stats = sum(b.numel() for n, b in m.named_buffers() if n.endswith(("running_mean", "running_var")))
    return sum(p.numel() for p in m.parameters()) + stats


# --- inference fusion (ultralytics' `model.fuse()`) ---------------------------------------


@torch.no_grad()
def _fold(conv, bn, transposed):
    """Folds an eval-mode BN into the preceding conv's weight and bias."""
    scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
    shape = (1, -1, 1, 1) if transposed else (-1, 1, 1, 1)
    conv.weight.mul_(scale.view(shape))
    bias = bn.bias - bn.running_mean * scale
    if conv.bias is not None:
        bias = bias + conv.bias * scale
    conv.bias = nn.Parameter(bias)


def fuse(model):
    """BN folded into every conv + BN pair, as ultralytics does before inference, so the
    PyTorch side gets the same advantage our inference path has. Call on an eval model."""
    for m in model.modules():
        if isinstance(m, ConvBnAct):
            _fold(m.conv, m.bn, False)
            m.bn = nn.Identity()
        elif isinstance(m, DeconvBnAct):
            _fold(m.deconv, m.bn, True)
            m.bn = nn.Identity()
    return model
