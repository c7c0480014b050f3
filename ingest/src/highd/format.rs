//! The three highD CSV files: literal headers and column kinds (FORMATS.md).
use crate::csv::{CsvSpec, Kind};

use Kind::{Float, Int, Text};

/// `NN_recordingMeta.csv`.
pub const RECORDING_META: CsvSpec = CsvSpec {
    columns: &[
        ("id", Int),
        ("frameRate", Float),
        ("locationId", Int),
        ("speedLimit", Float),
        ("month", Text),
        ("weekDay", Text),
        ("startTime", Text),
        ("duration", Float),
        ("totalDrivenDistance", Float),
        ("totalDrivenTime", Float),
        ("numVehicles", Int),
        ("numCars", Int),
        ("numTrucks", Int),
        ("upperLaneMarkings", Text),
        ("lowerLaneMarkings", Text),
    ],
};

/// `NN_tracksMeta.csv`.
pub const TRACKS_META: CsvSpec = CsvSpec {
    columns: &[
        ("id", Int),
        ("width", Float),
        ("height", Float),
        ("initialFrame", Int),
        ("finalFrame", Int),
        ("numFrames", Int),
        ("class", Text),
        ("drivingDirection", Int),
        ("traveledDistance", Float),
        ("minXVelocity", Float),
        ("maxXVelocity", Float),
        ("meanXVelocity", Float),
        ("minDHW", Float),
        ("minTHW", Float),
        ("minTTC", Float),
        ("numLaneChanges", Int),
    ],
};

/// `NN_tracks.csv`.
pub const TRACKS: CsvSpec = CsvSpec {
    columns: &[
        ("frame", Int),
        ("id", Int),
        ("x", Float),
        ("y", Float),
        ("width", Float),
        ("height", Float),
        ("xVelocity", Float),
        ("yVelocity", Float),
        ("xAcceleration", Float),
        ("yAcceleration", Float),
        ("frontSightDistance", Float),
        ("backSightDistance", Float),
        ("dhw", Float),
        ("thw", Float),
        ("ttc", Float),
        ("precedingXVelocity", Float),
        ("precedingId", Int),
        ("followingId", Int),
        ("leftPrecedingId", Int),
        ("leftAlongsideId", Int),
        ("leftFollowingId", Int),
        ("rightPrecedingId", Int),
        ("rightAlongsideId", Int),
        ("rightFollowingId", Int),
        ("laneId", Int),
    ],
};

/// The highD tracks columns holding neighbour ids, in `rhp_schemas::tracks::NEIGHBOUR_ID_COLUMNS` order.
pub const NEIGHBOUR_COLUMNS: [&str; 8] = [
    "precedingId",
    "followingId",
    "leftPrecedingId",
    "leftAlongsideId",
    "leftFollowingId",
    "rightPrecedingId",
    "rightAlongsideId",
    "rightFollowingId",
];

/// The three file names of recording `id` (`01`).
pub fn file_names(id: &str) -> [String; 3] {
    [
        format!("{id}_recordingMeta.csv"),
        format!("{id}_tracksMeta.csv"),
        format!("{id}_tracks.csv"),
    ]
}
