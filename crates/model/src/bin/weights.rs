//! `weights import --format pytorch|darknet --config CONFIG --input FILE --out W.safetensors
//! [--partial]`: weights from elsewhere into a citrus checkpoint (config inside).
//! `weights list --config CONFIG`: our tensor names and shapes (with the official PyTorch key
//! of each where the config has a PyTorch naming), for mapping tables.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use citrus_core::cli;
use citrus_model::config::ModelConfigError;
use citrus_model::weights::{self, OnMismatch};
use citrus_model::{Detector, ModelConfig, checkpoint, device};
use clap::{Parser, Subcommand, ValueEnum};

#[derive(Parser)]
#[command(about = "Import weights from PyTorch or darknet files, list a model's tensors")]
struct Args {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Clone, Copy, ValueEnum)]
enum Format {
    /// A PyTorch state_dict (`torch.save`, zip + pickle), a released checkpoint, or a
    /// `.safetensors` file with PyTorch key names.
    Pytorch,
    /// A darknet `.weights` file.
    Darknet,
}

#[derive(Subcommand)]
enum Cmd {
    /// Read FILE, map it onto the network CONFIG describes, write a citrus checkpoint.
    Import {
        #[arg(long, value_enum)]
        format: Format,
        #[arg(long)]
        config: PathBuf,
        #[arg(long)]
        input: PathBuf,
        #[arg(long)]
        out: PathBuf,
        /// Save even when the file lacks some of the network's tensors (they keep their
        /// fresh initial values).
        #[arg(long)]
        partial: bool,
    },
    /// Print every tensor of the network CONFIG describes: our name, shape, and the official
    /// PyTorch key it is read from (where the family has one).
    List {
        #[arg(long)]
        config: PathBuf,
    },
}

fn load_config(path: &Path) -> anyhow::Result<ModelConfig> {
    ModelConfig::from_file(path).map_err(ModelConfigError::into_cli)
}

fn import(
    format: Format,
    config: &Path,
    input: &Path,
    out: &Path,
    partial: bool,
) -> anyhow::Result<()> {
    let cfg = load_config(config)?;
    if out.extension().and_then(|e| e.to_str()) != Some("safetensors") {
        return Err(cli::usage(format!(
            "--out {} must end in .safetensors",
            out.display()
        )));
    }
    // Before the import's work: never over the file being imported or the config.
    citrus_core::fs::check_output(out, &[input, config]).map_err(cli::usage)?;
    let tensors = match format {
        Format::Pytorch => weights::pytorch::read(input, &cfg)?,
        Format::Darknet => weights::darknet::read(input, &cfg)?,
    };
    let dev = device::device(None)?;
    let mut model = Detector::new(&cfg, &dev);
    let values: usize = tensors.iter().map(|t| t.values.len()).sum();
    let report = weights::apply(&mut model, tensors, OnMismatch::Fail)
        .with_context(|| format!("cannot import {}", input.display()))?;
    for line in report.lines() {
        println!("{line}");
    }
    if !report.missing.is_empty() && !partial {
        return Err(cli::Failed(format!(
            "{} lacks {} of the network's tensors (first: {}); nothing written (--partial \
             saves them at their initial values)",
            input.display(),
            report.missing.len(),
            report.missing[0]
        ))
        .into());
    }
    let source = input
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    checkpoint::save(&model, out, &[("citrus.imported_from", source)])?;
    println!(
        "wrote {} ({values} values read, {} tensors loaded)",
        out.display(),
        report.loaded.len()
    );
    Ok(())
}

fn list(config: &Path) -> anyhow::Result<()> {
    let cfg = load_config(config)?;
    let model = Detector::new(&cfg, &device::device(None)?);
    // The official key of each of our tensors, where the family has a PyTorch naming.
    let official = weights::pytorch::official_names(&cfg).unwrap_or_default();
    for (name, shape) in weights::shapes(&model) {
        match official.get(&name) {
            Some(key) => println!("{name}\t{shape:?}\t{key}"),
            None => println!("{name}\t{shape:?}"),
        }
    }
    Ok(())
}

fn run(a: Args) -> anyhow::Result<()> {
    match a.cmd {
        Cmd::Import {
            format,
            config,
            input,
            out,
            partial,
        } => import(format, &config, &input, &out, partial),
        Cmd::List { config } => list(&config),
    }
}

fn main() -> ExitCode {
    cli::run(|| run(Args::parse()))
}
