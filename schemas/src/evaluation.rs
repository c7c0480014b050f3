//! The evaluation artifacts written by `rhp-eval`: `predictions`, `metrics` and `summary`.
use crate::artifact::{Artifact, Column, col};
use crate::features::FUTURE_STEPS as FUTURE;
use arrow::datatypes::{DataType, Field};
use std::sync::Arc;

/// Horizons reported, in seconds (1..5 s; the step of horizon t is 5t).
pub const HORIZONS_S: [usize; 5] = [1, 2, 3, 4, 5];

/// `min_ade_1s` .. `min_ade_5s`.
pub const MIN_ADE: [&str; 5] = [
    "min_ade_1s",
    "min_ade_2s",
    "min_ade_3s",
    "min_ade_4s",
    "min_ade_5s",
];
/// `min_fde_1s` .. `min_fde_5s`.
pub const MIN_FDE: [&str; 5] = [
    "min_fde_1s",
    "min_fde_2s",
    "min_fde_3s",
    "min_fde_4s",
    "min_fde_5s",
];
/// `best_mode_ade_1s` .. `best_mode_ade_5s` (the paper's minADE).
pub const BEST_MODE_ADE: [&str; 5] = [
    "best_mode_ade_1s",
    "best_mode_ade_2s",
    "best_mode_ade_3s",
    "best_mode_ade_4s",
    "best_mode_ade_5s",
];
/// `best_mode_fde_1s` .. `best_mode_fde_5s` (the paper's minFDE).
pub const BEST_MODE_FDE: [&str; 5] = [
    "best_mode_fde_1s",
    "best_mode_fde_2s",
    "best_mode_fde_3s",
    "best_mode_fde_4s",
    "best_mode_fde_5s",
];
/// `top1_error_1s` .. `top1_error_5s`.
pub const TOP1_ERROR: [&str; 5] = [
    "top1_error_1s",
    "top1_error_2s",
    "top1_error_3s",
    "top1_error_4s",
    "top1_error_5s",
];
/// `horizon_weight_1s` .. `horizon_weight_5s`.
pub const HORIZON_WEIGHT: [&str; 5] = [
    "horizon_weight_1s",
    "horizon_weight_2s",
    "horizon_weight_3s",
    "horizon_weight_4s",
    "horizon_weight_5s",
];

/// The `[25]` f32 list type of a per-step column.
pub fn steps_type() -> DataType {
    DataType::FixedSizeList(
        Arc::new(Field::new("item", DataType::Float32, false)),
        FUTURE as i32,
    )
}

/// Columns of `windows` copied into the evaluation files, with their types and docs.
fn windows_columns(names: &[&str]) -> Vec<Column> {
    let windows = crate::features::windows(1).columns;
    names
        .iter()
        .filter_map(|n| windows.iter().find(|c| c.name == *n).cloned())
        .collect()
}

/// The window keys every evaluation row starts with (method first).
fn keys() -> Vec<Column> {
    let mut columns = vec![col(
        "method",
        DataType::Utf8,
        false,
        "",
        "the run's name for the model, `cv` (constant velocity) or `ca` (constant acceleration)",
    )];
    columns.extend(windows_columns(&[
        "dataset",
        "recording",
        "ego_id",
        "t0_frame",
        "t0_s",
    ]));
    columns
}

/// `predictions`: one row per window, method and mode.
pub fn predictions() -> Artifact {
    use DataType::*;
    let steps = steps_type();
    let mut columns = keys();
    columns.extend([
        col(
            "mode",
            Int32,
            false,
            "",
            "mode index (0 .. c-1; baselines have one mode)",
        ),
        col(
            "probability",
            Float64,
            false,
            "",
            "mode probability (the modes of a window sum to 1)",
        ),
        col(
            "mu_x",
            steps.clone(),
            false,
            "m",
            "predicted x [25] at t0+0.2 s .. t0+5 s, agent-centric frame",
        ),
        col(
            "mu_y",
            steps.clone(),
            false,
            "m",
            "predicted y [25], agent-centric frame",
        ),
        col(
            "sigma_x",
            steps.clone(),
            true,
            "m",
            "standard deviation of x [25] (null for the baselines)",
        ),
        col(
            "sigma_y",
            steps.clone(),
            true,
            "m",
            "standard deviation of y [25] (null for the baselines)",
        ),
        col(
            "rho",
            steps.clone(),
            true,
            "",
            "correlation of x and y [25], |rho| < 1 (null for the baselines)",
        ),
        col(
            "road_x",
            steps.clone(),
            false,
            "m",
            "predicted x [25] in the road frame (origin + R(heading) * agent)",
        ),
        col(
            "road_y",
            steps,
            false,
            "m",
            "predicted y [25] in the road frame",
        ),
    ]);
    Artifact {
        name: "predictions",
        version: 1,
        columns,
    }
}

/// `metrics`: one row per window and method.
pub fn metrics() -> Artifact {
    use DataType::*;
    let mut columns = keys();
    columns.extend(windows_columns(&[
        "scenario",
        "collision_in_5s",
        "collision_in_10s",
    ]));
    for (names, docs) in [MIN_ADE, MIN_FDE, BEST_MODE_ADE, BEST_MODE_FDE, TOP1_ERROR]
        .iter()
        .zip(METRIC_DOCS)
    {
        for (name, doc) in names.iter().zip(docs) {
            columns.push(col(name, Float64, false, "m", doc));
        }
    }
    columns.push(col(
        "best_mode",
        Int32,
        false,
        "",
        "mode with the least summed L2 error over the 25 steps (the paper's convention picks it once per window)",
    ));
    columns.push(col("top1_mode", Int32, false, "", "most probable mode"));
    for (k, name) in HORIZON_WEIGHT.iter().enumerate() {
        columns.push(col(name, Float64, true, "", WEIGHT_DOCS[k]));
    }
    Artifact {
        name: "metrics",
        version: 2,
        columns,
    }
}

// Doc lines are `&'static str`: one literal per column.
const METRIC_DOCS: [[&str; 5]; 5] = [
    [
        "minADE at 1 s, per-horizon minimum: min over modes of the mean L2 error over steps 1..5",
        "minADE at 2 s (steps 1..10)",
        "minADE at 3 s (steps 1..15)",
        "minADE at 4 s (steps 1..20)",
        "minADE at 5 s (steps 1..25)",
    ],
    [
        "minFDE at 1 s, per-horizon minimum: min over modes of the L2 error at step 5",
        "minFDE at 2 s (step 10)",
        "minFDE at 3 s (step 15)",
        "minFDE at 4 s (step 20)",
        "minFDE at 5 s (step 25)",
    ],
    [
        "minADE at 1 s in the paper's convention: mean L2 error over steps 1..5 of `best_mode`",
        "the paper's minADE at 2 s (steps 1..10 of best_mode)",
        "the paper's minADE at 3 s (steps 1..15 of best_mode)",
        "the paper's minADE at 4 s (steps 1..20 of best_mode)",
        "the paper's minADE at 5 s (steps 1..25 of best_mode; equals min_ade_5s)",
    ],
    [
        "minFDE at 1 s in the paper's convention: L2 error of `best_mode` at step 5 (its RMSE@1s is the root mean square of this)",
        "the paper's minFDE at 2 s (step 10 of best_mode)",
        "the paper's minFDE at 3 s (step 15 of best_mode)",
        "the paper's minFDE at 4 s (step 20 of best_mode)",
        "the paper's minFDE at 5 s (step 25 of best_mode)",
    ],
    [
        "L2 error of the most probable mode at 1 s (RMSE@1s is the root mean square of this)",
        "top-1 error at 2 s",
        "top-1 error at 3 s",
        "top-1 error at 4 s",
        "top-1 error at 5 s",
    ],
];

const WEIGHT_DOCS: [&str; 5] = [
    "horizon-importance weight of 1 s (the model's attention over the 5 horizons, averaged over intentions and heads; null for baselines and variants without it)",
    "horizon-importance weight of 2 s",
    "horizon-importance weight of 3 s",
    "horizon-importance weight of 4 s",
    "horizon-importance weight of 5 s",
];

/// `summary`: one row per method, dataset, group, convention and horizon (the paper's tables,
/// long form).
pub fn summary() -> Artifact {
    use DataType::*;
    Artifact {
        name: "summary",
        version: 2,
        columns: vec![
            col("method", Utf8, false, "", "as in `metrics`"),
            col(
                "dataset",
                Utf8,
                false,
                "",
                "`highD`, `SHRP2`, or `all` (every dataset of the run pooled)",
            ),
            col(
                "group",
                Utf8,
                false,
                "",
                "`all`, `collision_in_5s`, `collision_in_10s`, `non_collision` (not collision_in_10s), or a scenario label (`crash`, `near_crash`, `safe`)",
            ),
            col(
                "convention",
                Utf8,
                false,
                "",
                "`paper`: min_ade_m / min_fde_m of the one mode per window chosen on the summed displacement over 5 s (the authors' evaluation, the paper's Table I); `per_horizon_min`: a separate minimum over modes at each horizon",
            ),
            col("windows", Int64, false, "", "windows in the group"),
            col("horizon_s", Int32, false, "s", "horizon t (1..5)"),
            col(
                "min_ade_m",
                Float64,
                false,
                "m",
                "mean of best_mode_ade_<t>s (paper) or min_ade_<t>s (per_horizon_min) over the group",
            ),
            col(
                "min_fde_m",
                Float64,
                false,
                "m",
                "mean of best_mode_fde_<t>s (paper) or min_fde_<t>s (per_horizon_min) over the group",
            ),
            col(
                "rmse_m",
                Float64,
                false,
                "m",
                "sqrt(mean of top1_error_<t>s squared) over the group: the most probable mode's RMSE, as the paper's text defines it (the same in both conventions)",
            ),
            col(
                "rmse_best_mode_m",
                Float64,
                false,
                "m",
                "sqrt(mean of best_mode_fde_<t>s squared) over the group: the RMSE of best_mode, which the authors' code prints as `rmse_real` (the same in both conventions)",
            ),
        ],
    }
}

/// `seed_summary` (`rhp-eval seeds --out`, `pipelines/ablation.sh`): one row per method,
/// dataset, group, convention, horizon and metric, with the mean and spread over the method's
/// runs (seeds).
pub fn seed_summary() -> Artifact {
    use DataType::*;
    Artifact {
        name: "seed_summary",
        version: 1,
        columns: vec![
            col(
                "method",
                Utf8,
                false,
                "",
                "the label of a set of runs that differ only in their seed, or a baseline (`cv`, `ca`)",
            ),
            col("runs", Int64, false, "", "runs (seeds) in the set"),
            col("dataset", Utf8, false, "", "as in `summary`"),
            col("group", Utf8, false, "", "as in `summary`"),
            col("convention", Utf8, false, "", "as in `summary`"),
            col("horizon_s", Int32, false, "s", "horizon t (1..5)"),
            col(
                "windows",
                Int64,
                false,
                "",
                "windows in the group (each run)",
            ),
            col(
                "metric",
                Utf8,
                false,
                "",
                "`min_ade_m`, `min_fde_m`, `rmse_m` or `rmse_best_mode_m` (the columns of `summary`)",
            ),
            col(
                "mean",
                Float64,
                false,
                "m",
                "mean of the metric over the runs",
            ),
            col(
                "std",
                Float64,
                false,
                "m",
                "sample standard deviation over the runs (0 for a single run)",
            ),
        ],
    }
}

/// The artifacts of one evaluation (`store/eval/<run>/<split>/`), in the order of the column
/// reference (docs/artifacts.md).
pub fn artifacts() -> Vec<Artifact> {
    vec![predictions(), metrics(), summary()]
}
