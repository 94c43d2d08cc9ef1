//! Letterbox: resize keeping the aspect ratio, pad to the network size with a flat colour, and
//! keep the ratio and padding so boxes found on the letterboxed image map back to the original.

use crate::imgops::{paste, resize};
use image::{Rgb, RgbImage};
use serde::{Deserialize, Serialize};

/// How an image was letterboxed: `letterboxed = original * ratio + pad`, in pixels.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Letterbox {
    /// Scale from original to letterboxed pixels.
    pub ratio: f32,
    /// Left padding, letterboxed pixels.
    pub pad_x: f32,
    /// Top padding, letterboxed pixels.
    pub pad_y: f32,
    /// Size of the original image in pixels (for clipping mapped-back boxes).
    pub orig_width: u32,
    /// Height of the original image in pixels.
    pub orig_height: u32,
}

impl Letterbox {
    /// Box `[x1, y1, x2, y2]` in letterboxed pixels to original-image pixels, clipped to it.
    pub fn to_original(&self, b: [f32; 4]) -> [f32; 4] {
        let (w, h) = (self.orig_width as f32, self.orig_height as f32);
        [
            ((b[0] - self.pad_x) / self.ratio).clamp(0.0, w),
            ((b[1] - self.pad_y) / self.ratio).clamp(0.0, h),
            ((b[2] - self.pad_x) / self.ratio).clamp(0.0, w),
            ((b[3] - self.pad_y) / self.ratio).clamp(0.0, h),
        ]
    }

    /// Box in original-image pixels to letterboxed pixels.
    pub fn to_letterboxed(&self, b: [f32; 4]) -> [f32; 4] {
        [
            b[0] * self.ratio + self.pad_x,
            b[1] * self.ratio + self.pad_y,
            b[2] * self.ratio + self.pad_x,
            b[3] * self.ratio + self.pad_y,
        ]
    }
}

/// Letterboxes `img` into a `new_size` x `new_size` square with grey `colour` (114 as in
/// YOLO) around it. Up- and down-scales.
pub fn letterbox(img: &RgbImage, new_size: u32, colour: u8) -> (RgbImage, Letterbox) {
    letterbox_to(img, new_size, new_size, colour)
}

/// Letterboxes into `width` x `height`. The resized image is centred (padding split evenly,
/// the odd pixel on the right/bottom).
pub fn letterbox_to(img: &RgbImage, width: u32, height: u32, colour: u8) -> (RgbImage, Letterbox) {
    // A zero target size would make an empty image; one pixel keeps the maths defined.
    let (width, height) = (width.max(1), height.max(1));
    let (w0, h0) = (img.width().max(1), img.height().max(1));
    let ratio = (width as f32 / w0 as f32).min(height as f32 / h0 as f32);
    let nw = ((w0 as f32 * ratio).round() as u32).clamp(1, width);
    let nh = ((h0 as f32 * ratio).round() as u32).clamp(1, height);
    let pad_x = (width - nw) / 2;
    let pad_y = (height - nh) / 2;
    let mut out = RgbImage::from_pixel(width, height, Rgb([colour; 3]));
    let resized = resize(img, nw, nh);
    paste(&mut out, &resized, pad_x as i64, pad_y as i64);
    (
        out,
        Letterbox {
            ratio,
            pad_x: pad_x as f32,
            pad_y: pad_y as f32,
            orig_width: w0,
            orig_height: h0,
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn square_stays_in_its_box_and_maps_back() {
        // 640x480 grey with a red square at (100..200, 50..150).
        let mut img = RgbImage::from_pixel(640, 480, Rgb([90, 90, 90]));
        for y in 50..150 {
            for x in 100..200 {
                img.put_pixel(x, y, Rgb([250, 10, 10]));
            }
        }
        let (lb_img, lb) = letterbox(&img, 320, 114);
        assert_eq!((lb_img.width(), lb_img.height()), (320, 320));
        assert_eq!((lb.ratio, lb.pad_x, lb.pad_y), (0.5, 0.0, 40.0));
        let b = lb.to_letterboxed([100.0, 50.0, 200.0, 150.0]);
        assert_eq!(b, [50.0, 65.0, 100.0, 115.0]);
        let red = crate::testutil::red_bbox(&lb_img).unwrap();
        crate::testutil::assert_tight(red, b, 1.5);
        assert_eq!(lb_img.get_pixel(5, 5).0, [114; 3]);
        assert_eq!(lb.to_original(b), [100.0, 50.0, 200.0, 150.0]);
        // Mapped-back boxes are clipped to the original image.
        assert_eq!(
            lb.to_original([-10.0, 0.0, 400.0, 400.0]),
            [0.0, 0.0, 640.0, 480.0]
        );
        // Upscaling a small image.
        let (up, lb2) = letterbox_to(&RgbImage::new(100, 200), 640, 640, 0);
        assert_eq!(
            (up.width(), lb2.ratio, lb2.pad_x, lb2.pad_y),
            (640, 3.2, 160.0, 0.0)
        );
    }
}
