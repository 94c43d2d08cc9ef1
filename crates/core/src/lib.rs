//! citrus-core: what every other crate of the workspace shares, with no heavy dependency.
//!
//! - [`geometry`]: the one home of box geometry (IoU, IoS, areas, xyxy/xywh) and the one
//!   [`Detection`] type of decode, NMS, merging, the metrics and the robot.
//! - [`bounds`]: the bounds policy: every size-like or float input is checked against a
//!   named range, and the error names the field, the value and the range.
//! - [`camera`]: the pinhole [`camera::Intrinsics`] and a fruit's [`camera::FruitTruth`],
//!   shared by the synthetic orchard and the robot.
//! - [`tiles`]: panorama tile geometry (tile starts, the grid of tiles of an image).
//! - [`hash`]: SplitMix64's integer mix (seeds, hashed test values).
//! - [`fs`]: the one input guard (regular files only, size bounds) and the one durable,
//!   atomic write, with the output guard (never over an input or a device node).
//! - [`memory`]: the one memory budget large allocations are checked against.
//! - [`cli`]: the CLI edge: one error printer and one exit-code policy for every binary
//!   (0 ok, 1 runtime error, 2 usage error).

#![warn(missing_docs)]
#![forbid(unsafe_code)]

pub mod bounds;
pub mod camera;
pub mod cli;
pub mod fs;
pub mod geometry;
pub mod hash;
pub mod memory;
pub mod tiles;

pub use bounds::BoundsError;
pub use geometry::Detection;

/// Tells the CI log that a test skipped itself and why. libtest captures `println!` and
/// `eprintln!` of passing tests, so this writes to the process's stderr directly, where
/// `cargo test` output (and so the CI log) shows it.
pub fn skip_test(test: &str, reason: &str) {
    use std::io::Write;
    let _ = writeln!(std::io::stderr().lock(), "SKIPPED {test}: {reason}");
}
