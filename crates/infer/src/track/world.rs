//! Where each detection of a sequence is in the world (`predict --track --poses`): a
//! sequence's `poses.json` (the synthetic row's [`SequencePoses`]: per frame the
//! camera-to-world pose, its aligned depth map and the intrinsics) turns a box into the
//! fruit's centre in world metres, so the tracker's 3D term
//! ([`citrus_track::Track3dConfig`]) can pair a fruit by where it is, not only where its
//! box was.
//!
//! A box's centre comes from the robot's own localization ([`localize`]: the median depth
//! around the box centre plus the radius formula), then `p_world = R p_cam + t`. A box
//! whose depth is missing (sky, a hole) keeps no position and is tracked by its box alone.

use std::path::{Path, PathBuf};

use citrus_core::Detection;
use citrus_core::camera::Intrinsics;
use citrus_core::fs::{read_input, read_input_string};
use citrus_data::synth::v2::SequencePoses;
use citrus_robot::localization::{DepthImage, LocalizerConfig, localize, validate_intrinsics};
use citrus_robot::realsense::extrinsics::Extrinsics;
use citrus_robot::realsense::msgs::decode_depth_png;
use citrus_track::View;

use crate::error::InferError;

/// Largest `poses.json` read (100,000 frames of about 600 bytes each).
pub const MAX_POSES_BYTES: u64 = 64 << 20;

/// Largest depth map file read.
pub const MAX_DEPTH_BYTES: u64 = 256 << 20;

/// Farthest camera centre from the world origin accepted, metres (a row is at most a few
/// kilometres; a unit slip to millimetres is not).
pub const MAX_CAMERA_OFFSET_M: f64 = 100_000.0;

/// Farthest depth a box is placed at, mm (the D435i's range).
pub const MAX_ROW_DEPTH_MM: f64 = 10_000.0;

/// A sequence's camera geometry, checked: every frame's pose is a rigid transform, the
/// intrinsics are a camera's, frames are numbered 1, 2, ...
#[derive(Debug, Clone)]
pub struct SequenceWorld {
    /// `poses.json`, for messages.
    path: PathBuf,
    /// Its folder: the frames' depth paths are relative to it.
    dir: PathBuf,
    poses: SequencePoses,
}

/// A sequence whose poses are unusable: `poses.json` and why.
fn invalid(path: &Path, why: String) -> InferError {
    InferError::Poses {
        path: path.to_path_buf(),
        why,
    }
}

impl SequenceWorld {
    /// Reads and checks `poses.json` at `path`.
    pub fn open(path: &Path) -> Result<Self, InferError> {
        let text = read_input_string(path, MAX_POSES_BYTES)?;
        let poses: SequencePoses =
            serde_json::from_str(&text).map_err(|e| invalid(path, e.to_string()))?;
        validate_intrinsics(&poses.intrinsics, "intrinsics.")
            .map_err(|e| invalid(path, e.to_string()))?;
        if poses.frames.is_empty() {
            return Err(invalid(path, "no frames".into()));
        }
        for (k, f) in poses.frames.iter().enumerate() {
            let at = |why: String| invalid(path, format!("frame {}: {why}", k + 1));
            if f.frame != k + 1 {
                return Err(at(format!("numbered {} (frames run 1, 2, ...)", f.frame)));
            }
            if f.intrinsics != poses.intrinsics {
                return Err(at("intrinsics differ from the sequence's".into()));
            }
            let r = f.rotation;
            let rigid = Extrinsics {
                // Column-major, as librealsense's.
                rotation: [
                    r[0][0], r[1][0], r[2][0], r[0][1], r[1][1], r[2][1], r[0][2], r[1][2], r[2][2],
                ],
                translation_m: [0.0; 3],
            };
            rigid.validate().map_err(|e| at(e.to_string()))?;
            let t = f.translation;
            let norm = (t[0] * t[0] + t[1] * t[1] + t[2] * t[2]).sqrt();
            if !(norm <= MAX_CAMERA_OFFSET_M) {
                return Err(at(format!(
                    "translation {t:?} is not within {MAX_CAMERA_OFFSET_M} m of the origin"
                )));
            }
        }
        Ok(Self {
            path: path.to_path_buf(),
            dir: path.parent().map_or_else(PathBuf::new, Path::to_path_buf),
            poses,
        })
    }

    /// Frames the poses cover.
    pub fn frames(&self) -> usize {
        self.poses.frames.len()
    }

    /// The camera of every frame.
    pub fn intrinsics(&self) -> &Intrinsics {
        &self.poses.intrinsics
    }

    /// Checks that `images` are the sequence's frames: as many, and image `k` has the file
    /// name pose `k` records (a folder listed in another order, or another sequence's
    /// poses, would give every box a wrong position).
    pub fn check_images(&self, images: &[PathBuf]) -> Result<(), InferError> {
        if images.len() != self.frames() {
            return Err(invalid(
                &self.path,
                format!(
                    "{} frames, but the source has {} images",
                    self.frames(),
                    images.len()
                ),
            ));
        }
        for (p, f) in images.iter().zip(&self.poses.frames) {
            let want = Path::new(&f.image).file_name();
            if p.file_name() != want {
                return Err(invalid(
                    &self.path,
                    format!(
                        "frame {} is {} but the source's image {} is {}",
                        f.frame,
                        f.image,
                        f.frame,
                        p.display()
                    ),
                ));
            }
        }
        Ok(())
    }

    /// Frame `frame`'s aligned depth map (read, decoded, the camera's size).
    pub fn depth(&self, frame: u64) -> Result<DepthImage, InferError> {
        let f = self.pose(frame)?;
        let path = self.dir.join(&f.depth);
        let k = &self.poses.intrinsics;
        let bytes = read_input(&path, MAX_DEPTH_BYTES)?;
        let depth =
            decode_depth_png(&bytes, (k.width, k.height)).map_err(|e| InferError::Depth {
                frame,
                path: path.clone(),
                why: e.to_string(),
            })?;
        if (depth.width(), depth.height()) != (k.width, k.height) {
            return Err(InferError::Depth {
                frame,
                path,
                why: format!(
                    "{}x{}, the camera's is {}x{}",
                    depth.width(),
                    depth.height(),
                    k.width,
                    k.height
                ),
            });
        }
        Ok(depth)
    }

    fn pose(&self, frame: u64) -> Result<&citrus_data::synth::v2::FramePose, InferError> {
        (frame as usize)
            .checked_sub(1)
            .and_then(|k| self.poses.frames.get(k))
            .ok_or_else(|| {
                invalid(
                    &self.path,
                    format!("no pose for frame {frame} ({} frames)", self.frames()),
                )
            })
    }

    /// The camera's centre in the world at frame `frame` (metres), `None` past the poses.
    pub fn camera_centre(&self, frame: u64) -> Option<[f64; 3]> {
        self.pose(frame).ok().map(|f| f.translation)
    }

    /// Frame `frame`'s camera for the tracker, `None` past the poses.
    pub fn view(&self, frame: u64) -> Option<View> {
        self.pose(frame).ok().map(|f| View {
            rotation: f.rotation,
            translation: f.translation,
            intrinsics: self.poses.intrinsics,
        })
    }

    /// The world position (metres) of each detection of frame `frame`, `None` where its
    /// box has no valid depth (or lies outside the image).
    pub fn positions(
        &self,
        frame: u64,
        dets: &[Detection],
    ) -> Result<Vec<Option<[f64; 3]>>, InferError> {
        let depth = self.depth(frame)?;
        let f = self.pose(frame)?;
        let k = &self.poses.intrinsics;
        Ok(place(dets, &depth, k, Some((&f.rotation, &f.translation))))
    }
}

/// Each detection's fruit centre from `depth` (aligned to the colour image, in `k`'s depth
/// units) by the robot's localization out to [`MAX_ROW_DEPTH_MM`]: in the world (metres)
/// through `pose` (`R`, `t` of `p_world = R p_cam + t`), else in the camera frame (metres).
/// `None` where a box has no valid depth or lies outside the image.
pub fn place(
    dets: &[Detection],
    depth: &DepthImage,
    k: &Intrinsics,
    pose: Option<(&[[f64; 3]; 3], &[f64; 3])>,
) -> Vec<Option<[f64; 3]>> {
    let localizer = row_localizer();
    dets.iter()
        .map(|d| {
            let b = d.bbox.map(f64::from);
            let loc = localize(b, depth, k, &localizer).ok()?;
            let c = loc.centre_mm.map(|v| v / 1000.0);
            Some(match pose {
                Some((r, t)) => {
                    std::array::from_fn(|i| r[i][0] * c[0] + r[i][1] * c[1] + r[i][2] * c[2] + t[i])
                }
                None => c,
            })
        })
        .collect()
}

/// The robot's depth lookup, out to the D435i's range: a row's far fruit count too, where
/// the arm reaches only 3 m.
pub fn row_localizer() -> LocalizerConfig {
    LocalizerConfig {
        max_depth_mm: MAX_ROW_DEPTH_MM,
        ..LocalizerConfig::default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use citrus_data::synth::v2::FramePose;

    const K: Intrinsics = Intrinsics {
        width: 64,
        height: 48,
        fx: 60.0,
        fy: 60.0,
        cx: 32.0,
        cy: 24.0,
        depth_scale: 0.001,
    };

    fn pose(frame: usize, x: f64) -> FramePose {
        FramePose {
            frame,
            image: format!("images/{frame:06}.jpg"),
            depth: format!("depth/{frame:06}.png"),
            // The identity: the camera's axes are the world's.
            rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            translation: [x, 0.0, 0.0],
            intrinsics: K,
        }
    }

    fn write_seq(dir: &Path, poses: &SequencePoses, depth_mm: u16) -> PathBuf {
        std::fs::create_dir_all(dir.join("depth")).unwrap();
        for f in &poses.frames {
            let img: image::ImageBuffer<image::Luma<u16>, Vec<u16>> =
                image::ImageBuffer::from_pixel(K.width, K.height, image::Luma([depth_mm]));
            img.save(dir.join(&f.depth)).unwrap();
        }
        let p = dir.join("poses.json");
        std::fs::write(&p, serde_json::to_string(poses).unwrap()).unwrap();
        p
    }

    fn poses(frames: Vec<FramePose>) -> SequencePoses {
        SequencePoses {
            convention: "test".into(),
            fps: 4.0,
            step_m: 0.1,
            intrinsics: K,
            frames,
        }
    }

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("citrus-world-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn a_box_is_placed_by_depth_radius_and_pose() {
        let d = tmp("place");
        let p = write_seq(&d, &poses(vec![pose(1, 0.0), pose(2, 0.5)]), 1000);
        let w = SequenceWorld::open(&p).unwrap();
        // A 6 px box centred on the principal point at a flat 1 m: radius
        // 1000 * 6 / (120 - 6) mm, centre straight ahead at 1 m + r.
        let det = Detection {
            bbox: [29.0, 21.0, 35.0, 27.0],
            score: 0.9,
            class: 0,
        };
        let r = 6.0 / 114.0;
        for (frame, x) in [(1, 0.0), (2, 0.5)] {
            let pos = w.positions(frame, &[det]).unwrap()[0].unwrap();
            for (got, want) in pos.iter().zip([x, 0.0, 1.0 + r]) {
                assert!((got - want).abs() < 1e-9, "frame {frame}: {pos:?}");
            }
        }
        let images: Vec<PathBuf> = ["a/000001.jpg", "a/000002.jpg"].map(PathBuf::from).into();
        w.check_images(&images).unwrap();
        let e = w.check_images(&images[..1]).unwrap_err().to_string();
        assert!(e.contains("poses.json") && e.contains("1 images"), "{e}");
        let swapped = [images[1].clone(), images[0].clone()];
        let e = w.check_images(&swapped).unwrap_err().to_string();
        assert!(e.contains("frame 1"), "{e}");
        let e = w.positions(3, &[det]).unwrap_err().to_string();
        assert!(e.contains("no pose for frame 3"), "{e}");
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn no_depth_is_no_position_and_bad_poses_are_refused() {
        let d = tmp("bad");
        let p = write_seq(&d, &poses(vec![pose(1, 0.0)]), 0);
        let w = SequenceWorld::open(&p).unwrap();
        let det = Detection {
            bbox: [10.0, 10.0, 20.0, 20.0],
            score: 0.9,
            class: 0,
        };
        assert_eq!(w.positions(1, &[det]).unwrap(), vec![None]);
        let mut mirrored = pose(1, 0.0);
        mirrored.rotation[0][0] = -1.0;
        let mut far = pose(1, 0.0);
        far.translation[0] = 1e300;
        let mut numbered = pose(1, 0.0);
        numbered.frame = 2;
        for (bad, want) in [
            (mirrored, "mirrored"),
            (far, "within"),
            (numbered, "numbered 2"),
        ] {
            let p = write_seq(&d, &poses(vec![bad]), 1000);
            let e = SequenceWorld::open(&p).unwrap_err().to_string();
            assert!(e.contains("poses.json") && e.contains(want), "{e}");
        }
        // A depth map of another size than the camera's.
        let p = write_seq(&d, &poses(vec![pose(1, 0.0)]), 1000);
        let small: image::ImageBuffer<image::Luma<u16>, Vec<u16>> =
            image::ImageBuffer::from_pixel(8, 8, image::Luma([1000]));
        small.save(d.join("depth/000001.png")).unwrap();
        let w = SequenceWorld::open(&p).unwrap();
        let e = w.positions(1, &[det]).unwrap_err().to_string();
        assert!(e.contains("000001.png") && e.contains("8x8"), "{e}");
        let _ = std::fs::remove_dir_all(&d);
    }
}
