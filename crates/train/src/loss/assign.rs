//! YOLOv5/v7's target assignment (`ComputeLoss.build_targets`): a ground-truth box goes to
//! every anchor of every level whose width and height ratios to the box are within
//! `anchor_t` (4), at its own cell and at the two neighbouring cells nearest to its centre,
//! which the decoder's centre range `(-0.5, 1.5)` can reach. These are also the candidates
//! of the OTA assigner ([`super::ota`]).

use citrus_model::HeadSpec;

use super::Target;

/// One prediction slot assigned to a ground-truth box, in grid units of its level.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Assigned {
    /// Image of the batch.
    pub batch: usize,
    /// Anchor index within the level.
    pub anchor: usize,
    /// Cell row.
    pub gj: usize,
    /// Cell column.
    pub gi: usize,
    /// Box centre relative to cell (gi, gj), and size, in cells. The centre is in
    /// `[-0.5, 1.5)` from [`build_targets`]; OTA may give a candidate another box of the
    /// image, whose centre can lie further out.
    pub tbox: [f32; 4],
    /// The anchor's size in cells.
    pub anchor_wh: [f32; 2],
    /// Ground-truth class.
    pub class: usize,
}

/// Assigns targets to `(level, anchor, cell)` slots. `grids[i] = (H_i, W_i)`; target
/// coordinates are normalised to the input image.
pub fn build_targets(
    targets: &[Target],
    spec: &HeadSpec,
    grids: &[(usize, usize)],
    anchor_t: f32,
) -> Vec<Vec<Assigned>> {
    const G: f32 = 0.5;
    let mut out = vec![Vec::new(); grids.len()];
    for (i, &(h, w)) in grids.iter().enumerate() {
        let s = spec.strides[i] as f32;
        for t in targets {
            let (gx, gy) = (t.cx * w as f32, t.cy * h as f32);
            let (tw, th) = (t.w * w as f32, t.h * h as f32);
            if tw <= 0.0 || th <= 0.0 {
                continue;
            }
            for (a, anc) in spec.anchors[i].iter().enumerate() {
                let (aw, ah) = (anc[0] / s, anc[1] / s);
                let r = (tw / aw).max(aw / tw).max((th / ah).max(ah / th));
                if r >= anchor_t {
                    continue;
                }
                // The own cell, plus the horizontal and vertical neighbours on the side of the
                // centre's nearer edge (not across the image border).
                let (fx, fy) = (gx.fract(), gy.fract());
                let (gxi, gyi) = (w as f32 - gx, h as f32 - gy);
                let mut offsets = vec![(0.0f32, 0.0f32)];
                if fx < G && gx > 1.0 {
                    offsets.push((G, 0.0));
                }
                if fy < G && gy > 1.0 {
                    offsets.push((0.0, G));
                }
                if gxi.fract() < G && gxi > 1.0 {
                    offsets.push((-G, 0.0));
                }
                if gyi.fract() < G && gyi > 1.0 {
                    offsets.push((0.0, -G));
                }
                for (ox, oy) in offsets {
                    let gi = ((gx - ox).floor().max(0.0) as usize).min(w - 1);
                    let gj = ((gy - oy).floor().max(0.0) as usize).min(h - 1);
                    out[i].push(Assigned {
                        batch: t.batch_index,
                        anchor: a,
                        gj,
                        gi,
                        tbox: [gx - gi as f32, gy - gj as f32, tw, th],
                        anchor_wh: [aw, ah],
                        class: t.class,
                    });
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec() -> HeadSpec {
        HeadSpec {
            strides: vec![8, 16],
            anchors: vec![
                [[10.0, 13.0], [16.0, 30.0], [33.0, 23.0]],
                [[30.0, 61.0], [62.0, 45.0], [59.0, 119.0]],
            ],
            num_classes: 2,
        }
    }

    /// A 64x64 image, one box centred at (20, 36) px, 16x28 px.
    /// Level 0 (stride 8, 8x8 grid): centre (2.5, 4.5) cells, size (2, 3.5) cells; anchors in
    /// cells (1.25, 1.625), (2, 3.75), (4.125, 2.875): ratios 2.15, 1.07, 2.06 -> all three
    /// match. fract = (0.5, 0.5) is not < 0.5, so the left/up neighbours are not taken; the
    /// inverse fract (5.5, 3.5) -> 0.5 neither: only the own cell (2, 4) per anchor.
    /// Level 1 (stride 16): centre (1.25, 2.25), size (1, 1.75); anchors (1.875, 3.8125) ->
    /// max ratio 2.18 ok, (3.875, 2.8125) -> 3.875 ok, (3.6875, 7.4375) -> 4.25 rejected.
    /// fract (0.25, 0.25) < 0.5 and centre > 1 -> left (0, 2) and up (1, 1) neighbours too.
    #[test]
    fn assignment_on_a_small_case() {
        let t = Target {
            batch_index: 1,
            class: 1,
            cx: 20.0 / 64.0,
            cy: 36.0 / 64.0,
            w: 16.0 / 64.0,
            h: 28.0 / 64.0,
        };
        let a = build_targets(&[t], &spec(), &[(8, 8), (4, 4)], 4.0);
        assert_eq!(a[0].len(), 3);
        assert!(
            a[0].iter()
                .all(|x| (x.gi, x.gj) == (2, 4) && x.batch == 1 && x.class == 1)
        );
        assert_eq!(a[0][1].tbox, [0.5, 0.5, 2.0, 3.5]);
        assert_eq!(a[1].len(), 2 * 3);
        let cells: Vec<(usize, usize, usize)> =
            a[1].iter().map(|x| (x.anchor, x.gi, x.gj)).collect();
        for anchor in [0, 1] {
            for cell in [(1, 2), (0, 2), (1, 1)] {
                assert!(cells.contains(&(anchor, cell.0, cell.1)), "{cells:?}");
            }
        }
        let left = a[1].iter().find(|x| x.gi == 0).unwrap();
        assert_eq!(left.tbox[0], 1.25); // the centre seen from the neighbour cell
    }
}
