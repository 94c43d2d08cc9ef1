//! [`TrackError`]: why a tracker could not be built.

/// Why a tracker could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TrackError {
    /// A [`crate::TrackerConfig`] field out of its range.
    #[error("tracker config: {field} = {value} {why}")]
    Config {
        /// The field, as in TOML (`three_d.max_dist`).
        field: &'static str,
        /// Its value.
        value: f64,
        /// The range it must be in.
        why: &'static str,
    },
}
