//! Depth aligned to colour, as librealsense's `rs2::align(RS2_STREAM_COLOR)` does it: each
//! depth pixel's two corners are deprojected at its depth, moved into the colour camera by
//! the depth-to-colour extrinsics and projected; the colour pixels between them take that
//! depth, the nearest surface winning where several land (occlusion). Colour pixels no depth
//! pixel reaches stay 0 (a hole). The output keeps the depth units.

use citrus_core::camera::Intrinsics;

use super::extrinsics::Extrinsics;
use crate::localization::DepthImage;

/// Depth in the colour camera's pixel grid. `depth` is sized by `depth_k`; the result by
/// `color_k`. Values stay in the recording's depth units (`units_m` metres per unit).
pub fn align_to_color(
    depth: &DepthImage,
    depth_k: &Intrinsics,
    color_k: &Intrinsics,
    depth_to_color: &Extrinsics,
    units_m: f64,
) -> DepthImage {
    let (cw, ch) = (color_k.width as usize, color_k.height as usize);
    let mut out = vec![0u16; cw * ch];
    let mm_per_unit = units_m * 1000.0;
    for v in 0..depth.height() as i64 {
        for u in 0..depth.width() as i64 {
            let raw = depth.get(u, v).unwrap_or(0);
            if raw == 0 {
                continue;
            }
            let z = raw as f64 * mm_per_unit;
            let corner = |du: f64, dv: f64| {
                let p = depth_k.deproject([u as f64 + du, v as f64 + dv], z);
                color_k.project(depth_to_color.apply_mm(p))
            };
            let (Some(a), Some(b)) = (corner(-0.5, -0.5), corner(0.5, 0.5)) else {
                continue;
            };
            // Colour pixels whose centres fall between the corners (at least one); EPS keeps
            // a corner that lands on a pixel edge up to rounding from claiming the neighbour.
            const EPS: f64 = 1e-6;
            let lo = |m: f64| (m + 0.5 + EPS).floor();
            let hi = |m: f64, l: f64| (m - 0.5 - EPS).ceil().max(l);
            let (u0, v0) = (lo(a[0].min(b[0])), lo(a[1].min(b[1])));
            let (u1, v1) = (hi(a[0].max(b[0]), u0), hi(a[1].max(b[1]), v0));
            if u0 > cw as f64 - 1.0 || v0 > ch as f64 - 1.0 || u1 < 0.0 || v1 < 0.0 {
                continue;
            }
            let (u0, v0) = (u0.max(0.0), v0.max(0.0));
            let (u1, v1) = (u1.min(cw as f64 - 1.0), v1.min(ch as f64 - 1.0));
            for y in v0 as usize..=v1 as usize {
                for x in u0 as usize..=u1 as usize {
                    let o = &mut out[y * cw + x];
                    if *o == 0 || raw < *o {
                        *o = raw;
                    }
                }
            }
        }
    }
    DepthImage::new(color_k.width, color_k.height, out).expect("sized by the colour intrinsics")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn k(w: u32, h: u32, f: f64, c: (f64, f64)) -> Intrinsics {
        Intrinsics {
            width: w,
            height: h,
            fx: f,
            fy: f,
            cx: c.0,
            cy: c.1,
            depth_scale: 0.001,
        }
    }

    #[test]
    fn identity_alignment_is_a_copy_and_a_shift_moves_pixels() {
        let kd = k(8, 6, 10.0, (4.0, 3.0));
        let data: Vec<u16> = (0..48).map(|i| 1000 + i as u16).collect();
        let d = DepthImage::new(8, 6, data.clone()).unwrap();
        let a = align_to_color(&d, &kd, &kd, &Extrinsics::IDENTITY, 0.001);
        assert_eq!(a.data(), &data[..]);
        // Colour camera 100 mm to the right at 1 m depth, f = 10: one pixel to the left.
        let flat = DepthImage::new(8, 6, vec![1000; 48]).unwrap();
        let e = Extrinsics {
            rotation: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            translation_m: [-0.1, 0.0, 0.0],
        };
        let a = align_to_color(&flat, &kd, &kd, &e, 0.001);
        for y in 0..6 {
            assert_eq!(a.get(7, y), Some(0), "rightmost column has no depth");
            assert_eq!(a.get(0, y), Some(1000));
        }
        // Larger colour image at a longer focal length: every pixel is covered.
        let kc = k(16, 12, 20.0, (8.0, 6.0));
        let a = align_to_color(&flat, &kd, &kc, &Extrinsics::IDENTITY, 0.001);
        assert!(a.data().iter().all(|&x| x == 1000));
    }
}
