//! The `events` artifact: one row per SHRP2 event, written by `rhp-ingest shrp2` beside the
//! `tracks` file of the same input file, for analysts and for the features stage (scenario
//! label, event window, impact time).
//!
//! Store layout: `store/tracks/SHRP2/events/<category>[_k].parquet`, one per SHRP2 input file
//! (a category, or one `_k` chunk of SafeBaseline), rows sorted by `recording`. Times are on the
//! event's own clock: seconds since the event's first ego sample, like `tracks.t`.
use crate::artifact::{Artifact, col};
use arrow::datatypes::{DataType, Schema};
use std::sync::Arc;

/// Version of the `events` schema.
pub const EVENTS_VERSION: u32 = 1;

/// The `events` artifact.
pub fn events() -> Artifact {
    use DataType::*;
    Artifact {
        name: "events",
        version: EVENTS_VERSION,
        columns: vec![
            col("dataset", Utf8, false, "", "source dataset (`SHRP2`)"),
            col(
                "recording",
                Utf8,
                false,
                "",
                "the event id as text: the `recording` of this event's `tracks` rows",
            ),
            col("event_id", Int64, false, "", "SHRP2 event id"),
            col(
                "category",
                Utf8,
                false,
                "",
                "the release's event category as written (`Crash`, `NearCrash`, `SafeBaseline`, ...)",
            ),
            col(
                "scenario",
                Utf8,
                false,
                "",
                "scenario label: `crash`, `near_crash` or `safe`",
            ),
            col(
                "source_file",
                Utf8,
                false,
                "",
                "the raw ego file the event came from, relative to the release folder",
            ),
            col(
                "ego_length",
                Float64,
                false,
                "m",
                "ego vehicle length (metadata)",
            ),
            col(
                "ego_width",
                Float64,
                false,
                "m",
                "ego vehicle width (metadata)",
            ),
            col(
                "num_samples",
                Int64,
                false,
                "",
                "ego samples of the event at the source rate (10 Hz)",
            ),
            col(
                "duration",
                Float64,
                false,
                "s",
                "time from the first to the last ego sample",
            ),
            col(
                "num_objects",
                Int64,
                false,
                "",
                "surrounding objects (distinct target_id) of the event",
            ),
            col(
                "event_start",
                Float64,
                true,
                "s",
                "first ego sample with the `event` flag set; null when the flag is never set",
            ),
            col(
                "event_end",
                Float64,
                true,
                "s",
                "last ego sample with the `event` flag set; null when the flag is never set",
            ),
            col(
                "impact",
                Float64,
                true,
                "s",
                "impact time from the metadata (`impact_timestamp`); null where unknown",
            ),
            col(
                "target_id",
                Int64,
                true,
                "",
                "the event's principal other vehicle (metadata `target_id`); null where unknown",
            ),
            col(
                "timestamp_start",
                Int64,
                false,
                "ms",
                "raw `timestamp` of the event's first ego sample (t = 0)",
            ),
        ],
    }
}

/// The Arrow schema of `events`.
pub fn events_schema() -> Arc<Schema> {
    Arc::new(events().schema())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn columns_are_documented_unique_and_tagged() {
        let a = events();
        let mut names: Vec<_> = a.columns.iter().map(|c| c.name).collect();
        assert!(a.columns.iter().all(|c| !c.doc.is_empty()));
        names.sort();
        names.dedup();
        assert_eq!(names.len(), a.columns.len());
        assert_eq!(events_schema().metadata()["rhp.schema"], "events/1");
    }
}
