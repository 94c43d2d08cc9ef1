//! PNG plots: line plots (PR/F1/P/R curves, any metric over epochs), a
//! results.csv grid like ultralytics' results.png, and the confusion matrix.
//!
//! Text is drawn with DejaVu Sans embedded in the binary (the `dejavu` crate,
//! registered with plotters' ab_glyph renderer), so plots render the same on a
//! machine without any font installed. Pixels are drawn into an RGB buffer and
//! encoded with the `image` crate.

use std::path::Path;
use std::sync::Once;

use citrus_core::fs::read_input_string;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters::style::{FontStyle, register_font};

pub use plotters::style::RGBColor;

use crate::MetricsError;

/// Largest results.csv read (one short row per epoch: a few hundred kB at most).
pub const MAX_RESULTS_CSV_BYTES: u64 = 64 << 20;

/// What the drawing code returns: plotters' error as text (its type borrows the backend);
/// [`render_png`] names the file.
type Drawn = Result<(), String>;

const FONT: &str = "sans-serif";

/// matplotlib's tab10, so the plots look familiar to ultralytics users.
pub const PALETTE: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

fn ensure_fonts() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The embedded fonts are valid TrueType; failure would be a packaging bug.
        let _ = register_font(FONT, FontStyle::Normal, dejavu::sans::regular());
        let _ = register_font(FONT, FontStyle::Bold, dejavu::sans::bold());
    });
}

/// Render with `draw` on a white `w x h` canvas and save as PNG.
fn render_png(
    path: &Path,
    (w, h): (u32, u32),
    draw: impl FnOnce(&DrawingArea<BitMapBackend<'_>, Shift>) -> Drawn,
) -> Result<(), MetricsError> {
    ensure_fonts();
    let mut buf = vec![255u8; (w * h * 3) as usize];
    (|| {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        draw(&root)?;
        root.present().map_err(|e| e.to_string())
    })()
    .map_err(|msg| MetricsError::Draw {
        path: path.to_path_buf(),
        msg,
    })?;
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|source| MetricsError::CreateDir {
            path: dir.to_path_buf(),
            source,
        })?;
    }
    image::save_buffer(path, &buf, w, h, image::ExtendedColorType::Rgb8).map_err(|source| {
        MetricsError::Png {
            path: path.to_path_buf(),
            source,
        }
    })
}

/// Where the legend goes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Legend {
    /// No legend.
    None,
    /// Inside the plot, top right (the default).
    UpperRight,
    /// Inside the plot, bottom left.
    LowerLeft,
    /// Inside the plot, bottom right.
    LowerRight,
    /// Inside the plot, top left.
    UpperLeft,
}

/// One line of a plot.
#[derive(Clone, Debug, PartialEq)]
pub struct Line {
    /// Legend label; an empty name keeps the line out of the legend.
    pub name: String,
    /// `(x, y)` points in drawing order.
    pub points: Vec<(f64, f64)>,
    /// Stroke colour.
    pub color: RGBColor,
    /// Stroke width in pixels.
    pub width: u32,
}

/// Layout of a [`line_plot_with`] plot.
#[derive(Clone, Debug, PartialEq)]
pub struct LinePlot {
    /// Caption above the plot.
    pub title: String,
    /// Label of the x axis.
    pub x_label: String,
    /// Label of the y axis.
    pub y_label: String,
    /// Axis ranges; `None` fits the data.
    pub x_range: Option<(f64, f64)>,
    /// Range of the y axis; `None` fits the data.
    pub y_range: Option<(f64, f64)>,
    /// Image size `(width, height)` in pixels.
    pub size: (u32, u32),
    /// Where the legend goes.
    pub legend: Legend,
}

impl LinePlot {
    /// A 900x675 plot, axes fitted to the data, legend upper right.
    pub fn new(title: &str, x_label: &str, y_label: &str) -> Self {
        Self {
            title: title.into(),
            x_label: x_label.into(),
            y_label: y_label.into(),
            x_range: None,
            y_range: None,
            size: (900, 675),
            legend: Legend::UpperRight,
        }
    }
}

/// Data range of finite values, padded so flat or single-point data still plots.
fn fit_range(vals: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in vals.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    let pad = if hi > lo {
        (hi - lo) * 0.05
    } else {
        lo.abs().max(1.0) * 0.05
    };
    (lo - pad, hi + pad)
}

fn finite_runs(points: &[(f64, f64)]) -> Vec<Vec<(f64, f64)>> {
    // Non-finite values (an empty CSV cell, a NaN loss) break the line.
    let mut runs = vec![Vec::new()];
    for &(x, y) in points {
        if x.is_finite() && y.is_finite() {
            runs.last_mut().unwrap().push((x, y));
        } else if !runs.last().unwrap().is_empty() {
            runs.push(Vec::new());
        }
    }
    runs.retain(|r| !r.is_empty());
    runs
}

fn draw_lines(
    area: &DrawingArea<BitMapBackend<'_>, Shift>,
    spec: &LinePlot,
    lines: &[Line],
    title_size: u32,
) -> Drawn {
    let e = |e: DrawingAreaErrorKind<_>| e.to_string();
    let x_range = spec
        .x_range
        .unwrap_or_else(|| fit_range(lines.iter().flat_map(|l| l.points.iter().map(|p| p.0))));
    let y_range = spec
        .y_range
        .unwrap_or_else(|| fit_range(lines.iter().flat_map(|l| l.points.iter().map(|p| p.1))));
    let small = title_size < 20;
    let mut chart = ChartBuilder::on(area)
        .caption(&spec.title, (FONT, title_size))
        .margin(if small { 8 } else { 15 })
        .x_label_area_size(if small { 30 } else { 50 })
        .y_label_area_size(if small { 50 } else { 65 })
        .build_cartesian_2d(x_range.0..x_range.1, y_range.0..y_range.1)
        .map_err(e)?;
    let label_size = if small { 12 } else { 16 };
    chart
        .configure_mesh()
        .x_desc(&spec.x_label)
        .y_desc(&spec.y_label)
        .axis_desc_style((FONT, label_size + 2))
        .label_style((FONT, label_size))
        .light_line_style(RGBColor(235, 235, 235))
        .bold_line_style(RGBColor(210, 210, 210))
        .x_labels(6)
        .y_labels(6)
        .draw()
        .map_err(e)?;
    for line in lines {
        let style = line.color.stroke_width(line.width);
        let mut first = true;
        for run in finite_runs(&line.points) {
            let anno = chart.draw_series(LineSeries::new(run, style)).map_err(e)?;
            if first && spec.legend != Legend::None && !line.name.is_empty() {
                let color = line.color;
                let w = line.width;
                anno.label(line.name.clone()).legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(w))
                });
            }
            first = false;
        }
    }
    let pos = match spec.legend {
        Legend::None => None,
        Legend::UpperRight => Some(SeriesLabelPosition::UpperRight),
        Legend::LowerLeft => Some(SeriesLabelPosition::LowerLeft),
        Legend::LowerRight => Some(SeriesLabelPosition::LowerRight),
        Legend::UpperLeft => Some(SeriesLabelPosition::UpperLeft),
    };
    if let Some(pos) = pos
        && lines.iter().any(|l| !l.name.is_empty())
    {
        chart
            .configure_series_labels()
            .position(pos)
            .label_font((FONT, label_size))
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(160, 160, 160))
            .draw()
            .map_err(e)?;
    }
    Ok(())
}

/// Plot lines with full control over layout.
pub fn line_plot_with(
    path: impl AsRef<Path>,
    spec: &LinePlot,
    lines: &[Line],
) -> Result<(), MetricsError> {
    render_png(path.as_ref(), spec.size, |root| {
        draw_lines(root, spec, lines, 26)
    })
}

/// Plot named series of `(x, y)` points (colors from [`PALETTE`], legend upper
/// right, axes fitted to the data). The y axis is labelled with the title.
pub fn line_plot<S: AsRef<str>>(
    path: impl AsRef<Path>,
    title: &str,
    x_label: &str,
    series: &[(S, Vec<(f64, f64)>)],
) -> Result<(), MetricsError> {
    let lines: Vec<Line> = series
        .iter()
        .enumerate()
        .map(|(i, (name, pts))| Line {
            name: name.as_ref().to_string(),
            points: pts.clone(),
            color: PALETTE[i % PALETTE.len()],
            width: 2,
        })
        .collect();
    line_plot_with(path, &LinePlot::new(title, x_label, title), &lines)
}

/// A parsed results.csv: column names and rows (NaN for empty/non-numeric cells).
#[derive(Clone, Debug, PartialEq)]
pub struct ResultsTable {
    /// Header cells, trimmed; the first is `epoch`.
    pub columns: Vec<String>,
    /// One row per epoch, as many cells as `columns`.
    pub rows: Vec<Vec<f64>>,
}

/// Parse a results.csv (`text`, named `path` in errors): a header row whose first column
/// is `epoch`, then one row per epoch. Cells are trimmed (ultralytics pads them with spaces).
pub fn parse_results_csv(path: &Path, text: &str) -> Result<ResultsTable, MetricsError> {
    let invalid = |msg: String| MetricsError::Invalid {
        path: path.to_path_buf(),
        msg,
    };
    let mut lines = text.lines().filter(|l| !l.trim().is_empty());
    let header = lines
        .next()
        .ok_or_else(|| invalid("empty results.csv (no header row)".into()))?;
    let columns: Vec<String> = header.split(',').map(|c| c.trim().to_string()).collect();
    if columns.first().map(String::as_str) != Some("epoch") {
        return Err(invalid(format!(
            "results.csv header must start with `epoch`, got `{}`",
            columns.first().map(String::as_str).unwrap_or("")
        )));
    }
    let mut rows = Vec::new();
    for (n, line) in lines.enumerate() {
        let cells: Vec<&str> = line.split(',').collect();
        if cells.len() != columns.len() {
            return Err(invalid(format!(
                "results.csv row {} has {} cells, header has {}",
                n + 2,
                cells.len(),
                columns.len()
            )));
        }
        rows.push(
            cells
                .iter()
                .map(|c| c.trim().parse::<f64>().unwrap_or(f64::NAN))
                .collect(),
        );
    }
    Ok(ResultsTable { columns, rows })
}

/// scipy's `gaussian_filter1d(y, sigma)` (truncate 4, mode 'reflect'), the
/// smoothing ultralytics draws over each results.png panel.
pub fn gaussian_smooth(y: &[f64], sigma: f64) -> Vec<f64> {
    let n = y.len() as isize;
    if n == 0 || sigma <= 0.0 {
        return y.to_vec();
    }
    let radius = (4.0 * sigma + 0.5) as isize;
    let weights: Vec<f64> = (-radius..=radius)
        .map(|x| (-0.5 * (x as f64 / sigma).powi(2)).exp())
        .collect();
    let total: f64 = weights.iter().sum();
    // 'reflect' repeats the edge sample: (d c b a | a b c d | d c b a), period 2n.
    let reflect = |i: isize| -> usize {
        let m = i.rem_euclid(2 * n);
        (if m < n { m } else { 2 * n - 1 - m }) as usize
    };
    (0..n)
        .map(|i| {
            (-radius..=radius)
                .zip(&weights)
                .map(|(k, w)| w * y[reflect(i + k)])
                .sum::<f64>()
                / total
        })
        .collect()
}

/// One results.png panel: values as line and dots, smoothed values dashed.
fn draw_panel(
    area: &DrawingArea<BitMapBackend<'_>, Shift>,
    name: &str,
    points: &[(f64, f64)],
    smooth: &[(f64, f64)],
) -> Drawn {
    let e = |e: DrawingAreaErrorKind<_>| e.to_string();
    let xr = fit_range(points.iter().map(|p| p.0));
    let yr = fit_range(points.iter().map(|p| p.1));
    let mut chart = ChartBuilder::on(area)
        .caption(name, (FONT, 18))
        .margin(8)
        .x_label_area_size(30)
        .y_label_area_size(55)
        .build_cartesian_2d(xr.0..xr.1, yr.0..yr.1)
        .map_err(e)?;
    chart
        .configure_mesh()
        .label_style((FONT, 12))
        .light_line_style(RGBColor(240, 240, 240))
        .bold_line_style(RGBColor(215, 215, 215))
        .x_labels(5)
        .y_labels(5)
        .draw()
        .map_err(e)?;
    for run in finite_runs(points) {
        chart
            .draw_series(LineSeries::new(run.clone(), PALETTE[0].stroke_width(2)))
            .map_err(e)?;
        chart
            .draw_series(
                run.into_iter()
                    .map(|p| Circle::new(p, 3, PALETTE[0].filled())),
            )
            .map_err(e)?;
    }
    chart
        .draw_series(DashedLineSeries::new(
            smooth.iter().copied(),
            4,
            4,
            PALETTE[1].stroke_width(2),
        ))
        .map_err(e)?;
    Ok(())
}

/// Plot every column of a results.csv against `epoch`, one small panel each
/// (5 per row), with the values as dots and line and a smoothed dotted line.
pub fn results_grid(
    csv_path: impl AsRef<Path>,
    png_path: impl AsRef<Path>,
) -> Result<(), MetricsError> {
    let csv_path = csv_path.as_ref();
    let text = read_input_string(csv_path, MAX_RESULTS_CSV_BYTES)?;
    let table = parse_results_csv(csv_path, &text)?;
    let panels = table.columns.len() - 1;
    if panels == 0 {
        return Err(MetricsError::Invalid {
            path: csv_path.to_path_buf(),
            msg: "no metric columns besides epoch".into(),
        });
    }
    let ncols = panels.min(5);
    let nrows = panels.div_ceil(ncols);
    let (pw, ph) = (400u32, 320u32);
    render_png(
        png_path.as_ref(),
        (pw * ncols as u32, ph * nrows as u32),
        |root| {
            let areas = root.split_evenly((nrows, ncols));
            let x: Vec<f64> = table.rows.iter().map(|r| r[0]).collect();
            for (i, name) in table.columns.iter().enumerate().skip(1) {
                let area = &areas[i - 1];
                let y: Vec<f64> = table.rows.iter().map(|r| r[i]).collect();
                let points: Vec<(f64, f64)> = x.iter().copied().zip(y.iter().copied()).collect();
                let finite: Vec<(f64, f64)> = points
                    .iter()
                    .copied()
                    .filter(|p| p.0.is_finite() && p.1.is_finite())
                    .collect();
                let smooth_y =
                    gaussian_smooth(&finite.iter().map(|p| p.1).collect::<Vec<_>>(), 3.0);
                let smooth: Vec<(f64, f64)> = finite.iter().map(|p| p.0).zip(smooth_y).collect();
                draw_panel(area, name, &points, &smooth)?;
            }
            Ok(())
        },
    )
}

/// Blues colormap (white to dark blue) for `v` in [0, 1].
fn blues(v: f64) -> RGBColor {
    let v = v.clamp(0.0, 1.0);
    let lerp = |a: f64, b: f64| (a + (b - a) * v).round() as u8;
    RGBColor(lerp(247.0, 8.0), lerp(251.0, 48.0), lerp(255.0, 107.0))
}

/// Confusion matrix heat map, normalized per true class (column) like
/// ultralytics' `confusion_matrix_normalized.png`; `labels` are the class names
/// and "background" last.
pub fn confusion_matrix_plot(
    path: impl AsRef<Path>,
    title: &str,
    values: &[Vec<f64>],
    labels: &[String],
) -> Result<(), MetricsError> {
    let path = path.as_ref();
    let n = values.len();
    if n == 0 || labels.len() != n || values.iter().any(|r| r.len() != n) {
        return Err(MetricsError::Invalid {
            path: path.to_path_buf(),
            msg: "confusion matrix must be square with one label per row".into(),
        });
    }
    let cell = (640 / n as u32).clamp(24, 140);
    let grid = cell * n as u32;
    // Wide enough for the title even with few classes; grid centred, with room
    // on the left for the class names.
    let width = (170 + grid + 40).max(760);
    let left = ((width - grid) / 2).max(170);
    let top = 70u32;
    let bottom = 150u32;
    let size = (width, top + grid + bottom);
    render_png(path, size, |root| {
        let e = |e: DrawingAreaErrorKind<_>| e.to_string();
        let title_style =
            TextStyle::from((FONT, 24).into_font()).pos(Pos::new(HPos::Center, VPos::Top));
        root.draw_text(title, &title_style, (size.0 as i32 / 2, 18))
            .map_err(e)?;
        let font_size = (cell as f64 * 0.28).clamp(9.0, 22.0);
        let centered = Pos::new(HPos::Center, VPos::Center);
        for (p, row) in values.iter().enumerate() {
            for (t, &v) in row.iter().enumerate() {
                let x0 = (left + t as u32 * cell) as i32;
                let y0 = (top + p as u32 * cell) as i32;
                root.draw(&Rectangle::new(
                    [(x0, y0), (x0 + cell as i32, y0 + cell as i32)],
                    blues(v).filled(),
                ))
                .map_err(e)?;
                if v >= 0.005 {
                    let color = if v > 0.5 { WHITE } else { BLACK };
                    let style = TextStyle::from((FONT, font_size).into_font())
                        .color(&color)
                        .pos(centered);
                    root.draw_text(
                        &format!("{v:.2}"),
                        &style,
                        (x0 + cell as i32 / 2, y0 + cell as i32 / 2),
                    )
                    .map_err(e)?;
                }
            }
        }
        root.draw(&Rectangle::new(
            [
                (left as i32, top as i32),
                ((left + grid) as i32, (top + grid) as i32),
            ],
            BLACK.stroke_width(1),
        ))
        .map_err(e)?;
        let tick = TextStyle::from((FONT, 15).into_font());
        for (i, label) in labels.iter().enumerate() {
            let c = (i as u32 * cell + cell / 2) as i32;
            // Predicted class down the left side.
            root.draw_text(
                label,
                &tick.pos(Pos::new(HPos::Right, VPos::Center)),
                (left as i32 - 8, top as i32 + c),
            )
            .map_err(e)?;
            // True class along the bottom, rotated so long names fit.
            root.draw_text(
                label,
                &tick
                    .transform(FontTransform::Rotate90)
                    .pos(Pos::new(HPos::Left, VPos::Center)),
                (left as i32 + c, (top + grid) as i32 + 8),
            )
            .map_err(e)?;
        }
        let axis = TextStyle::from((FONT, 18).into_font());
        root.draw_text(
            "True",
            &axis.pos(Pos::new(HPos::Center, VPos::Bottom)),
            ((left + grid / 2) as i32, size.1 as i32 - 10),
        )
        .map_err(e)?;
        root.draw_text(
            "Predicted",
            &axis
                .transform(FontTransform::Rotate270)
                .pos(Pos::new(HPos::Center, VPos::Top)),
            (12, (top + grid / 2) as i32),
        )
        .map_err(e)?;
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> std::path::PathBuf {
        let d = std::env::temp_dir().join(format!("citrus-plots-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d.join(name)
    }

    /// Count pixels that are neither white nor the light grid grey: text and lines.
    fn dark_pixels(path: &Path) -> usize {
        let img = image::open(path).unwrap().to_rgb8();
        img.pixels()
            .filter(|p| p.0.iter().all(|&c| c < 100))
            .count()
    }

    #[test]
    fn line_plot_writes_png_with_text() {
        let p = tmp("line.png");
        let a: Vec<(f64, f64)> = (0..50)
            .map(|i| (i as f64, (i as f64 / 10.0).sin()))
            .collect();
        line_plot(&p, "sine", "x", &[("sin", a)]).unwrap();
        let img = image::open(&p).unwrap();
        assert_eq!((img.width(), img.height()), (900, 675));
        // Axis labels, ticks and the title are black text: many dark pixels.
        assert!(dark_pixels(&p) > 500, "{}", dark_pixels(&p));
    }

    #[test]
    fn results_csv_parsing_and_grid() {
        let csv = "epoch, train/box_loss, metrics/mAP50(B)\n1, 2.0, 0.1\n2, 1.5,\n3, 1.2, 0.3\n";
        let t = parse_results_csv(Path::new("results.csv"), csv).unwrap();
        assert_eq!(
            t.columns,
            vec!["epoch", "train/box_loss", "metrics/mAP50(B)"]
        );
        assert_eq!(t.rows.len(), 3);
        assert!(t.rows[1][2].is_nan());
        let e = parse_results_csv(Path::new("r.csv"), "loss,epoch\n1,2\n").unwrap_err();
        assert!(
            e.to_string().starts_with("r.csv: results.csv header"),
            "{e}"
        );
        let e = parse_results_csv(Path::new("r.csv"), "epoch,a\n1,2,3\n").unwrap_err();
        assert!(e.to_string().contains("row 2 has 3 cells"), "{e}");
        let c = tmp("results.csv");
        std::fs::write(&c, csv).unwrap();
        let p = tmp("results.png");
        results_grid(&c, &p).unwrap();
        let img = image::open(&p).unwrap();
        assert_eq!((img.width(), img.height()), (800, 320));
    }

    #[test]
    fn results_grid_errors_name_the_csv() {
        let c = tmp("epoch_only.csv");
        std::fs::write(&c, "epoch\n1\n").unwrap();
        let e = results_grid(&c, tmp("x.png")).unwrap_err().to_string();
        assert!(
            e.ends_with("epoch_only.csv: no metric columns besides epoch"),
            "{e}"
        );
        let e = results_grid(tmp("missing.csv"), tmp("x.png"))
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("cannot read ") && e.contains("missing.csv"),
            "{e}"
        );
    }

    #[test]
    fn gaussian_matches_scipy() {
        // scipy.ndimage.gaussian_filter1d([0,0,0,1,0,0,0], 1) (truncate 4, reflect).
        let s = gaussian_smooth(&[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0], 1.0);
        let expect = [
            0.004565692244646007,
            0.05399112742070441,
            0.24197144565660073,
            0.39894346935609776,
            0.24197144565660073,
            0.05399112742070441,
            0.004565692244646007,
        ];
        for (a, b) in s.iter().zip(expect) {
            assert!((a - b).abs() < 1e-12, "{s:?}");
        }
        // Shorter than the kernel (radius 12): reflection wraps several times.
        let s = gaussian_smooth(&[1.0, 5.0, 2.0], 3.0);
        let expect = [2.6630595772285512, 2.666696338403487, 2.670244084367962];
        for (a, b) in s.iter().zip(expect) {
            assert!((a - b).abs() < 1e-12, "{s:?}");
        }
        // Constant stays constant with reflection, even when shorter than the kernel.
        assert!(
            gaussian_smooth(&[2.0; 3], 3.0)
                .iter()
                .all(|v| (v - 2.0).abs() < 1e-12)
        );
    }

    #[test]
    fn confusion_plot_checks_shape() {
        let p = tmp("cm.png");
        let v = vec![vec![0.9, 0.1], vec![0.1, 0.0]];
        let labels = vec!["orange".to_string(), "background".to_string()];
        confusion_matrix_plot(&p, "Confusion Matrix", &v, &labels).unwrap();
        assert!(dark_pixels(&p) > 200);
        let e = confusion_matrix_plot(&p, "x", &v, &labels[..1]).unwrap_err();
        assert!(
            e.to_string()
                .contains("cm.png: confusion matrix must be square"),
            "{e}"
        );
    }
}
