//! `fewshot --config RUN.toml --data PHOTOS [--out benches/citrus/NAME]`: leave-one-photo-out
//! fine-tuning on a handful of real photos (`citrus_train::fewshot`). For each photo, the run
//! is trained on tiles of the other photos and evaluated on the held-out photo whole (tiled,
//! merged); the held-out detections are pooled into one evaluation. Writes
//! `<out>.json` and `<out>.md`; the folds live under `--work` and resume when interrupted.
//!
//! Exit codes: 0 done, 1 a runtime error, 2 a usage error (a flag or config value refused).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use citrus_core::cli;
use citrus_data::DataConfig;
use citrus_data::tile_cut::TileCut;
use citrus_model::alloc::CachingAlloc;
use citrus_train::config::{RunConfig, RunConfigError, set_flags};
use citrus_train::fewshot::{FewShot, Mix};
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
    /// Tile sides the training photos are cut at (photo pixels), comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "1344,2016,3024")]
    sides: Vec<u32>,
    /// Overlap of the training tiles.
    #[arg(long, default_value_t = 0.5)]
    overlap: f32,
    /// Keep a box cut by a tile border when this fraction of it is inside.
    #[arg(long, default_value_t = 0.4)]
    min_visible: f32,
    /// Also train on tiles without fruit.
    #[arg(long)]
    keep_empty: bool,
    /// Hold out only these photos (indices, comma-separated; default all).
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
    /// count. Use a new `--work` per mix: a fold's tiles folder, once written, is reused as it is.
    #[arg(long, value_name = "DATA.yaml")]
    mix: Vec<PathBuf>,
    /// Split of every `--mix`.
    #[arg(long, default_value = "train")]
    mix_split: String,
    /// How many images of each `--mix`, spread evenly over its split (0: all): one count for
    /// every source, or one per `--mix`, comma-separated, in their order.
    #[arg(long, value_delimiter = ',', default_value = "300")]
    mix_images: Vec<usize>,
    /// With `--mix`: each tile listed this many times.
    #[arg(long, default_value_t = 2)]
    tile_repeat: usize,
    /// Held-out photos detected at this many tile scales (the config's tile, half of it, ...)
    /// instead of the config's `[train.tiling] scales`: finished folds are only re-evaluated.
    #[arg(long)]
    tile_scales: Option<u32>,
    /// Also detect every held-out tile mirrored left-right (test-time augmentation): finished
    /// folds are only re-evaluated.
    #[arg(long)]
    augment: bool,
}

fn run(a: Args) -> anyhow::Result<()> {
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
    let cut = TileCut {
        sides: a.sides.clone(),
        overlap: a.overlap,
        out_size: run.train.imgsz as u32,
        min_visible: a.min_visible,
        keep_empty: a.keep_empty,
    };
    cut.validate()
        .map_err(|e| cli::usage(format!("--sides/--overlap/--min-visible: {e}")))?;
    let counts = match a.mix_images.len() {
        1 => vec![a.mix_images[0]; a.mix.len()],
        n if n == a.mix.len() => a.mix_images.clone(),
        n => {
            return Err(cli::usage(format!(
                "--mix-images has {n} counts for {} --mix sources: give one for all, or one each",
                a.mix.len()
            )));
        }
    };
    let mut sources = Vec::new();
    for (y, &count) in a.mix.iter().zip(&counts) {
        let (ds, check) = DataConfig::from_yaml(y)?.split(&a.mix_split)?;
        eprintln!("mix: {check}");
        sources.push(Mix::evenly(&ds, count, a.tile_repeat));
    }
    let mix = Mix::join(sources);
    let fs = FewShot {
        run,
        photos,
        cut,
        work: a.work.clone(),
        only: a.only.clone(),
        device: a.device.clone(),
        mix,
        augment: a.augment,
    };
    if let Some(dest) = &a.release {
        let last = fs.train_all()?;
        std::fs::copy(&last, dest)
            .with_context(|| format!("copying {} to {}", last.display(), dest.display()))?;
        println!(
            "release weights: {} (from {})",
            dest.display(),
            last.display()
        );
        return Ok(());
    }
    let report = fs.run().map_err(|e| {
        if e.chain().any(|c| c.is::<RunConfigError>()) {
            cli::usage(cli::format_error(&e))
        } else {
            e
        }
    })?;
    if let Some(dir) = a.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let json = a.out.with_extension("json");
    let md = a.out.with_extension("md");
    // Each source with the number of its images actually listed (a split smaller than the
    // count gives all it has).
    let mixed: Vec<(&PathBuf, usize)> = match &fs.mix {
        None => Vec::new(),
        Some(m) => a.mix.iter().zip(m.per_source.iter().copied()).collect(),
    };
    let doc = serde_json::json!({
        "config": a.config.display().to_string(),
        "set": a.sets,
        "data": yaml.display().to_string(),
        "sides": a.sides, "overlap": a.overlap, "min_visible": a.min_visible,
        "keep_empty": a.keep_empty,
        "mix": mixed.iter().map(|(y, n)| serde_json::json!({
            "data": y.display().to_string(), "split": a.mix_split, "images": n,
        })).collect::<Vec<_>>(),
        "tile_repeat": fs.mix.as_ref().map(|m| m.tile_repeat),
        "report": report,
    });
    std::fs::write(&json, serde_json::to_string_pretty(&doc)? + "\n")
        .with_context(|| format!("writing {}", json.display()))?;
    let mut recipe = String::new();
    if !a.sets.is_empty() {
        recipe += &format!(" with `{}`", set_flags(&a.sets));
    }
    if let Some(m) = &fs.mix {
        let sources: Vec<String> = mixed
            .iter()
            .map(|(y, n)| format!("{n} images of `{}`", y.display()))
            .collect();
        recipe += &format!(
            ", trained beside {} ({} split; each tile listed {}x)",
            sources.join(" and "),
            a.mix_split,
            m.tile_repeat
        );
    }
    let text = format!(
        "Leave-one-photo-out on `{}` ({} photos), run config `{}`{}; held-out photos detected in \
         tiles of {} px at {} scale(s) (overlap {}, full pass {}{}), merged.\n\n{}",
        yaml.display(),
        fs.photos.len(),
        a.config.display(),
        recipe,
        report.tiling.tile,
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
    std::fs::write(&md, &text).with_context(|| format!("writing {}", md.display()))?;
    print!("{text}");
    println!(
        "\n{:.0} s; written {} and {}",
        report.seconds,
        json.display(),
        md.display()
    );
    Ok(())
}

fn main() -> ExitCode {
    cli::run(|| run(Args::parse()))
}
