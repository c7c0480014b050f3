//! The artifacts of a training run (`store/runs/RUN/`) that other stages and `rhp-check` read.
//! The run's other files (`config.json`, `intentions.json`, checkpoints) are Burn records and
//! JSON, described in docs/stages.md.
use crate::artifact::{Artifact, col};
use arrow::datatypes::DataType;

/// The `train_log` artifact: `runs/RUN/train_log.parquet`, one row per training step and per
/// validation pass.
pub fn train_log() -> Artifact {
    use DataType::*;
    let f = |name, doc| col(name, Float64, false, "", doc);
    Artifact {
        name: "train_log",
        version: 2,
        columns: vec![
            col(
                "kind",
                Utf8,
                false,
                "",
                "`train`: one optimisation step; `val`: one validation pass after an epoch",
            ),
            col(
                "step",
                Int64,
                false,
                "",
                "optimisation steps done when the row was taken",
            ),
            col("epoch", Int64, false, "", "epoch (0-based)"),
            f(
                "loss",
                "total loss L = g1 L_coarse + g2 L_traj (mean over the batch or the split)",
            ),
            f(
                "loss_coarse",
                "coarse-endpoint MSE in output-scale units (0 without the coarse head)",
            ),
            f(
                "loss_nll",
                "bivariate Gaussian NLL of the best mode (metres)",
            ),
            f(
                "loss_vel",
                "velocity MSE of the best mode in output-scale units",
            ),
            f("loss_ce", "mode cross-entropy"),
            f("lr", "learning rate"),
            col(
                "samples_per_s",
                Float64,
                true,
                "1/s",
                "training windows per second of the step",
            ),
            col(
                "min_ade_m",
                Float64,
                true,
                "m",
                "validation minADE over 5 s",
            ),
            col("min_fde_m", Float64, true, "m", "validation minFDE at 5 s"),
            col(
                "risk_gate",
                Float64,
                true,
                "",
                "validation rows: tanh(g) of the decoder's gate on the risk cross-attention, mean over layers (null without a gate)",
            ),
            col(
                "weight_entropy",
                Float64,
                true,
                "",
                "validation rows: mean over windows of the entropy (nats) of the 5 horizon-importance weights; ln 5 = 1.609 is uniform (null without the horizon attention)",
            ),
            col(
                "weight_spread",
                Float64,
                true,
                "",
                "validation rows: standard deviation of each horizon weight across windows, mean over the 5 horizons; 0 means the same weights for every window",
            ),
        ],
    }
}

/// Whether `dir`, the value of a run's `checkpoints/latest.json`, can name one of the run's
/// checkpoint folders: a single plain folder name (not `..`, not a path); the trainer and
/// `rhp-check` read the pointer by this one rule.
pub fn is_checkpoint_name(dir: &str) -> bool {
    let mut parts = std::path::Path::new(dir).components();
    matches!(
        (parts.next(), parts.next()),
        (Some(std::path::Component::Normal(_)), None)
    )
}

#[cfg(test)]
mod tests {
    #[test]
    fn only_a_plain_folder_name_is_a_checkpoint_name() {
        assert!(super::is_checkpoint_name("step-000000012"));
        for bad in ["", "..", ".", "../x", "a/b", "/abs"] {
            assert!(!super::is_checkpoint_name(bad), "{bad}");
        }
    }
}
