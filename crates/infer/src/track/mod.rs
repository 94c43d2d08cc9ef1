//! Tracking through an image sequence (`predict --track`): image `k` of the sequence is
//! frame `k` (from 1), its detections go to a [`citrus_track::Tracker`], and what comes
//! out is a [`TrackRun`]: one [`TrackRow`] per tracked box per frame (MOT Challenge rows,
//! [`TrackRun::mot_text`]), the per-track summaries and the count.
//!
//! A sequence cannot skip a frame (the frame numbers after it would shift and the tracker's
//! motion model would see a jump), so an unreadable or empty image stops the run with an
//! error naming it, unlike `predict` on single images.
//!
//! [`track_sequence`] runs a whole sequence; [`SequenceTracker`] is the same one frame at a
//! time, for callers whose detections come from elsewhere. With a sequence's poses and
//! depth ([`world::SequenceWorld`]) each detection also gets its world position, and the
//! tracker its 3D term.

pub mod world;

use std::path::{Path, PathBuf};

use citrus_core::Detection;
use citrus_core::fs::read_input_string;
use citrus_data::imageio::open_rgb;
use citrus_track::{Det, TrackOut, TrackSummary, Tracker, TrackerConfig, View, join_fragments};
use image::RgbImage;
use serde::Serialize;

use crate::error::InferError;
use crate::tiling::{ImageDetector, TileConfig, detect_image};
use world::SequenceWorld;

/// Largest `--track-config` file read.
pub const MAX_TRACK_CONFIG_BYTES: u64 = 1 << 20;

/// The error a frame callback of [`track_sequence`] may return.
pub type FrameCallbackError = Box<dyn std::error::Error + Send + Sync>;

/// A tracker config from a TOML file: a table naming only the fields it changes (the rest
/// are [`TrackerConfig::default`]), checked by [`TrackerConfig::validate`].
pub fn read_tracker_config(path: &Path) -> Result<TrackerConfig, InferError> {
    let text = read_input_string(path, MAX_TRACK_CONFIG_BYTES)?;
    let cfg: TrackerConfig =
        toml::from_str(&text).map_err(|source| InferError::TrackConfigParse {
            path: path.to_path_buf(),
            source,
        })?;
    cfg.validate()
        .map_err(|source| InferError::TrackConfigValue {
            path: path.to_path_buf(),
            source,
        })?;
    Ok(cfg)
}

/// One tracked box of one frame: a row of `tracks.txt`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackRow {
    /// The frame (from 1).
    pub frame: u64,
    /// What the tracker returned for it, with the box of the detection it took (xyxy
    /// pixels).
    pub track: TrackOut,
}

impl TrackRow {
    /// The MOT Challenge line, `frame,id,x,y,w,h,score,-1,-1,-1` (top-left corner and
    /// size in pixels; no newline).
    pub fn mot_line(&self) -> String {
        let [x1, y1, x2, y2] = self.track.bbox;
        format!(
            "{},{},{},{},{},{},{},-1,-1,-1",
            self.frame,
            self.track.id,
            x1,
            y1,
            x2 - x1,
            y2 - y1,
            self.track.score
        )
    }
}

/// A whole tracked sequence.
#[derive(Debug, Clone)]
pub struct TrackRun {
    /// Frames seen (the sequence's length).
    pub frames: u64,
    /// The frames' images, in frame order (frame `k` is `paths[k - 1]`).
    pub paths: Vec<PathBuf>,
    /// Every tracked box, by frame, then by id within a frame.
    pub rows: Vec<TrackRow>,
    /// Every detection given to the tracker with its frame, in order.
    pub inputs: Vec<(u64, Detection)>,
    /// Every confirmed track, by id.
    pub summaries: Vec<TrackSummary>,
    /// The fruit: the tracks, those of one fruit joined by position
    /// ([`citrus_track::join_fragments`] at `three_d.join_dist`; the tracks themselves
    /// without positions or with the 3D term off), by first frame.
    pub fruit: Vec<TrackSummary>,
    /// Detections given to the tracker, all frames together.
    pub detections: usize,
    /// Of these, the ones given with a world position.
    pub located: usize,
    /// Of these, the ones the tracker ignored (a non-finite or empty box).
    pub invalid_detections: u64,
}

/// `count.json`: the tracks and the fruit counted.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CountReport {
    /// Every confirmed track.
    pub tracks: usize,
    /// Fruit (tracks, one fruit's joined by position) seen in at least `min_hits` frames:
    /// the fruit count.
    pub counted: usize,
    /// Frames in the sequence.
    pub frames: u64,
    /// The threshold of `counted`.
    pub min_hits: u32,
    /// Detections over all frames.
    pub detections: usize,
    /// Of these, the ones with a world position (0 without `--poses`).
    pub located: usize,
    /// Tracked boxes over all frames (the rows of `tracks.txt`).
    pub tracked_boxes: usize,
}

/// One track in `tracks.json`: its summary, its class name and the image of its best box.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrackEntry {
    /// The tracker's summary (first and last frame, frames seen, best box and score, ...).
    #[serde(flatten)]
    pub summary: TrackSummary,
    /// The name of its class.
    pub name: String,
    /// The image of frame `best_frame`.
    pub best_image: String,
}

/// `tracks.json`: the per-track summaries with the tracker's settings.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TracksReport {
    /// Frames in the sequence.
    pub frames: u64,
    /// The settings the tracker ran with.
    pub tracker: TrackerConfig,
    /// Every confirmed track, by id.
    pub tracks: Vec<TrackEntry>,
}

impl TrackRun {
    /// Fruit seen in at least `min_hits` frames ([`citrus_track::count`] of
    /// [`Self::fruit`]).
    pub fn count(&self, min_hits: u32) -> usize {
        citrus_track::count(&self.fruit, min_hits)
    }

    /// `tracks.txt`: one [`TrackRow::mot_line`] per row, each ended by a newline.
    pub fn mot_text(&self) -> String {
        let mut s = String::with_capacity(self.rows.len() * 48);
        for r in &self.rows {
            s.push_str(&r.mot_line());
            s.push('\n');
        }
        s
    }

    /// `detections.txt`: the tracker's input as MOT Challenge detections
    /// (`frame,-1,x,y,w,h,score,-1,-1,-1`), so another tracker can be fed the same boxes.
    pub fn det_text(&self) -> String {
        let mut s = String::with_capacity(self.inputs.len() * 40);
        for (frame, d) in &self.inputs {
            let [x1, y1, x2, y2] = d.bbox;
            let (w, h) = (x2 - x1, y2 - y1);
            s.push_str(&format!(
                "{frame},-1,{x1},{y1},{w},{h},{},-1,-1,-1\n",
                d.score
            ));
        }
        s
    }

    /// `count.json`'s content.
    pub fn count_report(&self, min_hits: u32) -> CountReport {
        CountReport {
            tracks: self.summaries.len(),
            counted: self.count(min_hits),
            frames: self.frames,
            min_hits,
            detections: self.detections,
            located: self.located,
            tracked_boxes: self.rows.len(),
        }
    }

    /// `tracks.json`'s content; `name(class)` names a class.
    pub fn tracks_report(
        &self,
        tracker: &TrackerConfig,
        name: impl Fn(usize) -> String,
    ) -> TracksReport {
        let image = |frame: u64| {
            (frame as usize)
                .checked_sub(1)
                .and_then(|k| self.paths.get(k))
                .map_or_else(String::new, |p| p.display().to_string())
        };
        TracksReport {
            frames: self.frames,
            tracker: tracker.clone(),
            tracks: self
                .summaries
                .iter()
                .map(|s| TrackEntry {
                    summary: s.clone(),
                    name: name(s.class),
                    best_image: image(s.best_frame),
                })
                .collect(),
        }
    }
}

/// One frame as the tracker left it, what [`track_sequence`]'s callback sees.
#[derive(Debug, Clone, Copy)]
pub struct TrackedFrame<'a> {
    /// The frame (from 1).
    pub frame: u64,
    /// Its image file.
    pub path: &'a Path,
    /// Its pixels.
    pub image: &'a RgbImage,
    /// Its detections, as the detector returned them.
    pub detections: &'a [Detection],
    /// The confirmed tracks that took one of them, by id.
    pub tracks: &'a [TrackOut],
}

/// A [`Tracker`] fed one frame's detections at a time, keeping the rows of a [`TrackRun`].
#[derive(Debug, Clone)]
pub struct SequenceTracker {
    tracker: Tracker,
    paths: Vec<PathBuf>,
    rows: Vec<TrackRow>,
    inputs: Vec<(u64, Detection)>,
    located: usize,
}

impl SequenceTracker {
    /// A tracker with `cfg` (checked by [`TrackerConfig::validate`]).
    pub fn new(cfg: TrackerConfig) -> Result<Self, InferError> {
        Ok(Self {
            tracker: Tracker::new(cfg)?,
            paths: Vec::new(),
            rows: Vec::new(),
            inputs: Vec::new(),
            located: 0,
        })
    }

    /// The settings in use.
    pub fn config(&self) -> &TrackerConfig {
        self.tracker.config()
    }

    /// The next frame, from image `path` with detections `dets` (a frame with none is
    /// still a frame): the confirmed tracks that took a detection, by id.
    pub fn push(&mut self, path: &Path, dets: &[Detection]) -> Vec<TrackOut> {
        self.push_located(path, dets, &[], None)
    }

    /// [`Self::push`] with each detection's world position, metres (`pos[i]` is
    /// `dets[i]`'s; `None`, or a slice shorter than `dets`, leaves a detection without), and
    /// the frame's camera when known ([`Tracker::update_in_view`]).
    pub fn push_located(
        &mut self,
        path: &Path,
        dets: &[Detection],
        pos: &[Option<[f64; 3]>],
        view: Option<&View>,
    ) -> Vec<TrackOut> {
        let input: Vec<Det> = dets
            .iter()
            .enumerate()
            .map(|(i, d)| Det {
                bbox: d.bbox,
                score: d.score,
                class: d.class,
                pos: pos.get(i).copied().flatten(),
            })
            .collect();
        self.located += input.iter().filter(|d| d.pos.is_some()).count();
        let mut out = self.tracker.update_in_view(&input, view);
        out.sort_by_key(|t| t.id);
        // A row is the box the track took this frame, not the Kalman filter's: the filter
        // lags a fruit that moves about its own size per frame, and what the row says is
        // which fruit that detection is.
        for t in &mut out {
            if let Some(d) = dets.get(t.det_index) {
                t.bbox = d.bbox;
            }
        }
        let frame = self.tracker.frame();
        self.rows
            .extend(out.iter().map(|&track| TrackRow { frame, track }));
        self.paths.push(path.to_path_buf());
        self.inputs.extend(dets.iter().map(|&d| (frame, d)));
        out
    }

    /// Frames pushed so far.
    pub fn frame(&self) -> u64 {
        self.tracker.frame()
    }

    /// The run so far.
    pub fn finish(self) -> TrackRun {
        let summaries = self.tracker.summaries();
        let td = &self.tracker.config().three_d;
        let fruit = if td.enabled && td.join_dist > 0.0 {
            join_fragments(&summaries, td.join_dist)
        } else {
            summaries.clone()
        };
        TrackRun {
            frames: self.tracker.frame(),
            summaries,
            fruit,
            invalid_detections: self.tracker.invalid_detections(),
            paths: self.paths,
            rows: self.rows,
            detections: self.inputs.len(),
            inputs: self.inputs,
            located: self.located,
        }
    }
}

/// Frame `frame`'s image: decoded (the one guarded decode), not empty.
pub fn read_frame(path: &Path, frame: u64) -> Result<RgbImage, InferError> {
    let img = open_rgb(path).map_err(|source| InferError::FrameRead { frame, source })?;
    if img.width() == 0 || img.height() == 0 {
        return Err(InferError::EmptyFrame {
            frame,
            path: path.to_path_buf(),
        });
    }
    Ok(img)
}

/// Tracks the images `paths` as frames 1, 2, ... in that order: each read ([`read_frame`]),
/// detected by `det` (whole, or in tiles with `tile`), its boxes given to a tracker with
/// `cfg` (each with its world position when `world` gives the sequence's poses and depth;
/// its frames are checked against `paths` first), then shown to `on_frame` (progress,
/// drawing; its error stops the run).
pub fn track_sequence(
    det: &mut dyn ImageDetector,
    tile: Option<&TileConfig>,
    paths: &[PathBuf],
    cfg: TrackerConfig,
    world: Option<&SequenceWorld>,
    mut on_frame: impl FnMut(&TrackedFrame<'_>) -> Result<(), FrameCallbackError>,
) -> Result<TrackRun, InferError> {
    if let Some(w) = world {
        w.check_images(paths)?;
    }
    let mut seq = SequenceTracker::new(cfg)?;
    for path in paths {
        let frame = seq.frame() + 1;
        let image = read_frame(path, frame)?;
        let detections = detect_image(det, &image, tile)?;
        let pos = match world {
            Some(w) => {
                let k = w.intrinsics();
                if (image.width(), image.height()) != (k.width, k.height) {
                    return Err(InferError::Poses {
                        path: path.clone(),
                        why: format!(
                            "frame {frame} is {}x{}, the poses' camera {}x{}",
                            image.width(),
                            image.height(),
                            k.width,
                            k.height
                        ),
                    });
                }
                w.positions(frame, &detections)?
            }
            None => Vec::new(),
        };
        let view = world.and_then(|w| w.view(frame));
        let tracks = seq.push_located(path, &detections, &pos, view.as_ref());
        let shown = TrackedFrame {
            frame,
            path,
            image: &image,
            detections: &detections,
            tracks: &tracks,
        };
        on_frame(&shown).map_err(|source| InferError::FrameCallback {
            frame,
            path: path.clone(),
            source,
        })?;
    }
    Ok(seq.finish())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn det(x: f32, score: f32) -> Detection {
        Detection {
            bbox: [x, 10.0, x + 30.0, 40.0],
            score,
            class: 0,
        }
    }

    #[test]
    fn rows_are_mot_lines_by_frame_then_id() {
        let mut seq = SequenceTracker::new(TrackerConfig::default()).unwrap();
        for f in 0..4 {
            let x = 2.0 * f as f32;
            // The second fruit first in the list: rows still come by id.
            seq.push(Path::new("f.png"), &[det(x + 100.0, 0.8), det(x, 0.9)]);
        }
        let run = seq.finish();
        assert_eq!((run.frames, run.rows.len(), run.detections), (4, 8, 8));
        let text = run.mot_text();
        let first: Vec<&str> = text.lines().take(2).collect();
        assert_eq!(
            first,
            [
                "1,1,100,10,30,30,0.8,-1,-1,-1",
                "1,2,0,10,30,30,0.9,-1,-1,-1"
            ]
        );
        for pair in run.rows.windows(2) {
            let key = |r: &TrackRow| (r.frame, r.track.id);
            assert!(key(&pair[0]) < key(&pair[1]));
        }
        let c = run.count_report(3);
        assert_eq!((c.tracks, c.counted, c.tracked_boxes), (2, 2, 8));
        assert_eq!(run.count_report(5).counted, 0);
        let r = run.tracks_report(&TrackerConfig::default(), |c| format!("class{c}"));
        assert_eq!(r.tracks[0].name, "class0");
        assert_eq!(r.tracks[0].best_image, "f.png");
        let v = serde_json::to_value(&r).unwrap();
        assert_eq!(v["tracks"][1]["first_frame"], 1);
        assert_eq!(v["tracks"][1]["frames_seen"], 4);
    }

    #[test]
    fn tracker_config_files_are_checked() {
        let d = std::env::temp_dir().join(format!("citrus-track-cfg-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        let good = d.join("good.toml");
        std::fs::write(&good, "track_buffer = 60\n[three_d]\nenabled = false\n").unwrap();
        let c = read_tracker_config(&good).unwrap();
        assert_eq!((c.track_buffer, c.three_d.enabled), (60, false));
        let typo = d.join("typo.toml");
        std::fs::write(&typo, "trak_buffer = 60\n").unwrap();
        let e = read_tracker_config(&typo).unwrap_err().to_string();
        assert!(e.contains("typo.toml") && e.contains("trak_buffer"), "{e}");
        let range = d.join("range.toml");
        std::fs::write(&range, "match_thresh = -1.0\n").unwrap();
        let e = read_tracker_config(&range).unwrap_err().to_string();
        assert!(
            e.contains("range.toml") && e.contains("match_thresh"),
            "{e}"
        );
        let _ = std::fs::remove_dir_all(&d);
    }
}
