//! [`TrackerConfig`]: ByteTrack's thresholds (ultralytics' `bytetrack.yaml` defaults) and the
//! 3D term ([`Track3dConfig`]). Plain serde structs: every field has a default, so a TOML
//! table names only what it changes, and [`TrackerConfig::validate`] checks the ranges.

use serde::{Deserialize, Serialize};

use crate::TrackError;

/// The tracker's settings. Defaults are ultralytics' `bytetrack.yaml`; the thresholds
/// ByteTrack hard-codes (second and unconfirmed association, duplicates) are fields here.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrackerConfig {
    /// A detection scoring at least this is "high": first association, and it may start a
    /// track. 0.25.
    pub track_high_thresh: f32,
    /// A detection scoring above this and below `track_high_thresh` is "low": it can only
    /// keep an existing track alive (the second association), never start one. 0.1.
    pub track_low_thresh: f32,
    /// An unmatched high detection starts a track when it scores at least this. 0.25.
    pub new_track_thresh: f32,
    /// Frames a lost track is kept for re-finding before it is removed. 30 (ultralytics
    /// scales it by `frame_rate / 30`; here it is frames, whatever the rate).
    pub track_buffer: u32,
    /// Gate of the first association: a pair costing `match_thresh` or more is not made.
    /// 0.8.
    pub match_thresh: f64,
    /// Gate of the second association (low detections, plain IoU cost). 0.5, as ByteTrack.
    pub second_match_thresh: f64,
    /// Gate of the association of unconfirmed tracks (seen in one frame). 0.7, as ByteTrack.
    pub unconfirmed_match_thresh: f64,
    /// Multiply the IoU by the detection's score before the first and unconfirmed
    /// associations (`fuse_score`), so a confident box wins a near tie. true.
    pub fuse_score: bool,
    /// A tracked and a lost track closer than this in IoU cost are one fruit twice: the
    /// younger is dropped. 0.15, as ByteTrack.
    pub duplicate_thresh: f64,
    /// Pair only boxes of the same class. false (ByteTrack ignores the class).
    pub class_aware: bool,
    /// The 3D term, used where a track and a detection both have a position.
    pub three_d: Track3dConfig,
}

impl Default for TrackerConfig {
    fn default() -> Self {
        Self {
            track_high_thresh: 0.25,
            track_low_thresh: 0.1,
            new_track_thresh: 0.25,
            track_buffer: 30,
            match_thresh: 0.8,
            second_match_thresh: 0.5,
            unconfirmed_match_thresh: 0.7,
            fuse_score: true,
            duplicate_thresh: 0.15,
            class_aware: false,
            three_d: Track3dConfig::default(),
        }
    }
}

/// The 3D term of the association cost. Positions are metres in one world frame (camera
/// poses applied): a static fruit then keeps its position while the camera moves, so a
/// distance says "same fruit" where the image boxes cannot (it left the view and came back,
/// or two fruit overlap in the image at different depths).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Track3dConfig {
    /// Use positions when both sides have one. true (without positions nothing changes).
    pub enabled: bool,
    /// A pair closer than this (metres) has the distance in its cost, and can be made
    /// where the boxes do not overlap at all. 0.05: a citrus fruit is 5-10 cm across, so
    /// two fruit are rarely closer, while a depth camera at 1 m places a visible fruit
    /// within a centimetre or two.
    pub max_dist: f64,
    /// A pair farther apart than this (metres) is never made, whatever its boxes: two
    /// fruit at different depths whose boxes cross. Between `max_dist` and this the
    /// positions say nothing and the boxes alone decide: a fruit half hidden by a leaf is
    /// placed at the leaf's depth (on the synthetic rows 42 % of boxes are under half
    /// visible, and 10 % of positions are off by 12 cm or more), and such a frame must not
    /// split its track. 0.5 (against 0.25 and no veto on the rows of seed 0 with true
    /// boxes: the best IDF1 at 15 frames/s, within 0.002 of the best at 4 and 30).
    pub veto_dist: f64,
    /// Weight of the distance in the cost of a pair closer than `max_dist`:
    /// `min(box_cost, (1 - w) * box_cost + w * dist / max_dist)`.
    /// 0.5: with the default gate 0.8 a box of no overlap still pairs under 3 cm (how a
    /// fruit that left the view is re-identified).
    pub weight: f64,
    /// When counting, tracks within this distance (metres) that never lived at the same
    /// time are one fruit ([`crate::join_fragments`]); 0 joins none. 0.15: chosen on the
    /// synthetic rows of seed 0 (true boxes as detections, 4, 15 and 30 frames/s) as the
    /// radius with the smallest worst count error of 0, 0.05, 0.1, 0.15, 0.2 and 0.3 m.
    pub join_dist: f64,
    /// Frames a lost track with a position is kept (instead of `track_buffer`): the fruit
    /// stays where it was, so it can be re-identified much later. 300.
    pub lost_buffer: u32,
}

impl Default for Track3dConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            max_dist: 0.05,
            veto_dist: 0.5,
            weight: 0.5,
            join_dist: 0.15,
            lost_buffer: 300,
        }
    }
}

fn check(field: &'static str, value: f64, ok: bool, why: &'static str) -> Result<(), TrackError> {
    if ok {
        Ok(())
    } else {
        Err(TrackError::Config { field, value, why })
    }
}

impl TrackerConfig {
    /// Every field in its range (NaN is out of every range).
    pub fn validate(&self) -> Result<(), TrackError> {
        let unit = |v: f64| (0.0..=1.0).contains(&v);
        let (hi, lo, new) = (
            f64::from(self.track_high_thresh),
            f64::from(self.track_low_thresh),
            f64::from(self.new_track_thresh),
        );
        check("track_high_thresh", hi, unit(hi), "must be in 0..=1")?;
        check(
            "track_low_thresh",
            lo,
            unit(lo) && lo <= hi,
            "must be in 0..=track_high_thresh",
        )?;
        check(
            "new_track_thresh",
            new,
            unit(new),
            "must be in 0..=1 (births come from high detections, so a value below \
             track_high_thresh acts as track_high_thresh)",
        )?;
        for (field, v) in [
            ("match_thresh", self.match_thresh),
            ("second_match_thresh", self.second_match_thresh),
            ("unconfirmed_match_thresh", self.unconfirmed_match_thresh),
        ] {
            check(field, v, v > 0.0 && v <= 2.0, "must be in (0, 2]")?;
        }
        check(
            "duplicate_thresh",
            self.duplicate_thresh,
            unit(self.duplicate_thresh),
            "must be in 0..=1",
        )?;
        let t = &self.three_d;
        check(
            "three_d.max_dist",
            t.max_dist,
            t.max_dist > 0.0 && t.max_dist.is_finite(),
            "must be a positive number of metres",
        )?;
        check(
            "three_d.veto_dist",
            t.veto_dist,
            t.veto_dist >= t.max_dist && t.veto_dist.is_finite(),
            "must be a number of metres, at least three_d.max_dist",
        )?;
        check(
            "three_d.join_dist",
            t.join_dist,
            t.join_dist >= 0.0 && t.join_dist.is_finite(),
            "must be a number of metres, 0 or more",
        )?;
        check(
            "three_d.weight",
            t.weight,
            (0.0..1.0).contains(&t.weight),
            "must be in 0..1",
        )?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_bytetrack_yaml_and_valid() {
        let c = TrackerConfig::default();
        c.validate().unwrap();
        assert_eq!(
            (c.track_high_thresh, c.track_low_thresh, c.new_track_thresh),
            (0.25, 0.1, 0.25)
        );
        assert_eq!(
            (c.track_buffer, c.match_thresh, c.fuse_score),
            (30, 0.8, true)
        );
    }

    #[test]
    fn toml_names_only_what_changes_and_bad_values_are_refused() {
        let c: TrackerConfig =
            toml::from_str("track_buffer = 60\n[three_d]\nmax_dist = 0.1\n").unwrap();
        assert_eq!(c.track_buffer, 60);
        assert_eq!(c.three_d.max_dist, 0.1);
        assert_eq!(c.three_d.weight, 0.5);
        assert!(toml::from_str::<TrackerConfig>("trak_buffer = 1").is_err());
        let mut bad = TrackerConfig {
            track_low_thresh: 0.5,
            ..TrackerConfig::default()
        };
        let e = bad.validate().unwrap_err().to_string();
        assert!(e.contains("track_low_thresh"), "{e}");
        bad.track_low_thresh = 0.1;
        bad.match_thresh = f64::NAN;
        assert!(bad.validate().is_err());
        bad.match_thresh = 0.8;
        bad.three_d.weight = 1.0;
        assert!(bad.validate().is_err());
    }
}
