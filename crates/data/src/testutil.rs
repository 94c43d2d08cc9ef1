//! Helpers shared by the unit tests of several modules (test builds only), kept here so
//! that no module's tests reach into another module's tests.

use image::RgbImage;
use std::path::PathBuf;

/// A fresh, empty folder for one test.
pub(crate) fn tmpdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("citrus-data-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// True for the clearly red pixels the geometry tests draw.
pub(crate) fn is_red(p: &[u8]) -> bool {
    p[0] > 200 && p[1] < 70 && p[2] < 70
}

/// Bounding box (pixel edges) of the clearly red pixels.
pub(crate) fn red_bbox(img: &RgbImage) -> Option<[f32; 4]> {
    let mut b: Option<[f32; 4]> = None;
    for (x, y, p) in img.enumerate_pixels() {
        if is_red(&p.0) {
            let (x, y) = (x as f32, y as f32);
            b = Some(match b {
                None => [x, y, x + 1.0, y + 1.0],
                Some(o) => [
                    o[0].min(x),
                    o[1].min(y),
                    o[2].max(x + 1.0),
                    o[3].max(y + 1.0),
                ],
            });
        }
    }
    b
}

/// The red area lies inside the box and the box is not much bigger than it.
pub(crate) fn assert_tight(red: [f32; 4], b: [f32; 4], tol: f32) {
    let inside = red[0] >= b[0] - tol
        && red[1] >= b[1] - tol
        && red[2] <= b[2] + tol
        && red[3] <= b[3] + tol;
    let tight = b[0] >= red[0] - tol
        && b[1] >= red[1] - tol
        && b[2] <= red[2] + tol
        && b[3] <= red[3] + tol;
    assert!(inside && tight, "red {red:?} vs box {b:?} (tol {tol})");
}
