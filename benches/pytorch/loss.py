"""PyTorch mirror of crates/train/src/loss.rs (YOLOv5/v7 ComputeLoss): CIoU box loss,
objectness BCE against the detached IoU, class BCE, the same assignment and gains."""

import math

import torch
import torch.nn.functional as F

DEFAULTS = dict(box_gain=0.05, obj_gain=1.0, cls_gain=0.5, anchor_t=4.0,
                balance=[4.0, 1.0, 0.4], iou_ratio=1.0)


def build_targets(targets, strides, anchors, grids, anchor_t):
    """`targets`: (batch_index, class, cx, cy, w, h) normalised. Returns per level a list of
    (batch, anchor, gj, gi, tbox[4], anchor_wh[2], class), the order of build_targets in Rust."""
    g = 0.5
    out = []
    for i, (h, w) in enumerate(grids):
        s = float(strides[i])
        lvl = []
        for b, c, cx, cy, tw, th in targets:
            gx, gy, tw, th = cx * w, cy * h, tw * w, th * h
            if tw <= 0 or th <= 0:
                continue
            for a, (aw, ah) in enumerate(anchors[i]):
                aw, ah = aw / s, ah / s
                r = max(tw / aw, aw / tw, th / ah, ah / th)
                if r >= anchor_t:
                    continue
                fx, fy = gx % 1.0, gy % 1.0
                gxi, gyi = w - gx, h - gy
                offsets = [(0.0, 0.0)]
                if fx < g and gx > 1.0:
                    offsets.append((g, 0.0))
                if fy < g and gy > 1.0:
                    offsets.append((0.0, g))
                if gxi % 1.0 < g and gxi > 1.0:
                    offsets.append((-g, 0.0))
                if gyi % 1.0 < g and gyi > 1.0:
                    offsets.append((0.0, -g))
                for ox, oy in offsets:
                    gi = min(max(math.floor(gx - ox), 0), w - 1)
                    gj = min(max(math.floor(gy - oy), 0), h - 1)
                    lvl.append((b, a, gj, gi, (gx - gi, gy - gj, tw, th), (aw, ah), c))
        out.append(lvl)
    return out


def ciou(pxy, pwh, txy, twh, eps=1e-7):
    (px, py), (pw, ph) = pxy.unbind(1), pwh.unbind(1)
    (tx, ty), (tw, th) = txy.unbind(1), twh.unbind(1)
    p_x1, p_x2, p_y1, p_y2 = px - pw / 2, px + pw / 2, py - ph / 2, py + ph / 2
    t_x1, t_x2, t_y1, t_y2 = tx - tw / 2, tx + tw / 2, ty - th / 2, ty + th / 2
    iw = (torch.minimum(p_x2, t_x2) - torch.maximum(p_x1, t_x1)).clamp(min=0)
    ih = (torch.minimum(p_y2, t_y2) - torch.maximum(p_y1, t_y1)).clamp(min=0)
    inter = iw * ih
    iou = inter / (pw * ph + tw * th - inter + eps)
    cw = torch.maximum(p_x2, t_x2) - torch.minimum(p_x1, t_x1)
    chh = torch.maximum(p_y2, t_y2) - torch.minimum(p_y1, t_y1)
    c2 = cw ** 2 + chh ** 2 + eps
    rho2 = (tx - px) ** 2 + (ty - py) ** 2
    v = (4 / math.pi ** 2) * (torch.atan(tw / (th + eps)) - torch.atan(pw / (ph + eps))) ** 2
    with torch.no_grad():
        alpha = v / (v - iou + (1 + eps))
    return iou - (rho2 / c2 + v * alpha)


class YoloLoss:
    def __init__(self, cfg, imgsz, hyp=DEFAULTS):
        self.strides, self.anchors, self.nc = cfg.strides(), cfg.anchors, cfg.num_classes
        self.hyp = hyp
        nl = len(self.strides)
        self.gains = (hyp["box_gain"] * 3 / nl,
                      hyp["obj_gain"] * (imgsz / 640) ** 2 * 3 / nl,
                      hyp["cls_gain"] * self.nc / 80 * 3 / nl)

    def __call__(self, maps, targets):
        b, na, no, nc = maps[0].shape[0], 3, 5 + self.nc, self.nc
        grids = [(m.shape[2], m.shape[3]) for m in maps]
        assigned = build_targets(targets, self.strides, self.anchors, grids, self.hyp["anchor_t"])
        lbox = lobj = lcls = maps[0].new_zeros(())
        for i, m in enumerate(maps):
            h, w = grids[i]
            flat = m.reshape(b, na, no, h * w).transpose(2, 3).reshape(-1, no)
            tobj = torch.zeros(flat.shape[0])
            asg = assigned[i]
            if asg:
                rows = torch.tensor([((a[0] * na + a[1]) * h + a[2]) * w + a[3] for a in asg])
                ps = flat[rows]
                txy = torch.tensor([a[4][:2] for a in asg])
                twh = torch.tensor([a[4][2:] for a in asg])
                anc = torch.tensor([a[5] for a in asg])
                pxy = ps[:, :2].sigmoid() * 2 - 0.5
                pwh = (ps[:, 2:4].sigmoid() * 2) ** 2 * anc
                iou = ciou(pxy, pwh, txy, twh)
                lbox = lbox + (1 - iou).mean()
                r = self.hyp["iou_ratio"]
                tobj[rows] = (1 - r) + r * iou.detach().clamp(min=0)
                if nc > 1:
                    t = torch.zeros(len(asg), nc)
                    t[torch.arange(len(asg)), torch.tensor([a[6] for a in asg])] = 1.0
                    lcls = lcls + F.binary_cross_entropy_with_logits(ps[:, 5:], t)
            bal = self.hyp["balance"][i] if i < len(self.hyp["balance"]) else 1.0
            lobj = lobj + F.binary_cross_entropy_with_logits(flat[:, 4], tobj) * bal
        return (lbox * self.gains[0] + lobj * self.gains[1] + lcls * self.gains[2]) * b
