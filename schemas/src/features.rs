//! The artifacts written by `rhp-features`: `risk` (the `tracks` columns plus the per-step risk
//! each agent perceives, one row per agent per step) and `windows` (one row per sample window,
//! tensor-shaped `f32` fixed-size lists, row-major, with their shape and feature names in the
//! field metadata under [`SHAPE_KEY`] and [`FEATURES_KEY`]).
//!
//! Store layout: `store/risk/<dataset>/<file>.parquet` and `store/windows/<dataset>/<file>.parquet`,
//! one of each per `tracks` file (highD: a recording; SHRP2: a category file holding many events).
use crate::artifact::{Artifact, Column, col};
use arrow::datatypes::{DataType, Field, Schema};
use std::collections::HashMap;
use std::sync::Arc;

/// Version of the `risk` schema.
pub const RISK_VERSION: u32 = 1;
/// Version of the `windows` schema.
pub const WINDOWS_VERSION: u32 = 1;

/// Key of a tensor column's shape (comma-separated, row-major) in its Arrow field metadata.
pub const SHAPE_KEY: &str = "rhp.shape";
/// Key of the names along a tensor column's last axis (comma-separated) in its field metadata.
pub const FEATURES_KEY: &str = "rhp.features";

/// Sampling rate of windows (Hz).
pub const WINDOW_HZ: f64 = 5.0;
/// History steps per window, t0 included (3 s at 5 Hz).
pub const HISTORY_STEPS: usize = 16;
/// Future steps per window (t0 + 0.2 s ... t0 + 5 s).
pub const FUTURE_STEPS: usize = 25;
/// The future steps (1-based) that end the horizons 1..5 s.
pub const HORIZON_STEPS: [usize; HORIZONS] = [5, 10, 15, 20, 25];
/// Number of horizons (1..5 s).
pub const HORIZONS: usize = 5;
/// The same steps as 0-based indices into a future of [`FUTURE_STEPS`] values.
pub const HORIZON_INDEX: [usize; HORIZONS] = {
    let mut index = [0; HORIZONS];
    let mut h = 0;
    while h < HORIZONS {
        index[h] = HORIZON_STEPS[h] - 1;
        h += 1;
    }
    index
};
/// Time between two window steps (s).
pub const STEP_S: f64 = 1.0 / WINDOW_HZ;
/// Window steps per second.
pub const STEPS_PER_S: usize = WINDOW_HZ as usize;
/// Cap (s) of the closest-approach time feature in windows; also its value where undefined.
pub const TCA_CAP_S: f64 = 20.0;
/// Cap (m) of the closest-approach distance feature in windows; also its value where undefined.
pub const DCA_CAP_M: f64 = 100.0;
/// Fill value of a missing slot in `nbr_ids`, and of a missing class or lane id.
pub const MISSING_ID: i64 = -1;

/// The authors' neighbour selection: slots (left / same / right lane x ahead / behind).
pub const PAPER_SLOTS: usize = 6;
/// The authors' neighbour selection: vehicles kept per slot (the nearest by centre distance).
pub const PAPER_PER_SLOT: usize = 5;
/// The authors' neighbour selection: up to this many neighbours (`PAPER_SLOTS * PAPER_PER_SLOT`),
/// the `N` of the `paper` preset.
pub const PAPER_NEIGHBOURS: usize = PAPER_SLOTS * PAPER_PER_SLOT;
/// The authors' candidate rule: a vehicle is a candidate where its subjective or its objective
/// selection field is above this value (`RiskThreshold` of their highD preprocessing).
pub const PAPER_CANDIDATE_THRESHOLD: f64 = 0.005;
/// Lane width (m) that stands in for lane ids where a dataset has none (SHRP2): a vehicle whose
/// centre is within half of it laterally of the ego's is in the ego's lane. 12 ft, the US
/// interstate lane.
pub const LANELESS_LANE_WIDTH_M: f64 = 3.66;

/// How `rhp-features` samples windows: the anchors and the neighbour selection. The default
/// is the project's (5 Hz anchors, nearest neighbours); [`Sampling::paper`] is the authors'.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub struct Sampling {
    /// Which frames anchor a window.
    pub anchors: crate::enums::Anchors,
    /// How the neighbours are chosen.
    pub neighbours: crate::enums::NeighbourSelection,
}

impl Sampling {
    /// The authors' sampling: a window anchored on every frame of raw-rate tracks, neighbours
    /// by their slot rule (use it with N = [`PAPER_NEIGHBOURS`]).
    pub fn paper() -> Self {
        Sampling {
            anchors: crate::enums::Anchors::EveryFrame,
            neighbours: crate::enums::NeighbourSelection::PaperSlots,
        }
    }
}

/// The per-step risk columns added to `tracks` to form `risk`, in file order.
pub const RISK_COLUMNS: [&str; 15] = [
    "rs_total",
    "rs_front",
    "rs_rear",
    "rs_left",
    "rs_right",
    "ro_total",
    "ro_front",
    "ro_rear",
    "ro_left",
    "ro_right",
    "critical_id",
    "tca_s",
    "dca_m",
    "collision_tca_s",
    "num_in_radius",
];

/// The per-step features of every agent in `ego_hist` and `nbr_hist` (the last axis), in order.
/// Positions, velocities and accelerations are in the window's agent-centric frame; the risk
/// components are in the agent's own frame (front = along its heading, left = to its left).
pub const STEP_FEATURES: [&str; 21] = [
    "x", "y", "vx", "vy", "ax", "ay", "rs_total", "rs_front", "rs_rear", "rs_left", "rs_right",
    "ro_total", "ro_front", "ro_rear", "ro_left", "ro_right", "tca_s", "dca_m", "class", "lane_id",
    "valid",
];

/// The state features of `ego_future` and `nbr_endpoints` (the last axis).
pub const STATE_FEATURES: [&str; 4] = ["x", "y", "vx", "vy"];

/// Index of a name in [`STEP_FEATURES`].
pub fn step_feature_index(name: &str) -> Option<usize> {
    STEP_FEATURES.iter().position(|f| *f == name)
}

/// The `risk` artifact: every `tracks` column, then [`RISK_COLUMNS`].
pub fn risk() -> Artifact {
    use DataType::*;
    let mut columns = crate::tracks::tracks().columns;
    let f = |name, doc| col(name, Float64, false, "", doc);
    columns.extend([
        f("rs_total", "subjective risk perceived from every vehicle on the same road within the radius (sum of r_s)"),
        f("rs_front", "subjective risk, sum over j of r_s times the positive part of the unit vector i->j along i's heading"),
        f("rs_rear", "subjective risk, the same for the negative part along i's heading (behind)"),
        f("rs_left", "subjective risk, the positive part of the unit vector i->j to i's left"),
        f("rs_right", "subjective risk, the negative part to i's left (to its right)"),
        f("ro_total", "objective risk perceived from every vehicle on the same road within the radius (sum of r_o)"),
        f("ro_front", "objective risk, front component (as rs_front)"),
        f("ro_rear", "objective risk, rear component"),
        f("ro_left", "objective risk, left component"),
        f("ro_right", "objective risk, right component"),
    ]);
    columns.extend([
        col("critical_id", Int64, true, "", "the most critical neighbour: the approaching vehicle (t_m >= 0) with the highest objective risk (compared in log space, so far ones still rank); null when none approaches"),
        col("tca_s", Float64, true, "s", "time of closest approach t_m to the most critical neighbour; null when none approaches"),
        col("dca_m", Float64, true, "m", "distance at closest approach d_m to the most critical neighbour; null when none approaches"),
        col("collision_tca_s", Float64, true, "s", "smallest t_m >= 0 over neighbours whose d_m <= d* (a collision course under constant relative velocity); null when none"),
        col("num_in_radius", Int32, false, "", "vehicles on the same road at this step within the radius (the set the risk sums over)"),
    ]);
    Artifact {
        name: "risk",
        version: RISK_VERSION,
        columns,
    }
}

/// The Arrow schema of `risk`.
pub fn risk_schema() -> Arc<Schema> {
    Arc::new(risk().schema())
}

fn fsl(item: DataType, len: usize) -> DataType {
    DataType::FixedSizeList(Arc::new(Field::new("item", item, false)), len as i32)
}

/// A tensor column of `windows`: its name, shape and the names along the last axis.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Tensor {
    /// Column name.
    pub name: &'static str,
    /// Shape, row-major (the column is a fixed-size list of the product).
    pub shape: Vec<usize>,
    /// Names along the last axis (empty where the axis has none, e.g. masks).
    pub features: Vec<&'static str>,
}

impl Tensor {
    /// Number of values per row.
    pub fn len(&self) -> usize {
        self.shape.iter().product()
    }

    /// Whether the tensor holds no value (a zero-sized axis).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// The tensor columns of `windows` with `n` neighbour slots.
pub fn window_tensors(n: usize) -> Vec<Tensor> {
    let h = HISTORY_STEPS;
    let f = FUTURE_STEPS;
    let e = HORIZON_STEPS.len();
    let t = |name, shape: Vec<usize>, features: &[&'static str]| Tensor {
        name,
        shape,
        features: features.to_vec(),
    };
    vec![
        t("ego_hist", vec![h, STEP_FEATURES.len()], &STEP_FEATURES),
        t("nbr_hist", vec![n, h, STEP_FEATURES.len()], &STEP_FEATURES),
        t("nbr_hist_mask", vec![n, h], &[]),
        t("ego_future", vec![f, 4], &STATE_FEATURES),
        t("nbr_endpoints", vec![n, e, 4], &STATE_FEATURES),
        t("nbr_endpoints_mask", vec![n, e], &[]),
        t("classes", vec![n + 1], &[]),
        t("lane_ids", vec![n + 1], &[]),
        t("lengths", vec![n + 1], &[]),
        t("widths", vec![n + 1], &[]),
    ]
}

/// The `windows` artifact with `n` neighbour slots (the sizes are part of the column types).
pub fn windows(n: usize) -> Artifact {
    use DataType::*;
    let mut columns: Vec<Column> = vec![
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
            "highD recording id; SHRP2 event id",
        ),
        col(
            "ego_id",
            Int64,
            false,
            "",
            "agent id of the ego (the predicted vehicle)",
        ),
        col(
            "t0_frame",
            Int64,
            false,
            "",
            "source frame number of t0 (the last history step)",
        ),
        col(
            "t0_s",
            Float64,
            false,
            "s",
            "time of t0 since the recording's first frame",
        ),
        col(
            "road",
            Int32,
            false,
            "",
            "road of the ego (highD driving direction; SHRP2 0)",
        ),
        col(
            "origin_x",
            Float64,
            false,
            "m",
            "road-frame x of the agent-centric origin (the ego at t0)",
        ),
        col(
            "origin_y",
            Float64,
            false,
            "m",
            "road-frame y of the agent-centric origin",
        ),
        col(
            "heading",
            Float64,
            false,
            "rad",
            "road-frame heading of the agent-centric x axis (the ego's heading at t0); road = origin + R(heading) * agent",
        ),
        col(
            "split",
            Utf8,
            false,
            "",
            "`train`, `val` or `test` (METHOD.md, Splits)",
        ),
        col(
            "scenario",
            Utf8,
            false,
            "",
            "the dataset's own label: `crash`, `near_crash`, `safe` (SHRP2) or `unlabelled` (highD)",
        ),
        col(
            "collision_in_5s",
            Boolean,
            false,
            "",
            "at t0 some vehicle within the radius has 0 <= t_m <= 5 s and d_m <= d*",
        ),
        col("collision_in_10s", Boolean, false, "", "the same with 10 s"),
        col(
            "num_neighbours",
            Int32,
            false,
            "",
            "filled neighbour slots (nearest first; the rest are padding)",
        ),
        col(
            "nbr_ids",
            fsl(Int64, n),
            false,
            "",
            "agent ids of the neighbour slots, nearest at t0 first; -1 for an empty slot",
        ),
    ];
    let docs: HashMap<&str, &'static str> = HashMap::from([
        (
            "ego_hist",
            "ego history [16, F] at t0-3 s .. t0 (STEP_FEATURES; agent-centric frame)",
        ),
        (
            "nbr_hist",
            "neighbour histories [N, 16, F]; zeros where missing",
        ),
        (
            "nbr_hist_mask",
            "1 where the neighbour slot has a row at that history step, else 0 [N, 16]",
        ),
        (
            "ego_future",
            "ego future [25, 4] (x, y, vx, vy) at t0+0.2 s .. t0+5 s, agent-centric frame",
        ),
        (
            "nbr_endpoints",
            "neighbour states [N, 5, 4] at the horizon ends 1..5 s (coarse-endpoint targets)",
        ),
        (
            "nbr_endpoints_mask",
            "1 where the neighbour has a row at that horizon end, else 0 [N, 5]",
        ),
        (
            "classes",
            "class codes [N+1] (ego first; car 0, truck 1, vehicle 2; -1 empty slot)",
        ),
        (
            "lane_ids",
            "lane ids at t0 [N+1] (ego first; -1 where unknown or empty)",
        ),
        (
            "lengths",
            "vehicle lengths [N+1] in m (ego first; 0 empty slot)",
        ),
        (
            "widths",
            "vehicle widths [N+1] in m (ego first; 0 empty slot; d* = (w_i + w_j) / 2)",
        ),
    ]);
    for t in window_tensors(n) {
        columns.push(col(t.name, fsl(Float32, t.len()), false, "", docs[t.name]));
    }
    Artifact {
        name: "windows",
        version: WINDOWS_VERSION,
        columns,
    }
}

/// The Arrow schema of `windows` with `n` neighbour slots: the artifact's schema with every
/// tensor column's shape and feature names in its field metadata.
pub fn windows_schema(n: usize) -> Arc<Schema> {
    let base = windows(n).schema();
    let tensors = window_tensors(n);
    let fields: Vec<Field> = base
        .fields()
        .iter()
        .map(|f| match tensors.iter().find(|t| t.name == f.name()) {
            Some(t) => {
                let mut meta = f.metadata().clone();
                let shape: Vec<String> = t.shape.iter().map(|s| s.to_string()).collect();
                meta.insert(SHAPE_KEY.to_string(), shape.join(","));
                if !t.features.is_empty() {
                    meta.insert(FEATURES_KEY.to_string(), t.features.join(","));
                }
                f.as_ref().clone().with_metadata(meta)
            }
            None => f.as_ref().clone(),
        })
        .collect();
    Arc::new(Schema::new(fields).with_metadata(base.metadata().clone()))
}

/// Version of the `windows_keys` schema. 2: row groups of 2048 windows, as the dense layout's
/// (version 1 files had row groups of 128 Ki windows, which a loader assembles whole: 5 GB
/// at N = 30); the columns are unchanged, and a version 1 file is refused by name, to be
/// written again by `rhp-features`.
pub const WINDOWS_KEYS_VERSION: u32 = 2;

/// The `keys` layout of `windows` with `n` neighbour slots (`rhp-features --layout keys`): the
/// key, label and `nbr_ids` columns of [`windows`] without the tensors, which are assembled
/// from the `risk` file of the same name when read (`rhp_windows::assemble`), as the authors
/// keep only keys and neighbour ids per sample. At the authors' highD sampling (every raw
/// frame, N = 30) the dense tensors would not fit a disk (`docs/sampling.md`).
pub fn windows_keys(n: usize) -> Artifact {
    let tensors = window_tensors(n);
    let columns = windows(n)
        .columns
        .into_iter()
        .filter(|c| !tensors.iter().any(|t| t.name == c.name))
        .collect();
    Artifact {
        name: "windows_keys",
        version: WINDOWS_KEYS_VERSION,
        columns,
    }
}

/// The Arrow schema of [`windows_keys`].
pub fn windows_keys_schema(n: usize) -> Arc<Schema> {
    Arc::new(windows_keys(n).schema())
}

/// The number of neighbour slots of a `windows` file, read off its `nbr_ids` column type.
pub fn windows_neighbours(schema: &Schema) -> Option<usize> {
    match schema.field_with_name("nbr_ids").ok()?.data_type() {
        DataType::FixedSizeList(_, n) if *n >= 0 => Some(*n as usize),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn risk_extends_tracks_and_windows_carry_shapes() {
        let r = risk();
        assert_eq!(
            r.columns.len(),
            crate::tracks::tracks().columns.len() + RISK_COLUMNS.len()
        );
        for (c, name) in r.columns.iter().rev().zip(RISK_COLUMNS.iter().rev()) {
            assert_eq!(c.name, *name);
        }
        let s = windows_schema(8);
        let hist = s.field_with_name("nbr_hist").unwrap();
        assert_eq!(hist.metadata()[SHAPE_KEY], "8,16,21");
        assert_eq!(hist.data_type(), &fsl(DataType::Float32, 8 * 16 * 21));
        assert_eq!(hist.metadata()[FEATURES_KEY].split(',').count(), 21);
        assert_eq!(windows_neighbours(&s), Some(8));
        assert_eq!(s.metadata()[crate::artifact::SCHEMA_KEY], "windows/1");
        windows(8)
            .validate(std::path::Path::new("w"), Some("windows/1"), &s)
            .unwrap();
        assert!(
            windows(30)
                .validate(std::path::Path::new("w"), Some("windows/1"), &s)
                .is_err()
        );
        assert_eq!(step_feature_index("valid"), Some(20));
        let keys = windows_keys_schema(30);
        assert_eq!(keys.fields().len(), windows(30).columns.len() - 10);
        assert_eq!(keys.fields().last().unwrap().name(), "nbr_ids");
        assert_eq!(windows_neighbours(&keys), Some(30));
        assert_eq!(
            keys.metadata()[crate::artifact::SCHEMA_KEY],
            "windows_keys/2"
        );
    }
}
