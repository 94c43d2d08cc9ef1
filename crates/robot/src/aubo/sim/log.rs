//! The simulator's frame log (`SimOptions::log_frames`): every received frame appended as a
//! JSON line. The file passes the workspace's output guard before it is opened: a regular
//! file or a new one, never one of the command's inputs (`SimOptions::log_inputs`: the robot
//! config would get every frame appended), never a FIFO (opening one blocks until a reader
//! comes, before the server listens) or a device (`/dev/full` drops every frame). A login's
//! token is not written. A write that fails (disk full, a file size limit) is said once on
//! stderr and ends the logging; the server goes on serving: the log is a debugging aid, and
//! an arm's controller must not stop answering (a stop above all) because its log cannot
//! grow.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use citrus_core::fs::{FsError, check_output};

use super::SimError;

/// The open frame log.
pub(super) struct FrameLog {
    path: PathBuf,
    out: Option<Box<dyn Write + Send>>,
    error: Option<String>,
}

impl FrameLog {
    /// Opens `path` for appending, refusing one of `inputs`, a folder, a FIFO, a device or a
    /// socket before opening it (and checking the opened handle again, in case the path was
    /// swapped in between).
    pub(super) fn open(path: &Path, inputs: &[PathBuf]) -> Result<FrameLog, SimError> {
        let refused = |reason: String| SimError::Log {
            path: path.to_path_buf(),
            reason,
        };
        let inputs: Vec<&Path> = inputs.iter().map(PathBuf::as_path).collect();
        check_output(path, &inputs).map_err(|e| {
            refused(match e {
                FsError::OutputIsInput { input, .. } => format!(
                    "it is the input {}: refusing to append frames to it",
                    input.display()
                ),
                FsError::OutputNotAFile { kind, .. } => {
                    format!("it is {kind}, not a regular file")
                }
                FsError::Io { source, .. } => source.to_string(),
                other => other.to_string(),
            })
        })?;
        let file = File::options()
            .create(true)
            .append(true)
            .open(path)
            .map_err(|e| refused(e.to_string()))?;
        let meta = file.metadata().map_err(|e| refused(e.to_string()))?;
        if !meta.is_file() {
            return Err(refused("it is not a regular file".into()));
        }
        Ok(Self::to(path, Box::new(BufWriter::new(file))))
    }

    /// A log named `path` that writes to `out`.
    pub(super) fn to(path: &Path, out: Box<dyn Write + Send>) -> FrameLog {
        FrameLog {
            path: path.to_path_buf(),
            out: Some(out),
            error: None,
        }
    }

    /// Appends `line`; the first failure is said on stderr and ends the logging.
    pub(super) fn write(&mut self, line: &str) {
        let Some(w) = self.out.as_mut() else { return };
        if let Err(e) = writeln!(w, "{line}").and_then(|()| w.flush()) {
            let msg = format!(
                "cannot write the frame log {}: {e}; frames are no longer logged",
                self.path.display()
            );
            eprintln!("aubo-sim: {msg}");
            self.error = Some(msg);
            self.out = None;
        }
    }

    /// Why the logging stopped, if it did.
    pub(super) fn error(&self) -> Option<&str> {
        self.error.as_deref()
    }
}

/// A frame's body as logged: a login's token replaced (the log is not a password file).
pub(super) fn loggable(body: &[u8]) -> String {
    let text = String::from_utf8_lossy(body);
    match text.strip_prefix("__login__\n") {
        Some(rest) => {
            let user = rest.split('\n').next().unwrap_or("");
            format!("__login__\n{user}\n<token not logged>")
        }
        None => text.into_owned(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A writer that fails from the first byte, as `/dev/full` or a full disk does.
    struct Full;

    impl Write for Full {
        fn write(&mut self, _: &[u8]) -> std::io::Result<usize> {
            Err(std::io::Error::from_raw_os_error(28))
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    #[test]
    fn a_failed_write_is_reported_once_and_ends_the_logging() {
        let mut log = FrameLog::to(Path::new("/x/frames.jsonl"), Box::new(Full));
        assert_eq!(log.error(), None);
        log.write("{}");
        let e = log.error().unwrap().to_string();
        assert!(
            e.starts_with("cannot write the frame log /x/frames.jsonl: ")
                && e.ends_with("; frames are no longer logged"),
            "{e}"
        );
        log.write("{}");
        assert_eq!(log.error(), Some(e.as_str()));
        assert!(log.out.is_none());
    }

    #[test]
    fn a_login_token_is_not_logged() {
        assert_eq!(
            loggable(b"__login__\naubo\nc2VjcmV0"),
            "__login__\naubo\n<token not logged>"
        );
        assert_eq!(loggable(b"{\"method\": 1}"), "{\"method\": 1}");
    }
}
