//! Dataset tool: check a dataset, convert between YOLO, COCO, VOC, labelme and CVAT, generate
//! the synthetic orchard.
//!
//! - `dataset check DATA_YAML [--split S] [--full-decode]`: exit 1 when samples were skipped.
//! - `dataset convert --from FORMAT --to FORMAT --input PATH --output DIR ...` (FORMAT:
//!   yolo|coco|voc|labelme|cvat): exit 1 when samples were skipped (the output holds the
//!   others), 2 when the output folder is inside the input. Checking labelme or CVAT files
//!   (pre-labels corrected in a tool) is `convert --from labelme|cvat --to yolo`.
//! - `dataset turn --data DIR --out OUT --photos PREFIX,...`: a copy with those photos turned
//!   90 degrees clockwise, labels untouched.
//! - `dataset synth --out DIR --images N --seed S [--val-fraction 0.2]`
//! - `dataset synth --generator v2 --out DIR [--panoramas N] [--crops N] [--size WxH]...
//!   [--crop-size 640] [--depth] [--boxes visible|whole] [--options FILE.json]`: the synthetic orchard v2 (whole-tree
//!   panoramas and crops, `names: {0: orange}`); v1 stays the default.
//! - `dataset synth --generator v2 --sequence row|row-and-back --frames N --seed S --out DIR [--size WxH]
//!   [--stop-every K] [--options FILE.json]`: a camera moving along one row (0.25 m a frame,
//!   or stop and go), frames in `images/`, depth in `depth/`, `poses.json`, MOT ground truth
//!   in `gt/gt.txt` and `gt/fruits.csv`, `README.txt` (`citrus_data::synth::v2::generate_sequence`).
//! - `dataset synth --generator v3 ...`: v2 with whole-fruit boxes, windfalls on the ground
//!   (never labelled), backlit views and lens glare (`SynthV2Options::v3`); the same flags.
//!
//! Exit codes (citrus_core::cli): 0 ok, 1 runtime error or failed check, 2 usage error.

use anyhow::{Context, Result, bail};
use citrus_core::cli;
use citrus_core::fs::{MAX_CONFIG_BYTES, read_input_string};
use citrus_data::convert::{ConvertOptions, Format, convert};
use citrus_data::dataset::{CacheMode, LoadOptions};
use citrus_data::synth::v2::{
    BoxExtent, MAX_SEQUENCE_FRAMES, SequenceOptions, SynthV2Options, generate as generate_v2,
    generate_sequence,
};
use citrus_data::synth::{SynthOptions, write_dataset};
use citrus_data::{DataConfig, DatasetError};
use clap::{Parser, Subcommand, ValueEnum};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

#[derive(Parser)]
#[command(about = "Check, convert and synthesise detection datasets")]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Check every sample of a dataset (all splits unless --split); exit 1 if any was skipped.
    Check(CheckArgs),
    /// Convert a dataset between formats; exit 1 if any sample was skipped.
    Convert(ConvertArgs),
    /// Copy a YOLO dataset folder with the named photos turned 90 degrees clockwise (labels
    /// untouched): for labels drawn on the turned photo of a file stored unturned.
    Turn(TurnArgs),
    /// Generate the synthetic orchard dataset.
    Synth(SynthArgs),
}

/// Flags of `check`.
#[derive(Debug, clap::Args)]
struct CheckArgs {
    data: PathBuf,
    #[arg(long)]
    split: Option<String>,
    /// Decode every image, not only headers and end markers.
    #[arg(long)]
    full_decode: bool,
    /// Do not read or write the label cache.
    #[arg(long)]
    no_cache: bool,
    /// Print at most this many issues per split (the summary always counts all).
    #[arg(long, default_value_t = 200)]
    max_issues: usize,
}

/// The formats as flag values (the library parses them with `FromStr` too).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum FormatArg {
    Yolo,
    Coco,
    Voc,
    Labelme,
    Cvat,
}

impl From<FormatArg> for Format {
    fn from(f: FormatArg) -> Self {
        match f {
            FormatArg::Yolo => Format::Yolo,
            FormatArg::Coco => Format::Coco,
            FormatArg::Voc => Format::Voc,
            FormatArg::Labelme => Format::Labelme,
            FormatArg::Cvat => Format::Cvat,
        }
    }
}

/// Flags of `convert`.
#[derive(Debug, clap::Args)]
struct ConvertArgs {
    #[arg(long, value_enum)]
    from: FormatArg,
    #[arg(long, value_enum)]
    to: FormatArg,
    /// yolo: data.yaml; coco: the JSON file; voc: folder with Annotations/ (and JPEGImages/);
    /// labelme: the folder of its JSON files; cvat: the XML file (or its folder, holding
    /// annotations.xml).
    #[arg(long)]
    input: PathBuf,
    /// Output folder (not the input's folder nor inside it).
    #[arg(long)]
    output: PathBuf,
    /// Split to read from a YOLO dataset (default: all), or name of the split written.
    #[arg(long)]
    split: Option<String>,
    /// Image folder for COCO (default: beside the JSON), VOC (default: INPUT/JPEGImages) or
    /// CVAT (default: images/ beside the XML, else the XML's folder).
    #[arg(long)]
    images: Option<PathBuf>,
    /// VOC, labelme and CVAT: class names in class-id order, comma-separated (default: the
    /// names found, sorted; CVAT: the labels of its <meta>). Boxes of any other name skip
    /// their image.
    #[arg(long, value_delimiter = ',', value_parser = class_name)]
    names: Option<Vec<String>>,
}

/// Flags of `turn`.
#[derive(Debug, clap::Args)]
struct TurnArgs {
    /// The dataset folder (with images/ and labels/).
    #[arg(long)]
    data: PathBuf,
    /// Output folder (not the input's folder nor inside it).
    #[arg(long)]
    out: PathBuf,
    /// Photos to turn: comma-separated prefixes of their file names under images/.
    #[arg(long, value_delimiter = ',', required = true)]
    photos: Vec<String>,
}

/// Largest `synth --images` (a 640x480 scene is about 60 kB of JPEG and depth: 6 GB).
const MAX_SYNTH_IMAGES: u64 = 100_000;

/// Flags of `synth`.
#[derive(Debug, clap::Args)]
struct SynthArgs {
    #[arg(long)]
    out: PathBuf,
    /// v1: 640x480 robot-camera scenes with depth (the default training data); v2:
    /// whole-tree panoramas and crops made to transfer to real photos; v3: v2 with
    /// whole-fruit boxes, unlabelled windfalls, backlit views and glare.
    #[arg(long, value_enum, default_value_t = Generator::V1)]
    generator: Generator,
    /// v1 only: images to render (default 500).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=MAX_SYNTH_IMAGES))]
    images: Option<u64>,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Default: 0.2 (v1), 0.1 of the scenes (v2).
    #[arg(long, value_parser = fraction)]
    val_fraction: Option<f64>,
    /// Default: 0.1 (v1), 0 (v2).
    #[arg(long, value_parser = fraction)]
    test_fraction: Option<f64>,
    #[command(flatten)]
    v2: SynthV2Args,
}

/// Which synthetic orchard.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Generator {
    V1,
    V2,
    V3,
}

/// Flags of `synth --generator v2`.
#[derive(Debug, clap::Args)]
struct SynthV2Args {
    /// v2: whole-sensor panoramas to render.
    #[arg(long)]
    panoramas: Option<usize>,
    /// v2: crops to render (windows of a scene's sensor, at its pixel scale).
    #[arg(long)]
    crops: Option<usize>,
    /// v2: sensor size WxH (repeat for several; each scene draws one). Default 4032x3024
    /// and 6048x3024.
    #[arg(long, value_parser = parse_size)]
    size: Vec<(u32, u32)>,
    /// v2: side of a square crop, pixels (default 640).
    #[arg(long)]
    crop_size: Option<u32>,
    /// v2: crops cut from one scene (default 4).
    #[arg(long)]
    crops_per_scene: Option<usize>,
    /// v2: also write depth/*.png (16-bit mm).
    #[arg(long)]
    depth: bool,
    /// v2: what a label box covers: `visible` (the fruit's visible pixels, the default) or
    /// `whole` (the whole fruit, as people box a half-hidden one).
    #[arg(long)]
    boxes: Option<BoxExtent>,
    /// v2: every setting as JSON (the library's SynthV2Options; flags override it).
    #[arg(long)]
    options: Option<PathBuf>,
    /// v2: a sequence instead of a dataset: `row`, a camera moving along one row (frames,
    /// depth, poses.json, gt/gt.txt in MOT form; --size gives the frame, default 1280x720).
    #[arg(long, value_enum)]
    sequence: Option<SequenceKind>,
    /// --sequence: frames to render (default 60).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=MAX_SEQUENCE_FRAMES))]
    frames: Option<u64>,
    /// --sequence: stop and go, standing still 4 frames after every K moving ones.
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=MAX_SEQUENCE_FRAMES))]
    stop_every: Option<u64>,
    /// --sequence: the camera's frame rate (default 4, the picking robot's loop); with the
    /// default walking speed of 1 m/s the step per frame is 1/fps metres.
    #[arg(long)]
    fps: Option<f64>,
}

/// Which sequence.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum SequenceKind {
    /// A camera moving along one row, parallel to it.
    Row,
    /// Along one row and back the same way: every fruit leaves the view and comes back.
    RowAndBack,
}

impl SynthV2Args {
    fn any(&self) -> bool {
        self.panoramas.is_some()
            || self.crops.is_some()
            || !self.size.is_empty()
            || self.crop_size.is_some()
            || self.crops_per_scene.is_some()
            || self.depth
            || self.boxes.is_some()
            || self.options.is_some()
            || self.sequence.is_some()
            || self.frames.is_some()
            || self.stop_every.is_some()
            || self.fps.is_some()
    }
}

/// `WxH`, e.g. `4032x3024`.
fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let (w, h) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("{s:?}: expected WIDTHxHEIGHT, e.g. 4032x3024"))?;
    let n = |v: &str| {
        v.trim()
            .parse::<u32>()
            .map_err(|e| format!("{s:?}: {v:?} is not a pixel count: {e}"))
    };
    Ok((n(w)?, n(h)?))
}

/// A fraction of the scenes, `0..=1`.
fn fraction(s: &str) -> Result<f64, String> {
    let v: f64 = s
        .trim()
        .parse()
        .map_err(|e| format!("{s:?} is not a number: {e}"))?;
    if (0.0..=1.0).contains(&v) {
        Ok(v)
    } else {
        Err(format!("{v} is outside 0..=1"))
    }
}

/// One class name of `--names`: not empty (an empty name would label boxes with nothing).
fn class_name(s: &str) -> Result<String, String> {
    if s.trim().is_empty() {
        Err("an empty class name".to_string())
    } else {
        Ok(s.to_string())
    }
}

fn main() -> ExitCode {
    cli::run(run)
}

fn run() -> Result<()> {
    match Cli::parse().cmd {
        Cmd::Check(a) => check(a),
        Cmd::Convert(a) => convert_cmd(a),
        Cmd::Turn(a) => turn(a),
        Cmd::Synth(a) => synth(a),
    }
}

/// `check`: every split (or `--split`), its issues (at most `--max-issues`), notes and
/// summary; exit 1 when a sample was skipped.
fn check(a: CheckArgs) -> Result<()> {
    let mut cfg = DataConfig::from_yaml(&a.data)?;
    cfg.options = LoadOptions {
        full_decode: a.full_decode,
        cache: if a.no_cache {
            CacheMode::Off
        } else {
            CacheMode::Auto
        },
        ..Default::default()
    };
    let splits: Vec<String> = match a.split {
        Some(s) if !cfg.splits.contains_key(&s) => {
            return Err(cli::usage(format!(
                "--split {s}: {} has no such split (has {})",
                a.data.display(),
                cfg.split_names().join(", ")
            )));
        }
        Some(s) => vec![s],
        None => cfg.split_names().iter().map(|s| s.to_string()).collect(),
    };
    let mut skipped = 0;
    let mut lines = Vec::new();
    for s in &splits {
        let t = Instant::now();
        let (_, r) = cfg.split(s)?;
        for i in r.issues.iter().take(a.max_issues) {
            println!("{i}");
        }
        if r.issues.len() > a.max_issues {
            println!("... {} more issues in {s}", r.issues.len() - a.max_issues);
        }
        for n in &r.notes {
            println!("note: {n}");
        }
        lines.push(format!(
            "{} in {:.2} s",
            r.summary(),
            t.elapsed().as_secs_f64()
        ));
        skipped += r.skipped;
    }
    println!("{} ({})", a.data.display(), cfg.class_names.join(", "));
    for l in lines {
        println!("  {l}");
    }
    if skipped > 0 {
        return Err(anyhow::Error::new(cli::Failed(format!(
            "{skipped} samples skipped in {} (listed above)",
            a.data.display()
        ))));
    }
    Ok(())
}

/// `convert`: exit 1 when a sample was skipped (the output holds the others), 2 when the
/// output folder is inside the input.
fn convert_cmd(a: ConvertArgs) -> Result<()> {
    let (from, to) = (Format::from(a.from), Format::from(a.to));
    if a.names.is_some() && !from.takes_names() {
        return Err(cli::usage(format!(
            "--names applies to --from voc, labelme or cvat only (a {from} dataset names its classes)"
        )));
    }
    if a.images.is_some() && from == Format::Labelme {
        return Err(cli::usage(
            "--images does not apply to --from labelme (each file names its image in imagePath)",
        ));
    }
    let opts = ConvertOptions {
        split: a.split,
        images: a.images,
        names: a.names,
    };
    let done = match convert(from, to, &a.input, &a.output, &opts) {
        Ok(d) => d,
        Err(e @ DatasetError::OutputInsideInput { .. }) => return Err(cli::usage(e)),
        Err(e) => return Err(e.into()),
    };
    println!("{}", done.summary);
    if done.skipped > 0 {
        return Err(anyhow::Error::new(cli::Failed(format!(
            "{} samples skipped (listed above); {} written to {}",
            done.skipped,
            done.written,
            a.output.display()
        ))));
    }
    Ok(())
}

/// `turn`: the copy with the named photos turned; 2 when the output is inside the input.
fn turn(a: TurnArgs) -> Result<()> {
    let done = match citrus_data::turn::turned_copy(&a.data, &a.out, &a.photos) {
        Ok(d) => d,
        Err(e @ DatasetError::OutputInsideInput { .. }) => return Err(cli::usage(e)),
        Err(e) => return Err(e.into()),
    };
    println!(
        "turned {} ({}), copied {} files into {}",
        done.turned.len(),
        done.turned.join(", "),
        done.copied,
        a.out.display()
    );
    Ok(())
}

/// `synth`: the generator's own flags only, then v1 or v2/v3.
fn synth(a: SynthArgs) -> Result<()> {
    match a.generator {
        Generator::V1 => {
            if a.v2.any() {
                return Err(cli::usage(
                    "--panoramas, --crops, --size, --crop-size, --crops-per-scene, --depth, --boxes, --options, --sequence, --frames and --stop-every need --generator v2 or v3",
                ));
            }
            synth_v1(a)
        }
        Generator::V2 | Generator::V3 => {
            if a.images.is_some() {
                return Err(cli::usage(
                    "--images is v1's; v2 and v3 take --panoramas and --crops",
                ));
            }
            let base = if a.generator == Generator::V3 {
                SynthV2Options::v3()
            } else {
                SynthV2Options::default()
            };
            if a.v2.sequence.is_some() {
                synth_sequence(a, base)
            } else if a.v2.frames.is_some() || a.v2.stop_every.is_some() || a.v2.fps.is_some() {
                Err(cli::usage(
                    "--frames, --stop-every and --fps need --sequence row",
                ))
            } else {
                synth_v2(a, base)
            }
        }
    }
}

/// `synth --generator v1`: 640x480 robot-camera scenes with depth.
fn synth_v1(a: SynthArgs) -> Result<()> {
    let images = a.images.unwrap_or(500) as usize;
    let t = Instant::now();
    let opts = SynthOptions {
        images,
        seed: a.seed,
        val_fraction: a.val_fraction.unwrap_or(0.2),
        test_fraction: a.test_fraction.unwrap_or(0.1),
        ..Default::default()
    };
    let s =
        write_dataset(&a.out, &opts).with_context(|| format!("synth into {}", a.out.display()))?;
    let secs = t.elapsed().as_secs_f64();
    println!(
        "wrote {} ({} train, {} val, {} test): {} fruit, {} labelled, in {secs:.2} s ({:.0} images/s)",
        s.yaml.display(),
        s.train,
        s.val,
        s.test,
        s.fruits,
        s.labelled,
        images as f64 / secs
    );
    if s.labelled == 0 {
        bail!("no fruit labelled: check the scene settings");
    }
    Ok(())
}

/// The options of `--options FILE.json` (JSON), else `base`.
fn v2_options(v2: &SynthV2Args, base: SynthV2Options) -> Result<SynthV2Options> {
    Ok(match &v2.options {
        Some(p) => {
            let text = read_input_string(p, MAX_CONFIG_BYTES)?;
            serde_json::from_str::<SynthV2Options>(&text)
                .map_err(|e| cli::usage(format!("--options {}: {e}", p.display())))?
        }
        None => base,
    })
}

/// `synth --generator v2|v3 --sequence row`: one row seen by a moving camera; the scene and
/// camera settings from `--options` (or the generator's own), the frame from `--size`.
fn synth_sequence(a: SynthArgs, base: SynthV2Options) -> Result<()> {
    let v2 = &a.v2;
    if v2.panoramas.is_some()
        || v2.crops.is_some()
        || v2.crop_size.is_some()
        || v2.crops_per_scene.is_some()
        || v2.boxes.is_some()
        || a.val_fraction.is_some()
        || a.test_fraction.is_some()
    {
        return Err(cli::usage(
            "--sequence takes --frames, --stop-every, --size, --seed and --options; --panoramas, --crops, --crop-size, --crops-per-scene, --boxes and the split fractions are a dataset's",
        ));
    }
    if v2.size.len() > 1 {
        return Err(cli::usage("--sequence takes one --size"));
    }
    let mut opts = v2_options(v2, base)?;
    opts.seed = a.seed;
    let mut seq = SequenceOptions {
        back: v2.sequence == Some(SequenceKind::RowAndBack),
        ..SequenceOptions::default()
    };
    if let Some(&s) = v2.size.first() {
        seq.size = s;
    }
    if let Some(n) = v2.frames {
        seq.frames = n as usize;
    }
    if let Some(k) = v2.stop_every {
        seq.stop_every = k as usize;
    }
    if let Some(fps) = v2.fps {
        // Walking speed stays what the default step and rate make it (1 m/s).
        let speed = seq.step_m * seq.fps;
        seq.fps = fps;
        seq.step_m = speed / fps;
    }
    seq.validate().map_err(|e| {
        let m = e.to_string();
        match m
            .strip_prefix("size.width")
            .or(m.strip_prefix("size.height"))
        {
            Some(rest) => cli::usage(format!("--size{rest}")),
            None => cli::usage(m),
        }
    })?;
    let out = &a.out;
    let t = Instant::now();
    let s = generate_sequence(out, &seq, &opts)
        .with_context(|| format!("sequence into {}", out.display()))?;
    let secs = t.elapsed().as_secs_f64();
    println!(
        "wrote {} frames ({}x{}) to {} in {secs:.1} s ({:.2} s/frame): {:.2} m along the row at {:.2} m from it; {} fruit ids in gt/gt.txt ({} placed), {:.1} per frame, {:.1} frames per id",
        s.frames,
        seq.size.0,
        seq.size.1,
        out.display(),
        secs / s.frames as f64,
        s.path_m,
        s.distance_m,
        s.ids,
        s.fruits,
        s.mean_per_frame(),
        s.mean_track_length()
    );
    if s.ids == 0 {
        bail!("no fruit visible in any frame: check the scene settings");
    }
    Ok(())
}

/// `synth --generator v2|v3`: options from `--options` (JSON) if given, else the generator's
/// own (`base`), then the flags.
fn synth_v2(a: SynthArgs, base: SynthV2Options) -> Result<()> {
    let v2 = a.v2;
    let mut opts = v2_options(&v2, base)?;
    opts.seed = a.seed;
    if v2.panoramas.is_some() || v2.crops.is_some() {
        opts.panoramas = v2.panoramas.unwrap_or(0);
        opts.crops = v2.crops.unwrap_or(0);
    }
    if !v2.size.is_empty() {
        opts.panorama_sizes = v2.size;
    }
    if let Some(c) = v2.crop_size {
        opts.crop_size = c;
    }
    if let Some(k) = v2.crops_per_scene {
        opts.crops_per_scene = k;
    }
    opts.write_depth |= v2.depth;
    if let Some(e) = v2.boxes {
        opts.labels.extent = e;
    }
    if let Some(v) = a.val_fraction {
        opts.val_fraction = v;
    }
    if let Some(v) = a.test_fraction {
        opts.test_fraction = v;
    }
    // Name the flag where a flag set the field (settings from --options keep their names).
    opts.validate().map_err(|e| {
        let m = e.to_string();
        let field = m.split([' ', ':']).next().unwrap_or("");
        let flag = match field {
            "panoramas" | "crops" | "crop_size" | "crops_per_scene" | "val_fraction"
            | "test_fraction" => format!("--{}", field.replace('_', "-")),
            "panorama_sizes.width" | "panorama_sizes.height" | "panorama_sizes" => {
                "--size".to_string()
            }
            _ => return cli::usage(m),
        };
        cli::usage(format!("{flag}{}", &m[field.len()..]))
    })?;
    let out = &a.out;
    let t = Instant::now();
    let s = generate_v2(out, &opts).with_context(|| format!("synth v2 into {}", out.display()))?;
    let secs = t.elapsed().as_secs_f64();
    let images = s.panoramas + s.crops;
    println!(
        "wrote {} ({} panoramas, {} crops; {} train, {} val, {} test): {} fruit, {} labelled, in {secs:.2} s ({:.2} images/s)",
        s.yaml.display(),
        s.panoramas,
        s.crops,
        s.train,
        s.val,
        s.test,
        s.fruits,
        s.labelled,
        images as f64 / secs
    );
    if let Some(p) = &s.panorama_yaml {
        println!("panoramas for tiled evaluation: {}", p.display());
    }
    if s.labelled == 0 {
        bail!("no fruit labelled: check the scene settings");
    }
    Ok(())
}
