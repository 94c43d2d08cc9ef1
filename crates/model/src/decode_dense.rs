//! The dense decoded output of a forward pass, as YOLOv7's IDetect returns it in eval mode and
//! as the ONNX export's `decoded` output holds it: every anchor of every cell, no threshold.
//!
//! `[B, N, 5 + nc]` with rows ordered level, anchor, row, column, and per row `cx, cy, w, h`
//! in input pixels, then the sigmoid objectness and class scores. The boxes are those of
//! [`crate::decode`] ([`LevelDecode::cxcywh`]: YOLOv5's bounded parameterization by default,
//! darknet's with `decode = "darknet"`), so thresholding these rows gives the candidates of
//! [`crate::decode::decode_with`].
//!
//! Also the raw head maps permuted to `[B, anchors, H, W, 5 + nc]`, the layout of IDetect's
//! per-level training outputs.

use burn::prelude::*;
use thiserror::Error;

use crate::decode::LevelDecode;
use crate::detector::HeadSpec;

/// Why head maps cannot be decoded with a spec.
#[derive(Debug, Error, PartialEq)]
pub enum DenseError {
    /// The number of maps is not the spec's number of levels.
    #[error("{maps} head maps for {levels} levels")]
    Levels {
        /// Maps given.
        maps: usize,
        /// Levels in the spec.
        levels: usize,
    },
    /// A map's channels are not `anchors * (5 + nc)`, or its data length is not its shape's.
    #[error("head map {level} has shape {dims:?} ({len} values), expected [B, {channels}, H, W]")]
    Shape {
        /// The level (0 = lowest stride).
        level: usize,
        /// Its dims.
        dims: [usize; 4],
        /// Its number of values.
        len: usize,
        /// The channels the spec calls for.
        channels: usize,
    },
    /// The maps disagree on the batch size.
    #[error("head map {level} has batch {found}, level 0 has {expected}")]
    Batch {
        /// The level.
        level: usize,
        /// Its batch.
        found: usize,
        /// Level 0's batch.
        expected: usize,
    },
}

/// One level's raw head map on the host: row-major `[B, A * (5 + nc), H, W]` values.
#[derive(Debug, Clone, PartialEq)]
pub struct HeadMap {
    /// `[B, A * (5 + nc), H, W]`.
    pub dims: [usize; 4],
    /// The values, row-major.
    pub data: Vec<f32>,
}

impl HeadMap {
    /// Copies a forward pass's map to the host.
    pub fn from_tensor(t: Tensor<4>) -> Self {
        let dims = t.dims();
        // A map that cannot be read as f32 comes back empty: `decode_dense`'s shape check
        // then refuses it with its dims instead of panicking here.
        let data = t.into_data().try_into_vec_as::<f32>().unwrap_or_default();
        Self { dims, data }
    }
}

/// A dense f32 array with its shape (C order).
#[derive(Debug, Clone, PartialEq)]
pub struct Dense {
    /// Dimensions, outermost first.
    pub shape: Vec<usize>,
    /// The values.
    pub data: Vec<f32>,
}

fn sigmoid(v: f32) -> f32 {
    1.0 / (1.0 + (-v).exp())
}

fn check(maps: &[HeadMap], spec: &HeadSpec, how: usize) -> Result<(usize, usize), DenseError> {
    if maps.len() != spec.strides.len() || maps.len() != spec.anchors.len() || maps.len() != how {
        return Err(DenseError::Levels {
            maps: maps.len(),
            levels: spec.strides.len(),
        });
    }
    let no = spec.outputs_per_anchor();
    let channels = spec.anchors_per_level() * no;
    let batch = maps.first().map_or(0, |m| m.dims[0]);
    for (level, m) in maps.iter().enumerate() {
        let [b, c, h, w] = m.dims;
        let n = b
            .checked_mul(c)
            .and_then(|v| v.checked_mul(h)?.checked_mul(w));
        if c != channels || n != Some(m.data.len()) {
            return Err(DenseError::Shape {
                level,
                dims: m.dims,
                len: m.data.len(),
                channels,
            });
        }
        if b != batch {
            return Err(DenseError::Batch {
                level,
                found: b,
                expected: batch,
            });
        }
    }
    Ok((batch, no))
}

/// The raw map of one level permuted to `[B, A, H, W, 5 + nc]` (values unchanged).
pub fn permute_level(map: &HeadMap, num_classes: usize) -> Dense {
    let [b, c, h, w] = map.dims;
    let no = 5 + num_classes;
    let na = c / no.max(1);
    let hw = h * w;
    let mut out = Vec::with_capacity(map.data.len());
    for bi in 0..b {
        for a in 0..na {
            let base = (bi * c + a * no) * hw;
            for cell in 0..hw {
                out.extend((0..no).map(|k| map.data[base + k * hw + cell]));
            }
        }
    }
    Dense {
        shape: vec![b, na, h, w, no],
        data: out,
    }
}

/// Every level's raw map as `[B, A, H, W, 5 + nc]`, lowest stride first.
pub fn raw_levels(maps: &[HeadMap], spec: &HeadSpec) -> Result<Vec<Dense>, DenseError> {
    check(maps, spec, maps.len())?;
    Ok(maps
        .iter()
        .map(|m| permute_level(m, spec.num_classes))
        .collect())
}

/// The decoded rows `[B, N, 5 + nc]` of all levels (see the module doc for the layout), level
/// `i` decoded with `how[i]` ([`LevelDecode::per_level`] of the model's config).
pub fn decode_dense(
    maps: &[HeadMap],
    spec: &HeadSpec,
    how: &[LevelDecode],
) -> Result<Dense, DenseError> {
    let (batch, no) = check(maps, spec, how.len())?;
    let na = spec.anchors_per_level();
    let rows: usize = maps.iter().map(|m| na * m.dims[2] * m.dims[3]).sum();
    let mut out = vec![0.0f32; batch * rows * no];
    let mut row0 = 0;
    for (level, m) in maps.iter().enumerate() {
        let [_, c, h, w] = m.dims;
        let hw = h * w;
        let s = spec.strides[level] as f32;
        for bi in 0..batch {
            for (a, anchor) in spec.anchors[level].iter().enumerate() {
                let base = (bi * c + a * no) * hw;
                for cell in 0..hw {
                    let raw = |k: usize| m.data[base + k * hw + cell];
                    let (gy, gx) = ((cell / w) as f32, (cell % w) as f32);
                    let r = (bi * rows + row0 + a * hw + cell) * no;
                    let row = &mut out[r..r + no];
                    // The arithmetic of `decode::decode_level_with`, the same function.
                    let t = [raw(0), raw(1), raw(2), raw(3)];
                    row[..4].copy_from_slice(&how[level].cxcywh(t, gx, gy, s, *anchor));
                    for (k, v) in row.iter_mut().enumerate().skip(4) {
                        *v = sigmoid(raw(k));
                    }
                }
            }
        }
        row0 += na * hw;
    }
    Ok(Dense {
        shape: vec![batch, rows, no],
        data: out,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::decode::{decode_level, decode_level_with};

    const YOLOV5: [LevelDecode; 2] = [LevelDecode::Yolov5; 2];

    fn spec() -> HeadSpec {
        HeadSpec {
            strides: vec![8, 16],
            anchors: vec![
                [[4.0, 4.0], [10.0, 20.0], [30.0, 30.0]],
                [[40.0, 50.0], [60.0, 70.0], [90.0, 80.0]],
            ],
            num_classes: 2,
        }
    }

    fn maps(batch: usize) -> Vec<HeadMap> {
        let mut seed = 1u32;
        let mut next = move || {
            seed = seed.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            (seed >> 8) as f32 / (1u32 << 24) as f32 * 8.0 - 4.0
        };
        [[batch, 21, 4, 6], [batch, 21, 2, 3]]
            .into_iter()
            .map(|dims| HeadMap {
                dims,
                data: (0..dims.iter().product()).map(|_| next()).collect(),
            })
            .collect()
    }

    /// Thresholding the dense rows gives exactly the candidates of `decode_level_with`, in
    /// order, for both box parameterizations.
    #[test]
    fn dense_rows_agree_with_the_thresholded_decode() {
        let darknet = [
            LevelDecode::Darknet { scale_x_y: 1.2 },
            LevelDecode::Darknet { scale_x_y: 1.05 },
        ];
        for how in [YOLOV5, darknet] {
            let (spec, maps) = (spec(), maps(2));
            let d = decode_dense(&maps, &spec, &how).unwrap();
            let rows = 3 * (24 + 6);
            assert_eq!(d.shape, vec![2, rows, 7]);
            let mut want = vec![vec![]; 2];
            for (i, m) in maps.iter().enumerate() {
                let (s, a) = (spec.strides[i], &spec.anchors[i]);
                decode_level_with(&m.data, m.dims, s, a, 2, how[i], 0.3, &mut want);
            }
            if how == YOLOV5 {
                let mut plain = vec![vec![]; 2];
                for (i, m) in maps.iter().enumerate() {
                    let (s, a) = (spec.strides[i], &spec.anchors[i]);
                    decode_level(&m.data, m.dims, s, a, 2, 0.3, &mut plain);
                }
                assert_eq!(plain, want);
            }
            for (bi, want) in want.iter().enumerate() {
                let got: Vec<_> = d.data[bi * rows * 7..(bi + 1) * rows * 7]
                    .chunks(7)
                    .filter_map(|r| {
                        let (best, p) = if r[5] >= r[6] { (0, r[5]) } else { (1, r[6]) };
                        (r[4] >= 0.3 && r[4] * p >= 0.3).then_some((r, best, r[4] * p))
                    })
                    .collect();
                assert!(!want.is_empty());
                assert_eq!(got.len(), want.len());
                for ((r, class, score), w) in got.iter().zip(want) {
                    assert_eq!(*class, w.class);
                    assert!((score - w.score).abs() < 1e-6);
                    let (hw, hh) = (r[2] / 2.0, r[3] / 2.0);
                    let bbox = [r[0] - hw, r[1] - hh, r[0] + hw, r[1] + hh];
                    for k in 0..4 {
                        assert!(
                            (bbox[k] - w.bbox[k]).abs() < 1e-4,
                            "{bbox:?} vs {:?}",
                            w.bbox
                        );
                    }
                }
            }
        }
    }

    /// Row order is level, anchor, row, column: a chosen cell lands at the documented index.
    #[test]
    fn layout_is_level_anchor_row_column() {
        let spec = spec();
        let mut maps = maps(1);
        let (a, gy, gx) = (2, 1, 2);
        let cell = gy * 3 + gx;
        for k in 0..7 {
            maps[1].data[(a * 7 + k) * 6 + cell] = 0.0; // every sigmoid 0.5
        }
        let d = decode_dense(&maps, &spec, &YOLOV5).unwrap();
        let r = 3 * 24 + a * 6 + cell;
        let row = &d.data[r * 7..r * 7 + 7];
        assert_eq!(row[0], (1.0 - 0.5 + gx as f32) * 16.0);
        assert_eq!(row[1], (1.0 - 0.5 + gy as f32) * 16.0);
        assert_eq!((row[2], row[3]), (90.0, 80.0));
        assert!(row[4..].iter().all(|&v| v == 0.5));
        let raw = raw_levels(&maps, &spec).unwrap();
        assert_eq!(raw[1].shape, vec![1, 3, 2, 3, 7]);
        let i = ((a * 2 + gy) * 3 + gx) * 7;
        assert!(raw[1].data[i..i + 7].iter().all(|&v| v == 0.0));
    }

    #[test]
    fn mismatched_maps_are_errors() {
        let spec = spec();
        let mut m = maps(1);
        m.pop();
        assert!(matches!(
            decode_dense(&m, &spec, &YOLOV5),
            Err(DenseError::Levels { .. })
        ));
        let mut m = maps(1);
        m[0].data.pop();
        assert!(matches!(
            decode_dense(&m, &spec, &YOLOV5),
            Err(DenseError::Shape { .. })
        ));
        let mut m = maps(1);
        m[1] = maps(2).remove(1);
        assert!(matches!(
            decode_dense(&m, &spec, &YOLOV5),
            Err(DenseError::Batch { .. })
        ));
    }
}
