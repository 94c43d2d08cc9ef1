//! Ctrl-C and SIGTERM: the first one asks the trainer to stop at the next safe point (between
//! batches, or once the epoch being saved is saved), so an interruption never cuts a save
//! short; a second one exits at once (every instant on disk is resumable anyway, see
//! [`super::RunDir`]). Only a binary installs the handler; a library caller that never calls
//! [`install`] is never interrupted.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};

use crate::error::Error;

/// Exit code of a run stopped by a signal (128 + SIGINT, the shell's convention).
pub const EXIT_CODE: u8 = 130;

/// Env var naming milliseconds to sleep inside each save, after the epoch's checkpoint is in
/// place and before `state.json` points at it: lets a test signal a run in its save.
pub const SAVE_PAUSE_ENV: &str = "CITRUS_TRAIN_SAVE_PAUSE_MS";

static REQUESTED: AtomicBool = AtomicBool::new(false);

/// Installs the handler for SIGINT and SIGTERM (once per process).
pub fn install() -> Result<(), Error> {
    ctrlc::set_handler(|| {
        if REQUESTED.swap(true, Ordering::SeqCst) {
            eprintln!("\nSecond interrupt: stopping now");
            std::process::exit(i32::from(EXIT_CODE));
        }
        eprintln!("\nInterrupt: stopping at the next safe point (again to stop now)");
    })
    .map_err(|error| Error::InterruptHandler { error })
}

/// Whether a signal asked the run to stop.
pub fn requested() -> bool {
    REQUESTED.load(Ordering::SeqCst)
}

/// The run stopped because a signal asked it to; it is resumable.
#[derive(Debug, thiserror::Error)]
#[error("interrupted with {epochs_done} epochs saved: continue with --resume {}", run.display())]
pub struct Interrupted {
    /// The run folder.
    pub run: PathBuf,
    /// Epochs saved.
    pub epochs_done: usize,
}

/// The pause of [`SAVE_PAUSE_ENV`], if set.
pub fn save_pause() -> Option<std::time::Duration> {
    let ms: u64 = std::env::var(SAVE_PAUSE_ENV).ok()?.trim().parse().ok()?;
    Some(std::time::Duration::from_millis(ms))
}
