//! The file edge of every binary: one input guard and one durable write.
//!
//! Inputs ([`open_input`], [`read_input`], [`read_input_string`]): regular files only, checked
//! before opening (opening a FIFO blocks until a writer comes, a device node can read forever)
//! and again on the open handle (the path may be swapped in between), with a size bound.
//!
//! Outputs ([`check_output`], [`write_atomic`], [`write_atomic_with`]): an output that is the
//! same file as one of the command's inputs is refused, and so is an existing target that is
//! not a regular file (`--out /dev/full` must not replace the device node). A write goes to a
//! unique temp file beside the target, is fsynced, renamed over the target, and the folder is
//! fsynced, so after a crash of the process or of the machine the target holds either the old
//! bytes or the new ones, never a truncated mix.

use std::fs::{File, Metadata, OpenOptions};
use std::io::{self, BufWriter, Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// Largest config file read (TOML, JSON, YAML configs are a few kB).
pub const MAX_CONFIG_BYTES: u64 = 16 << 20;

/// A refused or failed file operation; every message names the path.
#[derive(Debug, thiserror::Error)]
pub enum FsError {
    /// The operating system refused (missing file, permissions, disk full, ...).
    #[error("cannot {action} {}: {source}", path.display())]
    Io {
        /// What was attempted: "read", "open", "write", ...
        action: &'static str,
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: io::Error,
    },
    /// An input that is not a regular file.
    #[error("{} is {kind}, not a regular file", path.display())]
    NotAFile {
        /// The path given.
        path: PathBuf,
        /// "a folder" or "a device, FIFO or socket".
        kind: &'static str,
    },
    /// An input over its size bound.
    #[error("{} is {bytes} bytes, over the limit of {limit} bytes", path.display())]
    TooLarge {
        /// The file.
        path: PathBuf,
        /// Its size (or the size reached while reading).
        bytes: u64,
        /// The bound.
        limit: u64,
    },
    /// An input that is not UTF-8 text.
    #[error("{} is not UTF-8 text (byte {offset})", path.display())]
    NotText {
        /// The file.
        path: PathBuf,
        /// Offset of the first invalid byte.
        offset: usize,
    },
    /// An output that is one of the command's inputs.
    #[error("output {} is the input {}: refusing to overwrite it", path.display(), input.display())]
    OutputIsInput {
        /// The output path.
        path: PathBuf,
        /// The input it would overwrite.
        input: PathBuf,
    },
    /// An output path that exists and is not a regular file.
    #[error("output {} exists and is {kind}: refusing to replace it with a file", path.display())]
    OutputNotAFile {
        /// The output path.
        path: PathBuf,
        /// "a folder" or "a device, FIFO or socket".
        kind: &'static str,
    },
}

impl FsError {
    fn io<'a>(action: &'static str, path: &'a Path) -> impl FnOnce(io::Error) -> FsError + 'a {
        move |source| FsError::Io {
            action,
            path: path.to_path_buf(),
            source,
        }
    }

    /// A plain OS error through `io` (a reader's own wording, "cannot read checkpoint X:
    /// ..."), every refusal of the guard as it is.
    pub fn or_io<E: From<FsError>>(self, io: impl FnOnce(io::Error) -> E) -> E {
        match self {
            FsError::Io { source, .. } => io(source),
            other => other.into(),
        }
    }

    /// The path the error is about.
    pub fn path(&self) -> &Path {
        match self {
            FsError::Io { path, .. }
            | FsError::NotAFile { path, .. }
            | FsError::TooLarge { path, .. }
            | FsError::NotText { path, .. }
            | FsError::OutputIsInput { path, .. }
            | FsError::OutputNotAFile { path, .. } => path,
        }
    }
}

fn kind_of(meta: &Metadata) -> &'static str {
    if meta.is_dir() {
        "a folder"
    } else {
        "a device, FIFO or socket"
    }
}

/// The metadata of an input, refusing anything but a regular file. Follows symlinks: what
/// counts is the file the path resolves to.
pub fn input_metadata(path: &Path) -> Result<Metadata, FsError> {
    let meta = std::fs::metadata(path).map_err(FsError::io("read", path))?;
    if !meta.is_file() {
        return Err(FsError::NotAFile {
            path: path.to_path_buf(),
            kind: kind_of(&meta),
        });
    }
    Ok(meta)
}

/// Opens an input for reading: a regular file of at most `max_bytes`, checked before opening
/// and again on the handle.
pub fn open_input(path: &Path, max_bytes: u64) -> Result<File, FsError> {
    input_metadata(path)?;
    let file = File::open(path).map_err(FsError::io("open", path))?;
    let meta = file.metadata().map_err(FsError::io("read", path))?;
    if !meta.is_file() {
        return Err(FsError::NotAFile {
            path: path.to_path_buf(),
            kind: kind_of(&meta),
        });
    }
    if meta.len() > max_bytes {
        return Err(FsError::TooLarge {
            path: path.to_path_buf(),
            bytes: meta.len(),
            limit: max_bytes,
        });
    }
    Ok(file)
}

/// The bytes of an input (see [`open_input`]); a file that grows past the bound while it is
/// read is refused too.
pub fn read_input(path: &Path, max_bytes: u64) -> Result<Vec<u8>, FsError> {
    let file = open_input(path, max_bytes)?;
    let len = file.metadata().map_or(0, |m| m.len());
    let mut out = Vec::with_capacity(len.min(max_bytes) as usize);
    file.take(max_bytes.saturating_add(1))
        .read_to_end(&mut out)
        .map_err(FsError::io("read", path))?;
    if out.len() as u64 > max_bytes {
        return Err(FsError::TooLarge {
            path: path.to_path_buf(),
            bytes: out.len() as u64,
            limit: max_bytes,
        });
    }
    Ok(out)
}

/// An input as UTF-8 text (see [`read_input`]).
pub fn read_input_string(path: &Path, max_bytes: u64) -> Result<String, FsError> {
    let bytes = read_input(path, max_bytes)?;
    String::from_utf8(bytes).map_err(|e| FsError::NotText {
        path: path.to_path_buf(),
        offset: e.utf8_error().valid_up_to(),
    })
}

/// Whether two existing paths are the same file (same device and inode on Unix).
fn same_file(a: &Metadata, b: &Metadata) -> bool {
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt;
        a.dev() == b.dev() && a.ino() == b.ino()
    }
    #[cfg(not(unix))]
    {
        // No inode to compare: equal lengths and times is the best cheap guess.
        a.len() == b.len() && a.modified().ok() == b.modified().ok()
    }
}

/// `path` with its folder resolved (the file itself may not exist yet), for comparing two
/// names of a file that is still to be written.
fn resolved(path: &Path) -> Option<PathBuf> {
    let dir = std::fs::canonicalize(parent_dir(path)).ok()?;
    Some(dir.join(path.file_name()?))
}

/// Whether `a` and `b` name the same file: the same device and inode when both exist,
/// else the same resolved path.
pub fn same_target(a: &Path, b: &Path) -> bool {
    if let (Ok(ma), Ok(mb)) = (std::fs::metadata(a), std::fs::metadata(b)) {
        return same_file(&ma, &mb);
    }
    resolved(a).is_some_and(|ra| resolved(b) == Some(ra))
}

/// Checks an output path before any work: refuses a target that exists and is not a regular
/// file, and one that is the same file as any of `others` (the command's inputs and its
/// other outputs: through any path or hard link, existing or not).
pub fn check_output(path: &Path, others: &[&Path]) -> Result<(), FsError> {
    match std::fs::metadata(path) {
        Ok(meta) if !meta.is_file() => {
            return Err(FsError::OutputNotAFile {
                path: path.to_path_buf(),
                kind: kind_of(&meta),
            });
        }
        Ok(_) => {}
        Err(e) if e.kind() == io::ErrorKind::NotFound => {}
        Err(e) => return Err(FsError::io("check", path)(e)),
    }
    if let Some(other) = others.iter().find(|o| same_target(path, o)) {
        return Err(FsError::OutputIsInput {
            path: path.to_path_buf(),
            input: other.to_path_buf(),
        });
    }
    Ok(())
}

/// A temp name beside `path` that no other writer uses: pid, a per-process counter and the
/// clock, so two threads or two processes writing the same target never share a temp file.
fn temp_path(path: &Path) -> PathBuf {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.subsec_nanos());
    let name = path
        .file_name()
        .map_or_else(|| "out".into(), |n| n.to_string_lossy().into_owned());
    path.with_file_name(format!(".{name}.{}-{n}-{nanos}.tmp", std::process::id()))
}

/// The folder holding `path` (`.` for a bare file name).
fn parent_dir(path: &Path) -> &Path {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    }
}

/// Fsyncs a folder, so a rename inside it survives a crash of the machine.
pub fn sync_dir(dir: &Path) -> Result<(), FsError> {
    #[cfg(unix)]
    {
        let d = File::open(dir).map_err(FsError::io("open", dir))?;
        d.sync_all().map_err(FsError::io("sync", dir))?;
    }
    #[cfg(not(unix))]
    let _ = dir;
    Ok(())
}

/// Writes `bytes` to `path` durably and atomically (see the module doc).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), FsError> {
    write_atomic_with(path, |w| w.write_all(bytes))
}

/// Writes what `fill` writes to `path` durably and atomically: a unique temp file beside
/// `path`, fsync, rename, fsync of the folder. An existing non-regular target is refused
/// before anything is written; on any failure the temp file is removed and the target is
/// untouched.
pub fn write_atomic_with(
    path: &Path,
    fill: impl FnOnce(&mut dyn Write) -> io::Result<()>,
) -> Result<(), FsError> {
    check_output(path, &[])?;
    let tmp = temp_path(path);
    let res = (|| {
        let file = OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&tmp)
            .map_err(FsError::io("create", &tmp))?;
        let mut w = BufWriter::new(file);
        fill(&mut w).map_err(FsError::io("write", path))?;
        let file = w
            .into_inner()
            .map_err(|e| FsError::io("write", path)(e.into_error()))?;
        file.sync_all().map_err(FsError::io("sync", path))?;
        drop(file);
        std::fs::rename(&tmp, path).map_err(FsError::io("move into place", path))
    })();
    if res.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    res?;
    sync_dir(parent_dir(path))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmpdir(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("citrus-core-fs-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn reads_a_regular_file_within_its_bound() {
        let d = tmpdir("read");
        let p = d.join("a.txt");
        std::fs::write(&p, "hello").unwrap();
        assert_eq!(read_input_string(&p, 5).unwrap(), "hello");
        let e = read_input(&p, 4).unwrap_err();
        assert_eq!(
            e.to_string(),
            format!("{} is 5 bytes, over the limit of 4 bytes", p.display())
        );
        std::fs::write(&p, [b'a', 0xff]).unwrap();
        let e = read_input_string(&p, 10).unwrap_err().to_string();
        assert!(e.ends_with("is not UTF-8 text (byte 1)"), "{e}");
    }

    #[test]
    fn refuses_folders_and_fifos_without_blocking() {
        let d = tmpdir("fifo");
        let e = read_input(&d, 10).unwrap_err();
        assert_eq!(
            e.to_string(),
            format!("{} is a folder, not a regular file", d.display())
        );
        let fifo = d.join("pipe");
        let made = std::process::Command::new("mkfifo").arg(&fifo).status();
        if made.is_ok_and(|s| s.success()) {
            // Opening a FIFO with no writer would block this test forever.
            let e = open_input(&fifo, 10).unwrap_err();
            assert!(
                e.to_string()
                    .ends_with("is a device, FIFO or socket, not a regular file"),
                "{e}"
            );
            let e = write_atomic(&fifo, b"x").unwrap_err();
            assert!(e.to_string().contains("refusing to replace it"), "{e}");
        }
        let e = read_input(&d.join("missing"), 10).unwrap_err();
        assert!(e.to_string().starts_with("cannot read "), "{e}");
    }

    #[test]
    fn output_equal_to_an_input_is_refused_through_any_path() {
        let d = tmpdir("same");
        let a = d.join("w.safetensors");
        std::fs::write(&a, "weights").unwrap();
        let other = d.join("other");
        check_output(&a, &[&other]).unwrap();
        check_output(&d.join("new"), &[&a]).unwrap();
        // Two outputs that are still to be written, named two ways.
        assert!(check_output(&d.join("new"), &[&d.join(".").join("new")]).is_err());
        let via = d.join(".").join("w.safetensors");
        let e = check_output(&via, &[&a]).unwrap_err();
        assert!(matches!(e, FsError::OutputIsInput { .. }), "{e}");
        let link = d.join("hard");
        std::fs::hard_link(&a, &link).unwrap();
        assert!(check_output(&link, &[&a]).is_err());
        assert_eq!(std::fs::read(&a).unwrap(), b"weights");
    }

    #[test]
    fn device_nodes_are_never_replaced() {
        let null = Path::new("/dev/null");
        if null.exists() {
            let e = write_atomic(null, b"x").unwrap_err();
            assert_eq!(
                e.to_string(),
                "output /dev/null exists and is a device, FIFO or socket: refusing to replace it with a file"
            );
            assert!(!std::fs::metadata(null).unwrap().is_file());
        }
    }

    #[test]
    fn atomic_write_replaces_and_leaves_no_temp_files() {
        let d = tmpdir("atomic");
        let p = d.join("out.json");
        write_atomic(&p, b"one").unwrap();
        write_atomic(&p, b"two").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"two");
        // A failing writer leaves the old bytes and no temp file behind.
        let e = write_atomic_with(&p, |w| {
            w.write_all(b"partial")?;
            Err(io::Error::other("disk on fire"))
        })
        .unwrap_err();
        assert!(e.to_string().contains("disk on fire"), "{e}");
        assert_eq!(std::fs::read(&p).unwrap(), b"two");
        let names: Vec<_> = std::fs::read_dir(&d)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, vec![std::ffi::OsString::from("out.json")]);
        // A bare file name writes in the current folder's terms (parent ".").
        assert_eq!(parent_dir(Path::new("x.json")), Path::new("."));
    }

    #[test]
    fn temp_names_are_unique() {
        let p = Path::new("/tmp/x.bin");
        assert_ne!(temp_path(p), temp_path(p));
    }
}
