//! Label cache: the check results of a split, stored as JSON so the second load skips the
//! per-file checks. Keyed on every image's and label file's size and mtime (plus the check
//! options), so any edit invalidates it. Written atomically (temp file, then rename) beside
//! the labels folder when that folder's parent is writable, otherwise in the user cache dir;
//! when neither works the load goes on without a cache and says so in the report's notes.

use crate::check::{CacheMode, LoadOptions, Verified};
use crate::imageio::ImageLimits;
use crate::label::label_path_for;
use citrus_core::fs::write_atomic;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::UNIX_EPOCH;

/// Bumped whenever the stored format or the check rules change (2: truncated images and
/// negative box sizes skip the sample; the image limits are part of the key).
// 3: label files over `MAX_LABEL_BOXES` rows are skipped and issues are capped per kind.
const VERSION: u32 = 3;

#[derive(Serialize, Deserialize)]
struct CacheFile {
    version: u32,
    key: u64,
    samples: Vec<Verified>,
}

/// FNV-1a: stable across runs and compilers (std's hasher is not).
struct Fnv(u64);

impl Fnv {
    fn new() -> Self {
        Fnv(0xcbf2_9ce4_8422_2325)
    }
    fn bytes(&mut self, b: &[u8]) {
        for &x in b {
            self.0 ^= x as u64;
            self.0 = self.0.wrapping_mul(0x0100_0000_01b3);
        }
    }
    fn u64(&mut self, v: u64) {
        self.bytes(&v.to_le_bytes());
    }
}

/// (size, mtime in ns) or a marker for a missing file.
fn stat(p: &Path) -> (u64, u64) {
    match std::fs::metadata(p) {
        Ok(m) => {
            let t = m
                .modified()
                .ok()
                .and_then(|t| t.duration_since(UNIX_EPOCH).ok())
                .map(|d| d.as_nanos() as u64)
                .unwrap_or(0);
            (m.len(), t)
        }
        Err(_) => (u64::MAX, u64::MAX),
    }
}

/// Key of a split's check: the image list, every image's and label file's size and mtime,
/// the class count, the check options and the image limits.
pub(crate) fn cache_key(
    images: &[PathBuf],
    nc: usize,
    opts: &LoadOptions,
    limits: &ImageLimits,
) -> u64 {
    let stats: Vec<[u64; 4]> = images
        .par_iter()
        .map(|p| {
            let (a, b) = stat(p);
            let (c, d) = stat(&label_path_for(p));
            [a, b, c, d]
        })
        .collect();
    let mut h = Fnv::new();
    h.u64(VERSION as u64);
    h.u64(nc as u64);
    h.u64(opts.check.clip_tolerance.to_bits() as u64);
    h.u64(opts.check.min_size_px.to_bits() as u64);
    h.u64(opts.full_decode as u64);
    h.u64(limits.max_pixels);
    h.u64(limits.max_bytes);
    for (p, s) in images.iter().zip(&stats) {
        h.bytes(p.as_os_str().as_encoded_bytes());
        h.bytes(&[0]);
        for v in s {
            h.u64(*v);
        }
    }
    h.0
}

/// The user cache folder: `$CITRUS_CACHE_DIR`, `$XDG_CACHE_HOME/citrus`, `$HOME/.cache/citrus`.
pub fn user_cache_dir() -> Option<PathBuf> {
    let env = |k: &str| {
        std::env::var_os(k)
            .filter(|v| !v.is_empty())
            .map(PathBuf::from)
    };
    env("CITRUS_CACHE_DIR")
        .or_else(|| env("XDG_CACHE_HOME").map(|d| d.join("citrus")))
        .or_else(|| env("HOME").map(|d| d.join(".cache/citrus")))
}

/// Candidate cache files, preferred first.
fn locations(split: &str, images: &[PathBuf], mode: &CacheMode) -> Vec<PathBuf> {
    let Some(first) = images.first() else {
        return Vec::new();
    };
    let labels_dir = label_path_for(first)
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_default();
    let labels_dir = std::path::absolute(&labels_dir).unwrap_or(labels_dir);
    let mut h = Fnv::new();
    h.bytes(labels_dir.as_os_str().as_encoded_bytes());
    h.bytes(split.as_bytes());
    let hashed = format!("labels-{:016x}.{split}.cache", h.0);
    let safe_split: String = split
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect();
    match mode {
        CacheMode::Off => Vec::new(),
        CacheMode::Dir(d) => vec![d.join(hashed)],
        CacheMode::Auto => {
            let mut v = Vec::new();
            if let (Some(parent), Some(name)) = (labels_dir.parent(), labels_dir.file_name()) {
                // Like ultralytics' labels.cache, but one per split so splits sharing one
                // labels folder do not overwrite each other's.
                v.push(parent.join(format!("{}.{safe_split}.cache", name.to_string_lossy())));
            }
            if let Some(d) = user_cache_dir() {
                v.push(d.join("labels").join(hashed));
            }
            v
        }
    }
}

/// The cached check results when a cache file matches `key`.
pub(crate) fn load(
    split: &str,
    images: &[PathBuf],
    key: u64,
    mode: &CacheMode,
    notes: &mut Vec<String>,
) -> Option<Vec<Verified>> {
    for path in locations(split, images, mode) {
        // Through the text-file guard: a FIFO or device in the cache's place is skipped.
        let Ok(bytes) = crate::textfile::read_bytes(&path) else {
            continue;
        };
        match serde_json::from_slice::<CacheFile>(&bytes) {
            Ok(c) if c.version == VERSION && c.key == key && c.samples.len() == images.len() => {
                notes.push(format!("labels from cache {}", path.display()));
                return Some(c.samples);
            }
            Ok(_) => notes.push(format!("cache {} is stale, checking again", path.display())),
            Err(e) => notes.push(format!(
                "cache {} unreadable ({e}), checking again",
                path.display()
            )),
        }
    }
    None
}

/// True when the folder has no write bits at all: a dataset shipped read-only (like
/// ../shared) stays untouched even for root, who could write regardless.
fn read_only(dir: &Path) -> bool {
    std::fs::metadata(dir)
        .map(|m| m.permissions().readonly())
        .unwrap_or(false)
}

/// Writes the cache to the first location that takes it.
pub(crate) fn store(
    split: &str,
    images: &[PathBuf],
    key: u64,
    samples: &[Verified],
    mode: &CacheMode,
    notes: &mut Vec<String>,
) {
    let locs = locations(split, images, mode);
    if locs.is_empty() {
        return;
    }
    let body = match serde_json::to_vec(&CacheFile {
        version: VERSION,
        key,
        samples: samples.to_vec(),
    }) {
        Ok(b) => b,
        Err(e) => {
            notes.push(format!("label cache not written: {e}"));
            return;
        }
    };
    let mut why = Vec::new();
    for path in locs {
        let dir = path.parent().unwrap_or(Path::new("."));
        if dir.exists() && read_only(dir) {
            why.push(format!("{} is read-only", dir.display()));
            continue;
        }
        if let Err(e) = std::fs::create_dir_all(dir) {
            why.push(format!("{}: {e}", dir.display()));
            continue;
        }
        // Durable and atomic: a crash leaves the old cache or the new one, never half of one.
        match write_atomic(&path, &body) {
            Ok(()) => {
                notes.push(format!("label cache written to {}", path.display()));
                return;
            }
            Err(e) => why.push(e.to_string()),
        }
    }
    notes.push(format!("label cache not written ({})", why.join("; ")));
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn read_only_dataset_dir_falls_back() {
        let d = crate::testutil::tmpdir("rocache");
        let ro = d.join("ds");
        std::fs::create_dir_all(ro.join("labels")).unwrap();
        let images = vec![ro.join("images/a.jpg")];
        let writable = std::fs::metadata(&ro).unwrap().permissions();
        let mut perm = writable.clone();
        perm.set_readonly(true);
        std::fs::set_permissions(&ro, perm).unwrap();
        // Auto mode's first location is inside the read-only folder: never written there.
        let locs = locations("train", &images, &CacheMode::Auto);
        assert_eq!(
            locs[0],
            std::path::absolute(ro.join("labels.train.cache")).unwrap()
        );
        let mut notes = Vec::new();
        store("train", &images, 1, &[], &CacheMode::Auto, &mut notes);
        assert!(!locs[0].exists(), "{notes:?}");
        assert!(
            notes
                .iter()
                .any(|n| n.contains("read-only") || n.contains("written to")),
            "{notes:?}"
        );
        std::fs::set_permissions(&ro, writable).unwrap();
        // A writable folder takes it, and the key must match to be used.
        let mut notes = Vec::new();
        let one = Verified {
            image: images[0].clone(),
            size: (5, 5),
            labels: vec![],
            status: crate::check::Status::Background,
            fixed: false,
            issues: vec![],
        };
        store("train", &images, 7, &[one], &CacheMode::Auto, &mut notes);
        assert!(locs[0].exists(), "{notes:?}");
        assert!(load("train", &images, 7, &CacheMode::Auto, &mut notes).is_some());
        assert!(load("train", &images, 8, &CacheMode::Auto, &mut notes).is_none());
        let _ = std::fs::remove_dir_all(&d);
    }
}
