//! `fewshot --config RUN.toml --data PHOTOS [--out benches/citrus/NAME]`: few-shot
//! fine-tuning on a handful of real photos (`citrus_train::fewshot`), measured on photos it
//! never trained on. By default leave-one-photo-out: for each photo, the run is trained on
//! tiles of the other photos and evaluated on the held-out photo whole (tiled, merged). With
//! `--shots K[,K2,...] --repeats R --seed S`: for each K, R seeded draws of K photos, each
//! trained on its K and evaluated on all the others: the learning curve. The held-out
//! detections are pooled into one evaluation. Writes `<out>.json` and `<out>.md` (K-shot also
//! `<out>.png`, the curve); the runs live under `--work` and resume when interrupted.
//!
//!     fewshot --config configs/citrus/kshot.toml --data DIR --shots 3 --repeats 1 --seed 0 --out OUT
//!
//! The cut and the mixed-in sources come from the config's `[fewshot]` table; the flags of the
//! same names replace them.
//!
//! Exit codes: 0 done, 1 a runtime error, 2 a usage error (a flag or config value refused).

// The flags' doc comments are clap's help text, where `[train]` and `<table>` read as
// written; rustdoc would take them for links and HTML.
#![allow(rustdoc::broken_intra_doc_links, rustdoc::invalid_html_tags)]

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use citrus_core::cli;
use citrus_data::DataConfig;
use citrus_data::tile_cut::TileCut;
use citrus_model::alloc::CachingAlloc;
use citrus_train::config::{RunConfig, set_flags};
use citrus_train::fewshot::{FewShot, FewShotConfig, FewShotReport, Mix, MixSource, Shots, Unit};
use clap::Parser;

// As `train`: reuse the step's large blocks instead of faulting them in again.
#[global_allocator]
static ALLOC: CachingAlloc = CachingAlloc::new(4 << 30);

#[derive(Parser)]
#[command(about = "Leave-one-photo-out few-shot fine-tuning and evaluation")]
struct Args {
    /// Run config of every fold ([train] pretrained: where fine-tuning starts; [train.tiling]:
    /// how a held-out photo is cut).
    #[arg(long)]
    config: PathBuf,
    /// Override a field of the config, `KEY=VALUE` (e.g. `--set train.epochs=6`); repeatable.
    /// A finished fold is not retrained: use a new `--work` for a changed run.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    sets: Vec<String>,
    /// The photos: a data.yaml, or a folder with one.
    #[arg(long)]
    data: PathBuf,
    /// Split of the data.yaml holding the photos.
    #[arg(long, default_value = "test")]
    split: String,
    /// What one photo is: `image` (each image), or `parent`: images named `<photo>_<N>` are
    /// crops of one photo (as applebbch81's), drawn, trained and held out together.
    #[arg(long, default_value = "image", value_parser = parse_unit)]
    unit: Unit,
    /// K-shot: train on K photos and evaluate on all the others, for each K listed
    /// (comma-separated), instead of leave-one-out.
    #[arg(long, value_delimiter = ',', conflicts_with = "only")]
    shots: Vec<usize>,
    /// With `--shots`: draws of K photos per K.
    #[arg(long, default_value_t = 1, requires = "shots")]
    repeats: usize,
    /// With `--shots`: seed of the draws (the same seed, K and draw pick the same photos).
    #[arg(long, default_value_t = 0, requires = "shots")]
    seed: u64,
    /// Tile sides the training photos are cut at (photo pixels), comma-separated (default:
    /// the config's `[fewshot] sides`, else 1344,2016,3024).
    #[arg(long, value_delimiter = ',')]
    sides: Vec<u32>,
    /// Overlap of the training tiles (default: `[fewshot] overlap`, else 0.5).
    #[arg(long)]
    overlap: Option<f32>,
    /// Keep a box cut by a tile border when this fraction of it is inside (default:
    /// `[fewshot] min_visible`, else 0.4).
    #[arg(long)]
    min_visible: Option<f32>,
    /// Also train on tiles without fruit.
    #[arg(long)]
    keep_empty: bool,
    /// Leave-one-out: hold out only these photos (indices, comma-separated; default all).
    #[arg(long, value_delimiter = ',')]
    only: Vec<usize>,
    /// Folder of the folds' tiles and runs.
    #[arg(long, default_value = "runs/fewshot")]
    work: PathBuf,
    /// Results are written to OUT.json and OUT.md.
    #[arg(long, default_value = "runs/fewshot/loo")]
    out: PathBuf,
    /// Backend: flex (default, CPU), or wgpu / cuda / ndarray when built with that feature.
    #[arg(long)]
    device: Option<String>,
    /// Instead of the protocol: train the same run on tiles of every photo (the release
    /// weights; the protocol's pooled figure is their estimate) and copy its last weights here.
    #[arg(long, value_name = "W.safetensors")]
    release: Option<PathBuf>,
    /// Also train every fold on images of this data.yaml (its `--mix-split`), the source domain
    /// the pretrained model learnt, so the few tiles do not make it forget. Repeatable: several
    /// sources (e.g. real apples and the synthetic orchard), each with its own `--mix-images`
    /// count; given, they replace the config's `[[fewshot.mix]]`. Use a new `--work` per mix:
    /// a fold's tiles folder, once written, is reused as it is.
    #[arg(long, value_name = "DATA.yaml")]
    mix: Vec<PathBuf>,
    /// Split of every `--mix`.
    #[arg(long, default_value = "train")]
    mix_split: String,
    /// How many images of each `--mix`, spread evenly over its split (0: all): one count for
    /// every source, or one per `--mix`, comma-separated, in their order.
    #[arg(long, value_delimiter = ',', default_value = "300")]
    mix_images: Vec<usize>,
    /// With a mix: each tile listed this many times (default: `[fewshot] tile_repeat`, else 2).
    #[arg(long)]
    tile_repeat: Option<usize>,
    /// Held-out photos detected at this many tile scales (the config's tile, half of it, ...)
    /// instead of the config's `[train.tiling] scales`: finished folds are only re-evaluated.
    #[arg(long)]
    tile_scales: Option<u32>,
    /// Also detect every held-out tile mirrored left-right (test-time augmentation): finished
    /// folds are only re-evaluated.
    #[arg(long)]
    augment: bool,
}

/// The study the flags describe: the run config with its overrides, the photos of the
/// split, the tile cut and the mixed-in sources (the config's `[fewshot]`, each field replaced
/// by its flag when given). Returns it with the data.yaml read and the sources as used.
fn study(a: &Args) -> anyhow::Result<(FewShot, PathBuf, Vec<UsedSource>)> {
    let mut run = RunConfig::from_file_with(&a.config, &a.sets)
        .map_err(|e| cli::usage(cli::format_error(&e.into())))?;
    if let (Some(n), Some(t)) = (a.tile_scales, run.train.tiling.as_mut()) {
        t.scales = n;
        t.validate()
            .map_err(|e| cli::usage(format!("--tile-scales: {e}")))?;
    }
    let yaml = if a.data.is_dir() {
        a.data.join("data.yaml")
    } else {
        a.data.clone()
    };
    let (photos, check) = DataConfig::from_yaml(&yaml)?.split(&a.split)?;
    eprintln!("{check}");
    let recipe = run.fewshot.clone().unwrap_or_default();
    let cut = TileCut {
        sides: if a.sides.is_empty() {
            recipe.sides.clone()
        } else {
            a.sides.clone()
        },
        overlap: a.overlap.unwrap_or(recipe.overlap),
        out_size: run.train.imgsz as u32,
        min_visible: a.min_visible.unwrap_or(recipe.min_visible),
        keep_empty: a.keep_empty || recipe.keep_empty,
    };
    cut.validate()
        .map_err(|e| cli::usage(format!("--sides/--overlap/--min-visible: {e}")))?;
    let tile_repeat = a.tile_repeat.unwrap_or(recipe.tile_repeat);
    let (mix, used) = mix_sources(a, &recipe, tile_repeat)?;
    let shots = (!a.shots.is_empty()).then(|| Shots {
        ks: a.shots.clone(),
        repeats: a.repeats,
        seed: a.seed,
    });
    let fs = FewShot {
        run,
        photos,
        cut,
        work: a.work.clone(),
        only: a.only.clone(),
        shots,
        device: a.device.clone(),
        mix,
        augment: a.augment,
        unit: a.unit,
    };
    // K outside 1..photos and the like are the user's flags: exit 2 before any work.
    fs.splits()
        .map_err(|e| cli::usage(cli::format_error(&e.into())))?;
    Ok((fs, yaml, used))
}

fn parse_unit(s: &str) -> Result<Unit, String> {
    match s {
        "image" => Ok(Unit::Image),
        "parent" => Ok(Unit::Parent),
        _ => Err(format!("`{s}`: one of image, parent")),
    }
}

/// A mixed-in source as the study used it.
struct UsedSource {
    data: PathBuf,
    split: String,
    /// Images listed (0 when it was optional and absent).
    images: usize,
    /// Absent and optional: trained without.
    skipped: bool,
}

/// The sources trained beside the tiles: the `--mix` flags when given, else the config's
/// `[[fewshot.mix]]`; an optional source that is absent is skipped with a note.
fn mix_sources(
    a: &Args,
    recipe: &FewShotConfig,
    tile_repeat: usize,
) -> anyhow::Result<(Option<Mix>, Vec<UsedSource>)> {
    let wanted: Vec<MixSource> = if a.mix.is_empty() {
        recipe.mix.clone()
    } else {
        let counts = match a.mix_images.len() {
            1 => vec![a.mix_images[0]; a.mix.len()],
            n if n == a.mix.len() => a.mix_images.clone(),
            n => {
                return Err(cli::usage(format!(
                    "--mix-images has {n} counts for {} --mix sources: give one for all, or \
                     one each",
                    a.mix.len()
                )));
            }
        };
        a.mix
            .iter()
            .zip(counts)
            .map(|(data, images)| MixSource {
                data: data.clone(),
                split: a.mix_split.clone(),
                images,
                optional: false,
            })
            .collect()
    };
    let (mut sources, mut used) = (Vec::new(), Vec::new());
    for m in &wanted {
        if m.optional && !m.data.exists() {
            eprintln!(
                "mix: {} is absent; training without it (optional in [[fewshot.mix]])",
                m.data.display()
            );
            used.push(UsedSource {
                data: m.data.clone(),
                split: m.split.clone(),
                images: 0,
                skipped: true,
            });
            continue;
        }
        let (ds, check) = DataConfig::from_yaml(&m.data)?.split(&m.split)?;
        eprintln!("mix: {check}");
        let mix = Mix::evenly(&ds, m.images, tile_repeat);
        used.push(UsedSource {
            data: m.data.clone(),
            split: m.split.clone(),
            images: mix.samples.len(),
            skipped: false,
        });
        sources.push(mix);
    }
    Ok((Mix::join(sources), used))
}

fn run(a: Args) -> anyhow::Result<()> {
    let (fs, yaml, used) = study(&a)?;
    if let Some(dest) = &a.release {
        let last = fs.train_all()?;
        let bytes = citrus_core::fs::read_input(&last, citrus_model::weights::MAX_WEIGHTS_BYTES)?;
        citrus_core::fs::write_atomic(dest, &bytes)?;
        println!(
            "release weights: {} (from {})",
            dest.display(),
            last.display()
        );
        return Ok(());
    }
    let report = fs.run().map_err(|e| match e.run_config() {
        Some(_) => cli::usage(cli::format_error(&e.into())),
        None => anyhow::Error::from(e),
    })?;
    write_study_report(&a, &fs, &yaml, &used, &report)
}

/// `OUT.json` (flags, sources and the report) and `OUT.md` (the recipe in a sentence and
/// the report's table), the latter also printed.
fn write_study_report(
    a: &Args,
    fs: &FewShot,
    yaml: &Path,
    used: &[UsedSource],
    report: &FewShotReport,
) -> anyhow::Result<()> {
    if let Some(dir) = a.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let json = a.out.with_extension("json");
    let md = a.out.with_extension("md");
    // Each source with the number of its images actually listed (a split smaller than the
    // count gives all it has).
    let doc = serde_json::json!({
        "config": a.config.display().to_string(),
        "set": a.sets,
        "data": yaml.display().to_string(),
        "unit": match fs.unit { Unit::Image => "image", Unit::Parent => "parent" },
        "shots": fs.shots.as_ref().map(|s| &s.ks),
        "repeats": fs.shots.as_ref().map(|s| s.repeats),
        "seed": fs.shots.as_ref().map(|s| s.seed),
        "sides": fs.cut.sides, "overlap": fs.cut.overlap, "min_visible": fs.cut.min_visible,
        "keep_empty": fs.cut.keep_empty,
        "mix": used.iter().map(|u| serde_json::json!({
            "data": u.data.display().to_string(), "split": u.split, "images": u.images,
            "skipped": u.skipped,
        })).collect::<Vec<_>>(),
        "tile_repeat": fs.mix.as_ref().map(|m| m.tile_repeat),
        "report": report,
    });
    citrus_core::fs::write_atomic(
        &json,
        (serde_json::to_string_pretty(&doc)? + "\n").as_bytes(),
    )?;
    let recipe = recipe_text(a, fs, used);
    let protocol = match &fs.shots {
        None => "Leave-one-photo-out".to_string(),
        Some(s) => format!(
            "K-shot (K = {}; {} seeded draw(s) per K, seed {}; each draw scored on every photo \
             it did not train on)",
            s.ks.iter()
                .map(|k| k.to_string())
                .collect::<Vec<_>>()
                .join(", "),
            s.repeats,
            s.seed
        ),
    };
    // With fruit_px each run has its own sides and tile (in OUT.json's folds).
    let (sides, tile) = match fs.run.fewshot.as_ref().and_then(|f| f.fruit_px) {
        Some(px) => (
            format!("sized per run so its photos' median fruit is {px} px at the model input"),
            "of the run's side".to_string(),
        ),
        None => (
            format!("of {:?} px", fs.cut.sides),
            format!("of {} px", report.tiling.tile),
        ),
    };
    let photos = match fs.unit {
        Unit::Image => format!("{} photos", fs.photos.len()),
        Unit::Parent => format!(
            "{} photos as {} crops, the crops of one photo drawn and held out together",
            fs.units().len(),
            fs.photos.len()
        ),
    };
    let text = format!(
        "{protocol} on `{}` ({photos}), run config `{}`{}; training tiles {sides}; held-out \
         photos detected in tiles {tile} at {} scale(s) (overlap {}, full pass {}{}), \
         merged.\n\n{}",
        yaml.display(),
        a.config.display(),
        recipe,
        report.tiling.scales,
        report.tiling.overlap,
        report.tiling.full_pass,
        if a.augment {
            ", each tile also mirrored"
        } else {
            ""
        },
        report.markdown()
    );
    citrus_core::fs::write_atomic(&md, text.as_bytes())?;
    if fs.shots.is_some() {
        let png = a.out.with_extension("png");
        plot_curve(&png, report)?;
        eprintln!("learning curve: {}", png.display());
    }
    print!("{text}");
    println!(
        "\n{:.0} s; written {} and {}",
        report.seconds,
        json.display(),
        md.display()
    );
    Ok(())
}

/// The run config's overrides and the mixed-in sources, as the report's sentence names them.
fn recipe_text(a: &Args, fs: &FewShot, used: &[UsedSource]) -> String {
    let mut recipe = String::new();
    if !a.sets.is_empty() {
        recipe += &format!(" with `{}`", set_flags(&a.sets));
    }
    if let Some(m) = &fs.mix {
        let sources: Vec<String> = used
            .iter()
            .filter(|u| !u.skipped)
            .map(|u| {
                format!(
                    "{} images of `{}` ({})",
                    u.images,
                    u.data.display(),
                    u.split
                )
            })
            .collect();
        recipe += &format!(
            ", trained beside {} (each tile listed {}x)",
            sources.join(" and "),
            m.tile_repeat
        );
        if fs.run.fewshot.as_ref().is_some_and(|f| f.match_convention) {
            recipe += ", the mix's boxes scaled per run to the labelled photos' convention \
                       (`mix boxes x`)";
        }
    }
    for u in used.iter().filter(|u| u.skipped) {
        recipe += &format!(
            " (optional source `{}` absent: not mixed in)",
            u.data.display()
        );
    }
    recipe
}

/// The learning curve as a PNG: mean mAP50, mAP50-95, P and R against K, with thin lines at
/// mAP50's mean +- std over the draws.
fn plot_curve(png: &Path, report: &FewShotReport) -> anyhow::Result<()> {
    use citrus_metrics::plots::{Legend, Line, LinePlot, PALETTE, line_plot_with};
    let pts = |f: &dyn Fn(&citrus_train::fewshot::CurvePoint) -> f64| -> Vec<(f64, f64)> {
        report
            .curve
            .iter()
            .map(|c| (c.shots as f64, f(c)))
            .collect()
    };
    let line = |name: &str, i: usize, width: u32, points| Line {
        name: name.into(),
        points,
        color: PALETTE[i % PALETTE.len()],
        width,
    };
    let lines = vec![
        line("mAP50", 0, 3, pts(&|c| c.map50.mean)),
        line("mAP50-95", 1, 3, pts(&|c| c.map50_95.mean)),
        line("precision", 2, 2, pts(&|c| c.precision.mean)),
        line("recall", 3, 2, pts(&|c| c.recall.mean)),
        line("", 0, 1, pts(&|c| c.map50.mean - c.map50.std)),
        line("", 0, 1, pts(&|c| c.map50.mean + c.map50.std)),
    ];
    let ks = report.curve.iter().map(|c| c.shots as f64);
    let (lo, hi) = ks.fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), k| {
        (l.min(k), h.max(k))
    });
    let spec = LinePlot {
        x_range: Some((lo - 0.5, hi + 0.5)),
        y_range: Some((0.0, 1.0)),
        legend: Legend::LowerRight,
        ..LinePlot::new(
            "Few-shot learning curve (held-out photos; thin: mAP50 +- std over draws)",
            "labelled photos trained on (K)",
            "figure on the held-out photos",
        )
    };
    line_plot_with(png, &spec, &lines)?;
    Ok(())
}

fn main() -> ExitCode {
    cli::run(|| run(Args::parse()))
}
