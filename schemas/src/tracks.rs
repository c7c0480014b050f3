//! The `tracks` artifact (one row per agent per step, road frame, 5 Hz by default) and the
//! `recordings` artifact (one row per highD recording) written by `rhp-ingest`.
//!
//! Store layout: `store/tracks/<dataset>/<recording>.parquet` and, for highD,
//! `store/tracks/highD/recordings/<recording>.parquet`. Rows of `tracks` are sorted by
//! `agent_id`, then `frame`.
use crate::artifact::{Artifact, col};
use arrow::datatypes::{DataType, Field, Schema};
use std::sync::Arc;

/// Version of the `tracks` schema.
pub const TRACKS_VERSION: u32 = 1;
/// Version of the `recordings` schema.
pub const RECORDINGS_VERSION: u32 = 1;

/// The eight neighbour-id columns of `tracks`, in highD's order (left / right are the driver's).
pub const NEIGHBOUR_ID_COLUMNS: [&str; 8] = [
    "preceding_id",
    "following_id",
    "left_preceding_id",
    "left_alongside_id",
    "left_following_id",
    "right_preceding_id",
    "right_alongside_id",
    "right_following_id",
];

/// The `tracks` artifact.
pub fn tracks() -> Artifact {
    use DataType::*;
    let mut columns = vec![
        col(
            "dataset",
            Utf8,
            false,
            "",
            "source dataset: `highD` or `SHRP2`",
        ),
        col(
            "recording",
            Utf8,
            false,
            "",
            "highD recording id (`01`..`60`); SHRP2 event id",
        ),
        col(
            "agent_id",
            Int64,
            false,
            "",
            "agent id within the recording (highD vehicle id; SHRP2: 0 is the ego, objects keep their target_id)",
        ),
        col(
            "is_ego",
            Boolean,
            false,
            "",
            "SHRP2: the instrumented vehicle; highD: false (every vehicle can be an ego)",
        ),
        col(
            "frame",
            Int64,
            false,
            "",
            "source frame number (highD: 1-based at 25 Hz; SHRP2: 0-based 10 Hz sample index on the event's clock)",
        ),
        col(
            "t",
            Float64,
            false,
            "s",
            "time since the recording's first frame",
        ),
        col(
            "road",
            Int32,
            false,
            "",
            "road the agent drives on: highD driving direction 1 or 2 (each is its own road frame); SHRP2: 0",
        ),
        col(
            "x",
            Float64,
            false,
            "m",
            "centre position along the direction of travel (road frame)",
        ),
        col(
            "y",
            Float64,
            false,
            "m",
            "centre position to the driver's left (road frame)",
        ),
        col("vx", Float64, false, "m/s", "velocity along x"),
        col("vy", Float64, false, "m/s", "velocity along y"),
        col("ax", Float64, false, "m/s^2", "acceleration along x"),
        col("ay", Float64, false, "m/s^2", "acceleration along y"),
        col(
            "heading",
            Float64,
            false,
            "rad",
            "heading from +x (highD: atan2(vy, vx), 0 below 0.1 m/s; SHRP2: psi_ekf)",
        ),
        col(
            "length",
            Float64,
            false,
            "m",
            "vehicle length (highD `width`)",
        ),
        col(
            "width",
            Float64,
            false,
            "m",
            "vehicle width (highD `height`)",
        ),
        col(
            "class",
            Utf8,
            false,
            "",
            "agent class: `car`, `truck` or `vehicle` (unknown)",
        ),
        col(
            "lane_id",
            Int32,
            true,
            "",
            "highD laneId (numbered across the whole road from the top of the image); null for SHRP2",
        ),
    ];
    for name in NEIGHBOUR_ID_COLUMNS {
        columns.push(col(
            name,
            Int64,
            true,
            "",
            "highD neighbour agent id (highD's 0 sentinel becomes null); null for SHRP2",
        ));
    }
    columns.push(col(
        "in_event",
        Boolean,
        true,
        "",
        "SHRP2: inside the crash / near-crash window (`event` flag); null for highD",
    ));
    columns.push(col(
        "length_is_default",
        Boolean,
        false,
        "",
        "the length is a documented default, not a measurement (SHRP2 objects without metadata)",
    ));
    Artifact {
        name: "tracks",
        version: TRACKS_VERSION,
        columns,
    }
}

/// The Arrow schema of `tracks`.
pub fn tracks_schema() -> Arc<Schema> {
    Arc::new(tracks().schema())
}

/// The `recordings` artifact: one row per highD recording.
pub fn recordings() -> Artifact {
    use DataType::*;
    let markings = List(Arc::new(Field::new("item", Float64, false)));
    Artifact {
        name: "recordings",
        version: RECORDINGS_VERSION,
        columns: vec![
            col("dataset", Utf8, false, "", "source dataset (`highD`)"),
            col("recording", Utf8, false, "", "recording id (`01`..`60`)"),
            col(
                "source_hz",
                Float64,
                false,
                "Hz",
                "frame rate of the raw recording",
            ),
            col(
                "hz",
                Float64,
                false,
                "Hz",
                "rate of the `tracks` rows after decimation",
            ),
            col("location_id", Int32, false, "", "highD location id"),
            col(
                "speed_limit",
                Float64,
                true,
                "m/s",
                "speed limit; null where the file says -1 (no limit)",
            ),
            col(
                "year",
                Int32,
                false,
                "",
                "year of the recording (from `MM.YYYY`)",
            ),
            col("month", Int32, false, "", "month of the recording, 1..12"),
            col("weekday", Utf8, false, "", "weekday as written (`Tue`)"),
            col("start_time", Utf8, false, "", "local start time `HH:MM`"),
            col("duration", Float64, false, "s", "length of the recording"),
            col(
                "total_driven_distance",
                Float64,
                false,
                "m",
                "distance driven by all vehicles",
            ),
            col(
                "total_driven_time",
                Float64,
                false,
                "s",
                "time driven by all vehicles",
            ),
            col(
                "num_vehicles",
                Int64,
                false,
                "",
                "vehicles in the recording",
            ),
            col("num_cars", Int64, false, "", "cars in the recording"),
            col("num_trucks", Int64, false, "", "trucks in the recording"),
            col(
                "lane_markings_road1_y",
                markings.clone(),
                false,
                "m",
                "lane markings of driving direction 1 as y in that road's frame (left to right of the driver)",
            ),
            col(
                "lane_markings_road2_y",
                markings,
                false,
                "m",
                "lane markings of driving direction 2 as y in that road's frame (left to right of the driver)",
            ),
            col(
                "num_rows",
                Int64,
                false,
                "",
                "rows of this recording in `tracks`",
            ),
        ],
    }
}

/// The Arrow schema of `recordings`.
pub fn recordings_schema() -> Arc<Schema> {
    Arc::new(recordings().schema())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_column_is_documented_and_unique() {
        for a in [tracks(), recordings()] {
            let mut names: Vec<_> = a.columns.iter().map(|c| c.name).collect();
            assert!(a.columns.iter().all(|c| !c.doc.is_empty()));
            names.sort();
            names.dedup();
            assert_eq!(names.len(), a.columns.len(), "{}", a.name);
        }
        assert_eq!(tracks().columns.len(), 28);
    }
}
