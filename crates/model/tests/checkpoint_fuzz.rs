//! Property test of the SafeTensors checkpoint reader (issue 16): a valid checkpoint cut at
//! random lengths, with random bytes overwritten, with its header length or JSON header
//! replaced by random values, never panics and never allocates without bound; every failure
//! is an error that names the file. Seeded, a few seconds in release.

use std::path::Path;

use citrus_model::{Detector, ModelConfig, checkpoint};

/// SplitMix64: a tiny seeded generator, enough for mutations.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

fn tiny() -> Detector {
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/ac-yolo-n.toml"),
    )
    .unwrap()
    .replace("width = 0.25", "width = 0.0625");
    Detector::new(&ModelConfig::from_toml(&text).unwrap(), &Default::default())
}

/// Every reader on `bytes`: Ok or an error naming the file, never a panic.
fn read_all(path: &Path, bytes: &[u8], what: &str) {
    std::fs::write(path, bytes).unwrap();
    let name = path.file_name().unwrap().to_string_lossy().into_owned();
    let device = Default::default();
    let r = std::panic::catch_unwind(|| {
        let errors = [
            checkpoint::read_metadata(path).err().map(|e| e.to_string()),
            checkpoint::read_config(path).err().map(|e| e.to_string()),
            checkpoint::load(path, &device).err().map(|e| e.to_string()),
        ];
        let _ = checkpoint::trained_imgsz(path);
        errors
    });
    let errors = r.unwrap_or_else(|_| panic!("a reader panicked on {what}"));
    for e in errors.into_iter().flatten() {
        assert!(
            e.contains(&name),
            "{what}: error does not name the file: {e}"
        );
        assert!(
            e.len() < 2000,
            "{what}: a {}-byte message: {e:.200}",
            e.len()
        );
    }
}

#[test]
fn damaged_checkpoints_are_errors_never_panics() {
    let dir = std::env::temp_dir().join(format!("citrus-ckfuzz-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let good = dir.join("good.safetensors");
    checkpoint::save(&tiny(), &good, &[]).unwrap();
    let bytes = std::fs::read(&good).unwrap();
    let header_len = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let path = dir.join("fuzz.safetensors");
    let mut rng = Rng(0x5eed);
    for i in 0..60 {
        // Cut anywhere, the header's region more often.
        let cut = if i % 2 == 0 {
            rng.below(header_len + 8)
        } else {
            rng.below(bytes.len())
        };
        read_all(&path, &bytes[..cut], &format!("a cut at {cut}"));
    }
    for _ in 0..60 {
        let mut b = bytes.clone();
        for _ in 0..1 + rng.below(8) {
            let at = 8 + rng.below(header_len);
            b[at] = rng.next() as u8;
        }
        read_all(&path, &b, "flipped header bytes");
    }
    for _ in 0..30 {
        let mut b = bytes.clone();
        // A header length claiming anything up to 2^64: never allocated blindly.
        let claim = rng.next() >> rng.below(64);
        b[..8].copy_from_slice(&claim.to_le_bytes());
        read_all(&path, &b, &format!("header length {claim}"));
    }
    for _ in 0..30 {
        let n = rng.below(200);
        let junk: Vec<u8> = (0..n).map(|_| rng.next() as u8).collect();
        let mut b = (junk.len() as u64).to_le_bytes().to_vec();
        b.extend_from_slice(&junk);
        read_all(&path, &b, "a random header");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
