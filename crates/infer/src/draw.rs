//! Boxes drawn on the image for `predict --draw`: a coloured frame per detection and a
//! `name score` label on a filled strip above it (inside the box at the top border).

use ab_glyph::{Font, FontRef, GlyphId, PxScale, ScaleFont, point};
use citrus_core::Detection;
use image::{Rgb, RgbImage};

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
    // Line and text scale with the image (ultralytics' rule: a 4032 px photo is as readable
    // as a 640 px one), but a label is at most half its box tall: on a drone photo whose
    // fruit are 70 px, image-sized labels would hide the neighbouring fruit.
    let thick = ((w + h) / 2.0 * 0.003).round().max(1.0) as i32;
    let image_scale = ((w + h) / 2.0 * 0.02).max(MIN_TEXT_PX);
    let font = FontRef::try_from_slice(dejavu::sans::regular()).ok();
    for d in dets {
        let colour = Rgb(PALETTE[d.class % PALETTE.len()]);
        let [x1, y1, x2, y2] = d.bbox.map(|v| v.round() as i32);
        for t in 0..thick {
            let (bw, bh) = (x2 - x1 - 2 * t, y2 - y1 - 2 * t);
            if bw <= 0 || bh <= 0 {
                break;
            }
            hollow_rect(img, x1 + t, y1 + t, bw, bh, colour);
        }
        let Some(font) = &font else { continue };
        let name = names.get(d.class).map_or("?", String::as_str);
        let label = format!("{name} {:.2}", d.score);
        let scale = PxScale::from(label_px(image_scale, y2 - y1));
        let (tw, th) = text_size(font, scale, &label);
        let pad = (th / 4).max(1);
        let strip_h = th + 2 * pad;
        let top = if y1 - strip_h >= 0 { y1 - strip_h } else { y1 };
        filled_rect(img, x1, top, tw + 2 * pad, strip_h, colour);
        draw_text(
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

/// Smallest label text, in pixels: below this DejaVu Sans stops being legible.
const MIN_TEXT_PX: f32 = 11.0;

/// Text height of one box's label: the image's scale, capped at half the box's height, never
/// under [`MIN_TEXT_PX`].
fn label_px(image_scale: f32, box_h: i32) -> f32 {
    image_scale.min(box_h as f32 * 0.5).max(MIN_TEXT_PX)
}

/// Sets the pixel if it lies inside the image.
fn put(img: &mut RgbImage, x: i32, y: i32, c: Rgb<u8>) {
    if x >= 0 && y >= 0 && (x as u32) < img.width() && (y as u32) < img.height() {
        img.put_pixel(x as u32, y as u32, c);
    }
}

/// One-pixel frame of a `w` x `h` rectangle at `(x, y)`, clipped to the image.
fn hollow_rect(img: &mut RgbImage, x: i32, y: i32, w: i32, h: i32, c: Rgb<u8>) {
    for i in x..x + w {
        put(img, i, y, c);
        put(img, i, y + h - 1, c);
    }
    for j in y..y + h {
        put(img, x, j, c);
        put(img, x + w - 1, j, c);
    }
}

/// Filled `w` x `h` rectangle at `(x, y)`, clipped to the image.
fn filled_rect(img: &mut RgbImage, x: i32, y: i32, w: i32, h: i32, c: Rgb<u8>) {
    let (x0, y0) = (x.max(0), y.max(0));
    let x1 = (x + w).min(img.width() as i32);
    let y1 = (y + h).min(img.height() as i32);
    for j in y0..y1 {
        for i in x0..x1 {
            img.put_pixel(i as u32, j as u32, c);
        }
    }
}

/// Glyphs of a one-line `text` with their pen positions (baseline at the font's ascent),
/// and the line's width and height in pixels.
fn layout(font: &FontRef, scale: PxScale, text: &str) -> (Vec<(GlyphId, f32)>, i32, i32) {
    let sf = font.as_scaled(scale);
    let (mut caret, mut prev, mut glyphs) = (0.0f32, None::<GlyphId>, Vec::new());
    for ch in text.chars() {
        let id = sf.glyph_id(ch);
        if let Some(p) = prev {
            caret += sf.kern(p, id);
        }
        glyphs.push((id, caret));
        caret += sf.h_advance(id);
        prev = Some(id);
    }
    let height = (sf.ascent() - sf.descent()).ceil() as i32;
    (glyphs, caret.ceil() as i32, height)
}

/// Width and height of `text` in pixels.
fn text_size(font: &FontRef, scale: PxScale, text: &str) -> (i32, i32) {
    let (_, w, h) = layout(font, scale, text);
    (w, h)
}

/// Draws `text` with its top-left corner at `(x, y)`, each pixel blended by glyph coverage.
fn draw_text(
    img: &mut RgbImage,
    c: Rgb<u8>,
    x: i32,
    y: i32,
    scale: PxScale,
    font: &FontRef,
    text: &str,
) {
    let ascent = font.as_scaled(scale).ascent();
    let (glyphs, _, _) = layout(font, scale, text);
    for (id, pen) in glyphs {
        let g = id.with_scale_and_position(scale, point(pen, ascent));
        let Some(og) = font.outline_glyph(g) else {
            continue;
        };
        let b = og.px_bounds();
        og.draw(|gx, gy, cov| {
            let (px, py) = (
                x + b.min.x as i32 + gx as i32,
                y + b.min.y as i32 + gy as i32,
            );
            if px < 0 || py < 0 || px as u32 >= img.width() || py as u32 >= img.height() {
                return;
            }
            let under = img.get_pixel(px as u32, py as u32).0;
            let a = cov.clamp(0.0, 1.0);
            let mix = |k: usize| (under[k] as f32 * (1.0 - a) + c.0[k] as f32 * a).round() as u8;
            img.put_pixel(px as u32, py as u32, Rgb([mix(0), mix(1), mix(2)]));
        });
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
        // The label strip above the first box holds white text on the class colour.
        let strip = (50..120).flat_map(|x| (20..40).map(move |y| (x, y)));
        let px: Vec<[u8; 3]> = strip.map(|(x, y)| img.get_pixel(x, y).0).collect();
        assert!(px.contains(&PALETTE[0]), "no label strip");
        assert!(px.iter().any(|p| p[1] > 200 && p[2] > 200), "no white text");
    }

    #[test]
    fn labels_follow_the_photo_but_never_dwarf_their_fruit() {
        // A 3968 x 2976 drone photo: 69 px text by the image, 34 px over a 68 px fruit.
        let image = (3968.0f32 + 2976.0) / 2.0 * 0.02;
        assert_eq!(label_px(image, 68), 34.0);
        assert_eq!(label_px(image, 400), image);
        assert_eq!(label_px(image, 4), MIN_TEXT_PX);
        // Drawn: the strip above a 68 px box (text, padding) stays under its height; by the
        // image alone it would be over 100 px.
        let mut img = RgbImage::new(3968, 2976);
        let d = Detection {
            bbox: [500.0, 500.0, 568.0, 568.0],
            score: 0.9,
            class: 0,
        };
        draw_detections(&mut img, &[d], &["orange".into()]);
        let coloured = (400..500)
            .filter(|&y| img.get_pixel(502, y).0 == PALETTE[0])
            .count();
        assert!((20..=60).contains(&coloured), "strip {coloured} px tall");
    }
}
