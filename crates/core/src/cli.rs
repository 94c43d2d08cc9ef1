//! The CLI edge every binary shares: `fn main() -> ExitCode { cli::run(run) }`.
//!
//! Exit codes: 0 success, 1 a runtime error (bad data, a failed check, I/O), 2 a usage error
//! (a flag or config value the program refuses; clap's own parse errors also exit 2).
//! Errors print as one line, `error: outer: cause: root cause`, never as a Rust `Debug` dump
//! and never with a backtrace, whatever `RUST_BACKTRACE` says.

use std::fmt;
use std::process::ExitCode;

/// Marks an error as the user's invocation being wrong (exit 2). Wrap with [`usage`].
#[derive(Debug)]
pub struct UsageError(pub String);

impl fmt::Display for UsageError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for UsageError {}

/// A usage error (exit 2) with this message; also takes any error (`.map_err(cli::usage)`).
pub fn usage(msg: impl fmt::Display) -> anyhow::Error {
    anyhow::Error::new(UsageError(msg.to_string()))
}

/// A run that finished but whose verdict is failure (a check that found problems): exit 1,
/// with the message printed as the error line.
#[derive(Debug)]
pub struct Failed(pub String);

impl fmt::Display for Failed {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for Failed {}

/// The exit code for an error: 2 when any error in its chain is a [`UsageError`], 1
/// otherwise. A binary wraps a refused flag or config value with [`usage`]; the same
/// [`crate::BoundsError`] raised on data read at run time stays a runtime error.
pub fn exit_code(e: &anyhow::Error) -> u8 {
    if e.chain().any(|c| c.is::<UsageError>()) {
        2
    } else {
        1
    }
}

/// One line: the error and its causes joined by `: ` (anyhow's alternate form), with
/// repeated causes (a context that already quotes its source) printed once.
pub fn format_error(e: &anyhow::Error) -> String {
    let mut parts: Vec<String> = Vec::new();
    for c in e.chain() {
        let s = c.to_string();
        if !parts.last().is_some_and(|p| p.ends_with(&s)) {
            parts.push(s);
        }
    }
    parts.join(": ")
}

/// Runs a binary's body and maps its result to the exit code, printing errors to stderr.
pub fn run(body: impl FnOnce() -> anyhow::Result<()>) -> ExitCode {
    match body() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", format_error(&e));
            ExitCode::from(exit_code(&e))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use anyhow::Context;

    #[test]
    fn usage_errors_exit_2_and_others_1() {
        let e = usage("--imgsz 0 must be positive");
        assert_eq!(exit_code(&e), 2);
        let e: anyhow::Error = Err::<(), _>(usage("bad flag"))
            .context("predict")
            .unwrap_err();
        assert_eq!(
            exit_code(&e),
            2,
            "a context above a usage error keeps exit 2"
        );
        let e = anyhow::anyhow!("cannot read x.png");
        assert_eq!(exit_code(&e), 1);
        assert_eq!(
            exit_code(&anyhow::Error::new(Failed("3 samples skipped".into()))),
            1
        );
    }

    #[test]
    fn one_line_with_causes() {
        let io = std::io::Error::new(std::io::ErrorKind::NotFound, "No such file");
        let e = Err::<(), _>(io)
            .context("cannot read config a.toml")
            .unwrap_err();
        assert_eq!(format_error(&e), "cannot read config a.toml: No such file");
    }
}
