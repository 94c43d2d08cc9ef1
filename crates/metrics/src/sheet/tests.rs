use super::*;

fn entry(bbox: [f64; 4], kind: WorstKind) -> WorstEntry {
    WorstEntry {
        image: 0,
        index: 0,
        category: 0,
        bbox,
        kind,
    }
}

fn count(img: &RgbImage, c: [u8; 3]) -> usize {
    img.pixels().filter(|p| p.0 == c).count()
}

#[test]
fn crop_range_pads_and_clips() {
    // 20 px box at 100: 10 px context each side.
    assert_eq!(crop_range(100.0, 20.0, 400), Some((90, 130)));
    // Near the edge: clipped to the image.
    assert_eq!(crop_range(2.0, 20.0, 400), Some((0, 32)));
    // Zero-size box: the least context still gives a crop.
    assert_eq!(crop_range(50.0, 0.0, 400), Some((42, 58)));
    // Wholly outside, left or right: nothing.
    assert_eq!(crop_range(-50.0, 20.0, 400), None);
    assert_eq!(crop_range(400.0, 20.0, 400), None);
    // Partly outside: the part inside.
    assert_eq!(crop_range(-10.0, 20.0, 400), Some((0, 20)));
}

#[test]
fn crop_cell_outlines_in_the_kind_colour() {
    let img = RgbImage::from_pixel(300, 200, Rgb([40, 160, 40]));
    let un = entry(
        [100.0, 50.0, 60.0, 40.0],
        WorstKind::Unmatched { score: 0.9 },
    );
    let c = crop_cell(&img, &un).unwrap();
    assert_eq!(c.dimensions(), (CELL, CELL));
    assert!(count(&c, UNMATCHED_COLOR) > 100);
    assert_eq!(count(&c, MISSED_COLOR), 0);
    // A 120x80 crop (60 + 2 * 30 by 40 + 2 * 20) scales to 160x107: letterboxed.
    assert!(count(&c, LETTERBOX) > 0);
    let mi = entry(
        [100.0, 50.0, 60.0, 40.0],
        WorstKind::Missed {
            best_iou: 0.2,
            best_box: Some([110.0, 55.0, 20.0, 20.0]),
        },
    );
    let c = crop_cell(&img, &mi).unwrap();
    assert!(count(&c, MISSED_COLOR) > 100);
    assert!(count(&c, NEAREST_COLOR) > 50);
    assert_eq!(count(&c, UNMATCHED_COLOR), 0);
}

#[test]
fn crop_cell_refuses_what_it_cannot_show() {
    let img = RgbImage::from_pixel(50, 50, Rgb([0, 0, 0]));
    let k = WorstKind::Unmatched { score: 0.5 };
    assert!(crop_cell(&img, &entry([f64::NAN, 0.0, 5.0, 5.0], k)).is_err());
    assert!(crop_cell(&img, &entry([0.0, f64::INFINITY, 5.0, 5.0], k)).is_err());
    assert!(crop_cell(&img, &entry([500.0, 500.0, 5.0, 5.0], k)).is_err());
    // Tiny image, huge box, negative size: a cell, no panic.
    let one = RgbImage::from_pixel(1, 1, Rgb([9, 9, 9]));
    assert!(crop_cell(&one, &entry([0.0, 0.0, 1.0, 1.0], k)).is_ok());
    assert!(crop_cell(&img, &entry([-1e300, -1e300, 1e301, 1e301], k)).is_ok());
    assert!(crop_cell(&img, &entry([10.0, 10.0, -5.0, -5.0], k)).is_ok());
}

#[test]
fn captions_stay_short() {
    let names = vec!["a-very-long-class-name-indeed".to_string()];
    let mut e = entry(
        [1.0, 2.0, 30.4, 1e301],
        WorstKind::Unmatched { score: 0.876 },
    );
    e.image = 12;
    assert_eq!(
        caption(&e, &names),
        [
            "score 0.88  a-very-long-cl".to_string(),
            "image 12, 30x1e301 px".into()
        ]
    );
    e.category = 3;
    e.bbox = [0.0, 0.0, -4.0, f64::NAN];
    e.kind = WorstKind::Missed {
        best_iou: 0.214,
        best_box: None,
    };
    assert_eq!(
        caption(&e, &names),
        [
            "best IoU 0.21  class 3".to_string(),
            "image 12, 0x0 px".into()
        ]
    );
}

#[test]
fn size_counts_rows_per_section() {
    let e = entry([0.0; 4], WorstKind::Unmatched { score: 1.0 });
    let mut w = Worst::default();
    assert_eq!(sheet_size(&w), NOTHING_SIZE);
    w.unmatched = vec![e; 9];
    let row = CELL + CAPTION_H + GAP;
    let width = GAP + COLUMNS * (CELL + GAP);
    assert_eq!(
        sheet_size(&w),
        (
            width,
            TITLE_H + SECTION_H + 2 * row + SECTION_H + EMPTY_SECTION_H + GAP
        )
    );
    // Cut to MAX_PER_SECTION.
    w.missed = vec![e; 1000];
    let rows = (MAX_PER_SECTION as u32).div_ceil(COLUMNS);
    assert_eq!(
        sheet_size(&w).1,
        TITLE_H + SECTION_H + 2 * row + SECTION_H + rows * row + GAP
    );
}
