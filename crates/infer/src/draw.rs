//! Boxes drawn on the image for `predict --draw`: a coloured frame per detection and a
//! `name score` label on a filled strip above it (inside the box at the top border).

use ab_glyph::{FontRef, PxScale};
use citrus_core::Detection;
use image::{Rgb, RgbImage};
use imageproc::drawing::{draw_filled_rect_mut, draw_hollow_rect_mut, draw_text_mut, text_size};
use imageproc::rect::Rect;

/// ultralytics' first colours, one per class.
const PALETTE: [[u8; 3]; 8] = [
    [255, 56, 56],
    [255, 157, 151],
    [255, 112, 31],
    [255, 178, 29],
    [207, 210, 49],
    [72, 249, 10],
    [146, 204, 23],
    [61, 219, 134],
];

/// Draws `dets` (xyxy in `img` pixels) with labels from `names`.
pub fn draw_detections(img: &mut RgbImage, dets: &[Detection], names: &[String]) {
    let (w, h) = (img.width() as f32, img.height() as f32);
    // Line and text scale with the image so a 4032 px photo is as readable as a 640 px one.
    let thick = ((w + h) / 2.0 * 0.003).round().max(1.0) as i32;
    let scale = PxScale::from(((w + h) / 2.0 * 0.02).max(11.0));
    let font = FontRef::try_from_slice(dejavu::sans::regular()).ok();
    for d in dets {
        let colour = Rgb(PALETTE[d.class % PALETTE.len()]);
        let [x1, y1, x2, y2] = d.bbox.map(|v| v.round() as i32);
        for t in 0..thick {
            let (bw, bh) = (x2 - x1 - 2 * t, y2 - y1 - 2 * t);
            if bw <= 0 || bh <= 0 {
                break;
            }
            draw_hollow_rect_mut(
                img,
                Rect::at(x1 + t, y1 + t).of_size(bw as u32, bh as u32),
                colour,
            );
        }
        let Some(font) = &font else { continue };
        let name = names.get(d.class).map_or("?", String::as_str);
        let label = format!("{name} {:.2}", d.score);
        let (tw, th) = text_size(scale, font, &label);
        let pad = (th as i32 / 4).max(1);
        let strip_h = th as i32 + 2 * pad;
        let top = if y1 - strip_h >= 0 { y1 - strip_h } else { y1 };
        draw_filled_rect_mut(
            img,
            Rect::at(x1, top).of_size(tw + 2 * pad as u32, strip_h as u32),
            colour,
        );
        draw_text_mut(
            img,
            Rgb([255, 255, 255]),
            x1 + pad,
            top + pad,
            scale,
            font,
            &label,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_is_drawn_in_the_class_colour_and_nothing_panics_at_borders() {
        let mut img = RgbImage::new(200, 100);
        let dets = [
            Detection {
                bbox: [50.0, 40.0, 150.0, 90.0],
                score: 0.9,
                class: 0,
            },
            // Touching the borders and degenerate: must not panic.
            Detection {
                bbox: [0.0, 0.0, 200.0, 100.0],
                score: 0.5,
                class: 9,
            },
            Detection {
                bbox: [10.0, 10.0, 10.0, 10.0],
                score: 0.5,
                class: 1,
            },
        ];
        draw_detections(&mut img, &dets, &["orange".into()]);
        assert_eq!(img.get_pixel(100, 89).0, PALETTE[0]);
        assert_eq!(img.get_pixel(149, 60).0, PALETTE[0]);
        assert_eq!(img.get_pixel(100, 70).0, [0, 0, 0]);
    }
}
