//! What the training tests share: the tiny network and fresh temporary folders.

#![allow(dead_code)]

use std::path::PathBuf;

/// The tiny network of the training tests: AC-YOLO at width 0.125 (about 50k parameters),
/// anchors for 64-128 px inputs.
pub const TINY_MODEL: &str = r#"[model]
name = "tiny"
family = "ac-yolo"
num_classes = 1
width = 0.125
depth = 0.33
act = "mish"
backbone_act = "mish"
levels = [2, 3, 4]
anchors = [[[4.0, 4.0], [6.0, 6.0], [8.0, 8.0]], [[10.0, 10.0], [12.0, 12.0], [16.0, 16.0]], [[20.0, 20.0], [26.0, 26.0], [32.0, 32.0]]]
"#;

/// An empty folder `citrus-<suite>-<name>-<pid>` under the temp dir.
pub fn tmp_dir(suite: &str, name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("citrus-{suite}-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}
