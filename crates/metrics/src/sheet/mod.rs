//! The contact sheet: the boxes behind a low figure, shown as crops of the images.
//!
//! mAP and the [`Explain`](crate::Explain) numbers say *that* a model loses points; the
//! sheet shows *where*, so a person sees at a glance whether the model misses fruit, draws
//! them another size, or finds fruit nobody labelled. It has two sections, from the same
//! loose matching [`Explain`](crate::Explain) counts (COCO's greedy matching at IoU >=
//! [`MATCH_IOU`], same class; see [`explain`]):
//!
//! - **Confident predictions no label matches** (red outline): predictions with score >=
//!   [`CONFIDENT_SCORE`] that no label matches, highest score first. Fruit in the crop
//!   means the labels miss it (a labelling gap, the model is right); leaves or sky mean a
//!   false positive.
//! - **Labels no prediction matches** (blue outline): labels no prediction matches, largest
//!   first (the most obvious misses). The orange outline, when there is one, is the
//!   prediction of the same class that overlaps the label most, at any score, and the
//!   caption gives its IoU: a best IoU near 0.1-0.3 with an orange box on the fruit means
//!   the fruit is found but drawn another size (compare the box ratios of the report); a
//!   best IoU of 0 means it is not found at all.
//!
//! Each cell is the box with [`CONTEXT`] of its size added on every side (clipped to the
//! image), scaled to fit a [`CELL`] x [`CELL`] square (aspect kept, letterboxed in grey),
//! with a caption: the score or best IoU, the class, the image index (the order images were
//! given to the [`Evaluator`](crate::Evaluator)) and the box size in pixels.
//!
//! [`worst`] picks the entries (pure, no images); [`write_contact_sheet`] draws them.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Once;

use image::imageops::{self, FilterType};
use image::{ImageEncoder, Rgb, RgbImage};
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters::style::{FontStyle, register_font};
use serde::Serialize;

use crate::MetricsError;
use crate::coco::{CocoDt, CocoGt, CocoImage, CocoParams, bbox_iou};
use crate::explain::{self, CONFIDENT_SCORE, MATCH_IOU};

/// Most cells drawn per section, whatever `n` the [`Worst`] was selected with: bounds the
/// sheet's size and the time spent cropping.
pub const MAX_PER_SECTION: usize = 64;
/// Side in pixels of a cell's square crop.
pub const CELL: u32 = 160;
/// Height in pixels of the two caption lines under a cell.
pub const CAPTION_H: u32 = 34;
/// Space in pixels between cells and around the grid.
pub const GAP: u32 = 8;
/// Cells per row.
pub const COLUMNS: u32 = 8;
/// Context around a box, as a fraction of its width (height) added left and right (above
/// and below), so the crop shows what the box sits on.
pub const CONTEXT: f64 = 0.5;
/// Least context in pixels on each side, so a tiny or zero-size box still shows its
/// surroundings.
const MIN_CONTEXT_PX: f64 = 8.0;
/// Height of the sheet's title.
const TITLE_H: u32 = 40;
/// Height of a section's two header lines.
const SECTION_H: u32 = 44;
/// Height of the "none" line of a section without entries.
const EMPTY_SECTION_H: u32 = 24;
/// Size of the sheet written when there is nothing to show.
pub const NOTHING_SIZE: (u32, u32) = (640, 80);

/// Outline of a confident prediction no label matches.
pub const UNMATCHED_COLOR: [u8; 3] = [230, 25, 25];
/// Outline of a label no prediction matches.
pub const MISSED_COLOR: [u8; 3] = [25, 90, 235];
/// Outline of the prediction overlapping a missed label most.
pub const NEAREST_COLOR: [u8; 3] = [255, 160, 0];
/// Letterbox around a crop that is not square.
const LETTERBOX: [u8; 3] = [96, 96, 96];
/// Background of a cell whose image or box could not be shown.
const UNAVAILABLE: [u8; 3] = [225, 225, 225];

/// Font family registered for the sheet's text (the same DejaVu Sans as [`crate::plots`]).
const FONT: &str = "sans-serif";

/// Why an entry is on the sheet.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum WorstKind {
    /// A prediction with score >= [`CONFIDENT_SCORE`] that no label matches.
    Unmatched {
        /// The prediction's score.
        score: f64,
    },
    /// A label that no prediction matches.
    Missed {
        /// Highest IoU that any prediction of the label's class in its image reaches on
        /// it, at any score; 0 when there is none.
        best_iou: f64,
        /// That prediction's box (`[x, y, w, h]`), `None` when no prediction overlaps.
        best_box: Option<[f64; 4]>,
    },
}

/// One box on the sheet.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct WorstEntry {
    /// Index of the image in the evaluated slice (for an [`Evaluator`](crate::Evaluator):
    /// the order of its `add_image` calls).
    pub image: usize,
    /// Index of the box in that image's `dts` (unmatched) or `gts` (missed).
    pub index: usize,
    /// Category of the box.
    pub category: usize,
    /// The box, `[x, y, w, h]` in image pixels.
    pub bbox: [f64; 4],
    /// Why it is listed.
    pub kind: WorstKind,
}

/// The entries of a contact sheet, from [`worst`].
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Worst {
    /// Confident predictions no label matches, highest score first (ties: image, then
    /// index), at most `n`.
    pub unmatched: Vec<WorstEntry>,
    /// Labels no prediction matches, largest box area first (ties: image, then index), at
    /// most `n`.
    pub missed: Vec<WorstEntry>,
    /// All confident predictions no label matches (before the cut to `n`): the same count
    /// as [`Explain::unmatched_confident`](crate::Explain::unmatched_confident).
    pub unmatched_total: usize,
    /// All labels no prediction matches (crowd labels and labels outside the "all" area
    /// range are ignored by COCO and never listed).
    pub missed_total: usize,
}

impl Worst {
    /// Whether both sections are empty.
    pub fn is_empty(&self) -> bool {
        self.unmatched.is_empty() && self.missed.is_empty()
    }
}

/// The top `n` confident predictions no label matches and the top `n` labels no prediction
/// matches in `images` (categories `0..num_categories`), with the matches
/// [`Explain::compute`](crate::Explain::compute) counts: `params` evaluated at IoU
/// [`MATCH_IOU`], area "all", the top `max_dets[2]` predictions per image and class.
///
/// # Panics
/// As [`crate::coco::evaluate`]: if a box's category is `>= num_categories`.
pub fn worst(images: &[CocoImage], num_categories: usize, params: &CocoParams, n: usize) -> Worst {
    let ev = explain::loose_evaluate(images, num_categories, params);
    let matches = ev.matches_at(MATCH_IOU).unwrap_or(&[]);
    let mut dt_taken: Vec<Vec<bool>> = images.iter().map(|i| vec![false; i.dts.len()]).collect();
    let mut gt_taken: Vec<Vec<bool>> = images.iter().map(|i| vec![false; i.gts.len()]).collect();
    for m in matches {
        dt_taken[m.image][m.det] = true;
        gt_taken[m.image][m.gt] = true;
    }
    // (score, image, index), highest score first; the index order breaks ties so the
    // sheet is the same on every run.
    let mut unmatched: Vec<(f64, usize, usize)> = Vec::new();
    for (i, img) in images.iter().enumerate() {
        for (d, dt) in img.dts.iter().enumerate() {
            if dt.score >= CONFIDENT_SCORE && !dt_taken[i][d] {
                unmatched.push((dt.score, i, d));
            }
        }
    }
    unmatched.sort_by(|a, b| b.0.total_cmp(&a.0).then((a.1, a.2).cmp(&(b.1, b.2))));
    // Only the labels COCO counts: a crowd label or one outside the "all" area range is
    // ignored and can never be missed.
    let [lo, hi] = params.area_rngs[0];
    let mut missed: Vec<(f64, usize, usize)> = Vec::new();
    for (i, img) in images.iter().enumerate() {
        for (g, gt) in img.gts.iter().enumerate() {
            if !gt.iscrowd && gt.area >= lo && gt.area <= hi && !gt_taken[i][g] {
                missed.push((box_area(&gt.bbox), i, g));
            }
        }
    }
    missed.sort_by(|a, b| b.0.total_cmp(&a.0).then((a.1, a.2).cmp(&(b.1, b.2))));
    Worst {
        unmatched_total: unmatched.len(),
        missed_total: missed.len(),
        unmatched: unmatched
            .iter()
            .take(n)
            .map(|&(score, i, d)| dt_entry(i, d, &images[i].dts[d], score))
            .collect(),
        missed: missed
            .iter()
            .take(n)
            .map(|&(_, i, g)| gt_entry(&images[i], i, g))
            .collect(),
    }
}

/// `w * h` for ordering; a NaN area sorts last (below any real one).
fn box_area(b: &[f64; 4]) -> f64 {
    let a = b[2] * b[3];
    if a.is_nan() { f64::NEG_INFINITY } else { a }
}

fn dt_entry(image: usize, index: usize, dt: &CocoDt, score: f64) -> WorstEntry {
    WorstEntry {
        image,
        index,
        category: dt.category,
        bbox: dt.bbox,
        kind: WorstKind::Unmatched { score },
    }
}

/// A missed label with the prediction of its class overlapping it most (COCO's IoU; ties
/// keep the first prediction).
fn gt_entry(img: &CocoImage, image: usize, index: usize) -> WorstEntry {
    let gt: &CocoGt = &img.gts[index];
    let mut best_iou = 0.0;
    let mut best_box = None;
    for dt in img.dts.iter().filter(|d| d.category == gt.category) {
        let iou = bbox_iou(&dt.bbox, &gt.bbox, false);
        if iou > best_iou {
            best_iou = iou;
            best_box = Some(dt.bbox);
        }
    }
    WorstEntry {
        image,
        index,
        category: gt.category,
        bbox: gt.bbox,
        kind: WorstKind::Missed { best_iou, best_box },
    }
}

/// Size `(width, height)` in pixels of the sheet [`write_contact_sheet`] draws for
/// `worst`: [`COLUMNS`] cells wide, one block of rows per section (each section's entries
/// cut to [`MAX_PER_SECTION`]); [`NOTHING_SIZE`] when `worst` is empty.
pub fn sheet_size(worst: &Worst) -> (u32, u32) {
    if worst.is_empty() {
        return NOTHING_SIZE;
    }
    let width = GAP + COLUMNS * (CELL + GAP);
    let body = |k: usize| {
        let k = k.min(MAX_PER_SECTION) as u32;
        if k == 0 {
            EMPTY_SECTION_H
        } else {
            k.div_ceil(COLUMNS) * (CELL + CAPTION_H + GAP)
        }
    };
    let height = TITLE_H
        + SECTION_H
        + body(worst.unmatched.len())
        + SECTION_H
        + body(worst.missed.len())
        + GAP;
    (width, height)
}

/// One line of text to draw over the sheet.
struct Label {
    text: String,
    at: (i32, i32),
    size: f64,
    bold: bool,
    center: bool,
}

impl Label {
    fn new(text: impl Into<String>, at: (u32, u32), size: f64) -> Self {
        Self {
            text: text.into(),
            at: (at.0 as i32, at.1 as i32),
            size,
            bold: false,
            center: false,
        }
    }
}

/// What a cell shows: the crop, or why there is none.
enum CellImage {
    Crop(RgbImage),
    Missing(&'static str),
}

/// Draw `worst` as a PNG contact sheet at `path` (see the [module doc](self)); returns the
/// number of cells drawn with a crop.
///
/// `images(i)` gives image `i` of the evaluated slice (the [`WorstEntry::image`] index), in
/// the pixels the boxes are in; it is called at most once per image, in ascending index
/// order, and each image is dropped once its cells are cut. `None` (a file that no longer
/// loads) leaves its cells grey with "image unavailable". A box with a non-finite
/// coordinate or wholly outside its image gets a grey cell saying so. `names` are the class
/// names (a missing one prints as `class N`). At most [`MAX_PER_SECTION`] entries per
/// section are drawn. When `worst` is empty a small sheet says there is nothing to show.
///
/// The PNG is written atomically ([`citrus_core::fs::write_atomic`]): a reader never sees
/// half a file. The folder is created if needed.
pub fn write_contact_sheet(
    path: impl AsRef<Path>,
    worst: &Worst,
    images: &mut dyn FnMut(usize) -> Option<RgbImage>,
    names: &[String],
) -> Result<usize, MetricsError> {
    let path = path.as_ref();
    let (w, h) = sheet_size(worst);
    let mut canvas = RgbImage::from_pixel(w, h, Rgb([255, 255, 255]));
    let mut labels = Vec::new();
    if worst.is_empty() {
        let mut l = Label::new(
            "Nothing to show: every confident prediction matches a label and every label \
             a prediction",
            (w / 2, h / 2 - 8),
            14.0,
        );
        l.center = true;
        labels.push(l);
        return save(path, canvas, &labels).map(|()| 0);
    }
    let entries = shown_entries(worst);
    let cells = cut_cells(&entries, images);
    let drawn = cells
        .iter()
        .filter(|c| matches!(c, CellImage::Crop(_)))
        .count();
    labels.push(Label::new(
        format!(
            "Why the figure is low: loose matches at IoU >= {MATCH_IOU}, same class \
             (image index and box size under each crop)"
        ),
        (GAP, 12),
        16.0,
    ));
    let mut y = TITLE_H;
    for section in [Section::Unmatched, Section::Missed] {
        y = layout_section(
            section,
            worst,
            &entries,
            &cells,
            names,
            y,
            &mut canvas,
            &mut labels,
        );
    }
    save(path, canvas, &labels)?;
    Ok(drawn)
}

/// The two sections of a sheet.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Section {
    Unmatched,
    Missed,
}

/// The entries drawn, unmatched then missed, each section cut to [`MAX_PER_SECTION`].
fn shown_entries(worst: &Worst) -> Vec<(Section, &WorstEntry)> {
    let un = worst.unmatched.iter().take(MAX_PER_SECTION);
    let mi = worst.missed.iter().take(MAX_PER_SECTION);
    un.map(|e| (Section::Unmatched, e))
        .chain(mi.map(|e| (Section::Missed, e)))
        .collect()
}

/// The cell image of every entry, loading each image once: entries are grouped by image
/// index, so memory holds one full image at a time plus the small crops.
fn cut_cells(
    entries: &[(Section, &WorstEntry)],
    images: &mut dyn FnMut(usize) -> Option<RgbImage>,
) -> Vec<CellImage> {
    let mut by_image: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
    for (k, (_, e)) in entries.iter().enumerate() {
        by_image.entry(e.image).or_default().push(k);
    }
    let mut cells: Vec<CellImage> = entries
        .iter()
        .map(|_| CellImage::Missing("image unavailable"))
        .collect();
    for (image, ks) in by_image {
        let Some(img) = images(image) else { continue };
        for k in ks {
            cells[k] = match crop_cell(&img, entries[k].1) {
                Ok(c) => CellImage::Crop(c),
                Err(why) => CellImage::Missing(why),
            };
        }
    }
    cells
}

/// Pixel range `[lo, hi)` of one axis of the crop around a box starting at `start` with
/// extent `len`, clipped to `0..limit`; `None` when nothing of it is inside.
fn crop_range(start: f64, len: f64, limit: u32) -> Option<(u32, u32)> {
    let len = len.max(0.0);
    let pad = (len * CONTEXT).max(MIN_CONTEXT_PX);
    let lo = (start - pad).floor().clamp(0.0, f64::from(limit));
    let hi = (start + len + pad).ceil().clamp(0.0, f64::from(limit));
    // The crop may hold only context when the box itself lies outside: show it only when
    // the box reaches into the image.
    let inside = start < f64::from(limit) && start + len >= 0.0;
    (hi > lo && inside).then_some((lo as u32, hi as u32))
}

/// The [`CELL`]-square cell of one entry: its crop scaled to fit, letterboxed, with the
/// outlines; `Err` says why there is no crop.
fn crop_cell(img: &RgbImage, e: &WorstEntry) -> Result<RgbImage, &'static str> {
    if !e.bbox.iter().all(|v| v.is_finite()) {
        return Err("box not finite");
    }
    let [bx, by, bw, bh] = e.bbox;
    let (x0, x1) = crop_range(bx, bw, img.width()).ok_or("box outside image")?;
    let (y0, y1) = crop_range(by, bh, img.height()).ok_or("box outside image")?;
    let (cw, ch) = (x1 - x0, y1 - y0);
    let scale = (f64::from(CELL) / f64::from(cw)).min(f64::from(CELL) / f64::from(ch));
    let tw = ((f64::from(cw) * scale).round() as u32).clamp(1, CELL);
    let th = ((f64::from(ch) * scale).round() as u32).clamp(1, CELL);
    let view = imageops::crop_imm(img, x0, y0, cw, ch);
    // Area averaging when shrinking keeps detail; nearest when enlarging shows the real
    // pixels of a tiny box instead of a blur.
    let thumb = if tw < cw || th < ch {
        imageops::thumbnail(&*view, tw, th)
    } else {
        imageops::resize(&*view, tw, th, FilterType::Nearest)
    };
    let mut cell = RgbImage::from_pixel(CELL, CELL, Rgb(LETTERBOX));
    let (ox, oy) = ((CELL - tw) / 2, (CELL - th) / 2);
    imageops::replace(&mut cell, &thumb, i64::from(ox), i64::from(oy));
    let (sx, sy) = (f64::from(tw) / f64::from(cw), f64::from(th) / f64::from(ch));
    let to_cell = |b: &[f64; 4]| {
        [
            f64::from(ox) + (b[0] - f64::from(x0)) * sx,
            f64::from(oy) + (b[1] - f64::from(y0)) * sy,
            f64::from(ox) + (b[0] + b[2].max(0.0) - f64::from(x0)) * sx,
            f64::from(oy) + (b[1] + b[3].max(0.0) - f64::from(y0)) * sy,
        ]
    };
    let clip = [ox, oy, ox + tw, oy + th];
    let color = match e.kind {
        WorstKind::Unmatched { .. } => UNMATCHED_COLOR,
        WorstKind::Missed { best_box, .. } => {
            if let Some(b) = best_box.filter(|b| b.iter().all(|v| v.is_finite())) {
                outline(&mut cell, to_cell(&b), clip, NEAREST_COLOR);
            }
            MISSED_COLOR
        }
    };
    outline(&mut cell, to_cell(&e.bbox), clip, color);
    Ok(cell)
}

/// A 2-pixel outline of the `[x1, y1, x2, y2]` rectangle (cell pixels) in `color`, drawn
/// only inside `clip` (`[x0, y0, x1, y1)`, the crop within the letterbox): an edge that
/// lies outside the image is not drawn rather than drawn at the crop's border.
fn outline(cell: &mut RgbImage, r: [f64; 4], clip: [u32; 4], color: [u8; 3]) {
    const T: i64 = 2;
    // Clamp before converting: a far-away box must not overflow.
    let c = |v: f64| v.clamp(-4.0, f64::from(CELL) + 4.0).round() as i64;
    let [x1, y1, x2, y2] = r.map(c);
    let [cx0, cy0, cx1, cy1] = clip.map(i64::from);
    let mut put = |x: i64, y: i64| {
        if x >= cx0 && x < cx1 && y >= cy0 && y < cy1 {
            cell.put_pixel(x as u32, y as u32, Rgb(color));
        }
    };
    for x in x1..=x2 + T - 1 {
        for t in 0..T {
            put(x, y1 + t);
            put(x, y2 + t);
        }
    }
    for y in y1..=y2 + T - 1 {
        for t in 0..T {
            put(x1 + t, y);
            put(x2 + t, y);
        }
    }
}

/// Two header lines of `section`, then its cells (crop and caption); returns the y below it.
fn layout_section(
    section: Section,
    worst: &Worst,
    entries: &[(Section, &WorstEntry)],
    cells: &[CellImage],
    names: &[String],
    y: u32,
    canvas: &mut RgbImage,
    labels: &mut Vec<Label>,
) -> u32 {
    let (title, help, shown, total) = match section {
        Section::Unmatched => (
            "Confident predictions no label matches",
            format!(
                "red: score >= {CONFIDENT_SCORE}, highest first. Fruit in the crop: the \
                 labels miss it; no fruit: a false positive"
            ),
            worst.unmatched.len().min(MAX_PER_SECTION),
            worst.unmatched_total,
        ),
        Section::Missed => (
            "Labels no prediction matches",
            "blue: the label, largest first; orange: the prediction of its class overlapping \
             it most. Best IoU above 0: found but drawn another size or place; 0: not found"
                .to_string(),
            worst.missed.len().min(MAX_PER_SECTION),
            worst.missed_total,
        ),
    };
    let mut head = Label::new(format!("{title}: {shown} of {total}"), (GAP, y + 6), 15.0);
    head.bold = true;
    labels.push(head);
    labels.push(Label::new(help, (GAP, y + 25), 12.0));
    let top = y + SECTION_H;
    if shown == 0 {
        labels.push(Label::new("none", (GAP, top + 2), 13.0));
        return top + EMPTY_SECTION_H;
    }
    let mine = entries
        .iter()
        .zip(cells)
        .filter(|((s, _), _)| *s == section);
    for (k, ((_, e), cell)) in mine.enumerate() {
        let (col, row) = (k as u32 % COLUMNS, k as u32 / COLUMNS);
        let x = GAP + col * (CELL + GAP);
        let cy = top + row * (CELL + CAPTION_H + GAP);
        place_cell(canvas, labels, cell, (x, cy));
        let [line1, line2] = caption(e, names);
        labels.push(Label::new(line1, (x, cy + CELL + 3), 12.0));
        labels.push(Label::new(line2, (x, cy + CELL + 18), 12.0));
    }
    top + (shown as u32).div_ceil(COLUMNS) * (CELL + CAPTION_H + GAP)
}

/// Paste a cell's crop at `(x, y)`, or a grey square with the reason it has none.
fn place_cell(
    canvas: &mut RgbImage,
    labels: &mut Vec<Label>,
    cell: &CellImage,
    (x, y): (u32, u32),
) {
    match cell {
        CellImage::Crop(c) => imageops::replace(canvas, c, i64::from(x), i64::from(y)),
        CellImage::Missing(why) => {
            let grey = RgbImage::from_pixel(CELL, CELL, Rgb(UNAVAILABLE));
            imageops::replace(canvas, &grey, i64::from(x), i64::from(y));
            let mut l = Label::new(*why, (x + CELL / 2, y + CELL / 2 - 7), 12.0);
            l.center = true;
            labels.push(l);
        }
    }
}

/// The two caption lines of a cell: why it is listed and the class; where it is and its size.
fn caption(e: &WorstEntry, names: &[String]) -> [String; 2] {
    let name: String = match names.get(e.category) {
        Some(n) => n.chars().take(14).collect(),
        None => format!("class {}", e.category),
    };
    let first = match e.kind {
        WorstKind::Unmatched { score } => format!("score {score:.2}  {name}"),
        WorstKind::Missed { best_iou, .. } => format!("best IoU {best_iou:.2}  {name}"),
    };
    // An inverted (or NaN) side prints as 0; a huge one in exponent form so the caption
    // stays under its cell.
    let size = |v: f64| {
        let v = v.max(0.0);
        if v < 1e5 {
            format!("{v:.0}")
        } else {
            format!("{v:.0e}")
        }
    };
    let second = format!(
        "image {}, {}x{} px",
        e.image,
        size(e.bbox[2]),
        size(e.bbox[3])
    );
    [first, second]
}

/// Register DejaVu Sans under [`FONT`] once per process. The same registration as
/// `plots`' (whose helper is private to it); registering the same bytes twice is harmless.
fn ensure_fonts() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The embedded fonts are valid TrueType; failure would be a packaging bug.
        let _ = register_font(FONT, FontStyle::Normal, dejavu::sans::regular());
        let _ = register_font(FONT, FontStyle::Bold, dejavu::sans::bold());
    });
}

/// Draw `labels` over `canvas` and write it as a PNG at `path`, atomically.
fn save(path: &Path, canvas: RgbImage, labels: &[Label]) -> Result<(), MetricsError> {
    ensure_fonts();
    let (w, h) = canvas.dimensions();
    let mut buf = canvas.into_raw();
    draw_labels(&mut buf, (w, h), labels).map_err(|msg| MetricsError::Draw {
        path: path.to_path_buf(),
        msg,
    })?;
    let mut png = Vec::new();
    image::codecs::png::PngEncoder::new(&mut png)
        .write_image(&buf, w, h, image::ExtendedColorType::Rgb8)
        .map_err(|source| MetricsError::Png {
            path: path.to_path_buf(),
            source,
        })?;
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|source| MetricsError::CreateDir {
            path: dir.to_path_buf(),
            source,
        })?;
    }
    citrus_core::fs::write_atomic(path, &png)?;
    Ok(())
}

/// Draw the text of `labels` (black) into the RGB buffer `buf` of size `(w, h)`; plotters'
/// error as text, since its type borrows the buffer.
fn draw_labels(buf: &mut [u8], (w, h): (u32, u32), labels: &[Label]) -> Result<(), String> {
    let root = BitMapBackend::with_buffer(buf, (w, h)).into_drawing_area();
    for l in labels {
        let style = if l.bold {
            FontStyle::Bold
        } else {
            FontStyle::Normal
        };
        let hpos = if l.center { HPos::Center } else { HPos::Left };
        let font = TextStyle::from((FONT, l.size, style).into_font())
            .color(&BLACK)
            .pos(Pos::new(hpos, VPos::Top));
        root.draw_text(&l.text, &font, l.at)
            .map_err(|e| e.to_string())?;
    }
    root.present().map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests;
