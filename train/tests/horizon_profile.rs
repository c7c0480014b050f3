//! The risk-horizon profile tested through the whole model (issue 28): generated scenes of two
//! kinds whose histories are alike and whose decisive interaction sits at the 1 s horizon
//! (the leader brakes at once) or at 4-5 s (it brakes after 3 s)
//! ([`rhp_model::synthetic::horizon_scenes`]). Variant III reads the neighbours' true states
//! at the horizons through the endpoint risk; variant I has no risk. Trained with one fixed
//! budget from the same seed:
//! - III's minFDE at 5 s is at least 30 % below I's (the risk path carries what the history
//!   cannot);
//! - III's horizon weights favour each kind's decisive horizon: the 1 s weight is higher in
//!   early scenes than in late ones and the 5 s weight higher in late scenes than in early
//!   ones, each by more than 5 standard deviations (across the scenes of either kind).
//!
//! Each seed must pass (seeds 0, 1, 2 by default). `RHP_PROFILE_STEPS`, `RHP_PROFILE_LR` and
//! `RHP_PROFILE_SEEDS` (comma-separated) override the budget (400 steps of 32 scenes), the
//! learning rate (1e-3) and the seeds, and `RHP_PROFILE_FORM` (comma-separated `KEY=VALUE`,
//! as `rhp-train --form`) the model form, to measure:
//!
//! ```sh
//! RHP_PROFILE_FORM=risk_scale=log,risk_bias=on,risk_entry=context \
//!   cargo test --workspace --test horizon_profile -- --ignored --nocapture
//! ```
//!
//! It is ignored in `cargo test` until the model passes it: neither the model as it was nor
//! any form measured so far does, nor the model at four times this budget, which comes
//! closer (docs/deviations.md, "A profile that responds").
use burn::optim::AdamConfig;
use burn::prelude::*;
use rhp_model::loss::LossConfig;
use rhp_model::rhp::config::{InputNorm, OutputScales, RhpConfig};
use rhp_model::rhp::form::ModelForm;
use rhp_model::rhp::variant::Variant;
use rhp_model::synthetic::{SceneKind, ego_horizon_states, horizon_scenes, kind_mean_sd};
use rhp_schemas::features::{FUTURE_STEPS, HORIZONS, STEP_S};
use rhp_schemas::risk::FieldParams;
use rhp_train::metrics::min_ade_fde;
use rhp_train::training::{Step, train_step};

const F: usize = 6;
const J: usize = 24;
const BATCH: usize = 32;
const TEST_SCENES: usize = 256;
/// A constant learning rate (`RHP_PROFILE_LR` overrides it): with the trainer's 5e-4 decayed
/// by 0.4 per epoch the budget left III at 11-23 m in two of three seeds (under-trained),
/// which says nothing of the risk.
const LR: f64 = 1e-3;

fn host(t: Tensor<2>) -> Vec<f32> {
    t.into_data().convert::<f32>().try_to_vec::<f32>().unwrap()
}

/// RMS of the ego's future minus its constant-velocity extrapolation per step and component
/// (positions, then velocities), as the training stage measures the output scales.
fn output_scales(device: &Device) -> OutputScales {
    let (batch, _) = horizon_scenes(512, F, 77, device);
    let b = batch.len();
    let fut = batch
        .ego_future
        .clone()
        .into_data()
        .try_to_vec::<f32>()
        .unwrap();
    let last = batch
        .last_state
        .clone()
        .into_data()
        .try_to_vec::<f32>()
        .unwrap();
    let (mut pos, mut vel) = (vec![0f64; FUTURE_STEPS * 2], vec![0f64; FUTURE_STEPS * 2]);
    for s in 0..b {
        let ego = &last[s * 4 * 4..s * 4 * 4 + 4];
        for t in 0..FUTURE_STEPS {
            let dt = (t + 1) as f64 * STEP_S;
            for c in 0..2 {
                let cv_pos = ego[c] as f64 + ego[2 + c] as f64 * dt;
                let row = &fut[(s * FUTURE_STEPS + t) * 4..];
                pos[t * 2 + c] += (row[c] as f64 - cv_pos).powi(2);
                vel[t * 2 + c] += (row[2 + c] as f64 - ego[2 + c] as f64).powi(2);
            }
        }
    }
    let rms = |v: Vec<f64>| -> Vec<f32> {
        v.into_iter()
            .map(|x| ((x / b as f64).sqrt() as f32).max(0.05))
            .collect()
    };
    OutputScales::new(rms(pos), rms(vel))
}

struct Outcome {
    min_fde: f64,
    /// Horizon weights [scene][horizon] and the scene kinds (III only).
    weights: Option<(Vec<[f32; HORIZONS]>, Vec<SceneKind>)>,
    /// What the run's risk path looked like, for the record.
    diagnostics: String,
}

fn train(
    variant: Variant,
    form: &ModelForm,
    gated: bool,
    seed: u64,
    steps: usize,
    lr: f64,
) -> Outcome {
    let device = Device::flex().autodiff();
    device.seed(seed);
    let (intention_scenes, _) = horizon_scenes(J, F, 1_000 + seed, &device);
    let cfg = RhpConfig::new(
        F,
        J,
        FieldParams::defaults_at(26.0, 1.9),
        output_scales(&device),
    )
    .with_variant(variant)
    .with_d_model(32)
    .with_n_heads(4)
    .with_d_ff(64)
    .with_form(form.clone())
    .with_gated_risk_memory(gated)
    .with_input_norm(InputNorm::new(
        vec![0.0; F],
        vec![30.0, 3.5, 26.0, 1.0, 1.0, 1.0],
    ));
    let mut model = cfg.init(ego_horizon_states(&intention_scenes), &device);
    let loss = LossConfig::new();
    let mut optim = AdamConfig::new().init();
    for step in 0..steps {
        let (batch, _) = horizon_scenes(BATCH, F, 10_000 * (seed + 1) + step as u64, &device);
        model = train_step(model, &mut optim, &batch, &Step::new(lr, &loss)).0;
    }
    let (test, kinds) = horizon_scenes(TEST_SCENES, F, 7, &device);
    let pred = model.valid().forward(&test);
    let (_, min_fde) = min_ade_fde(&pred, &test.ego_future);
    let weights = pred.horizon_weights.map(|w| {
        let v = host(w);
        let rows = v
            .chunks(HORIZONS)
            .map(|c| [c[0], c[1], c[2], c[3], c[4]])
            .collect();
        (rows, kinds)
    });
    let gates: Vec<f32> = model
        .decoder
        .risk_gate
        .iter()
        .map(|g| host(g.val().tanh().reshape([1, 1]))[0])
        .collect();
    let diagnostics = match &pred.endpoint_risk {
        Some(r) => {
            let v = r
                .clone()
                .into_data()
                .convert::<f32>()
                .try_to_vec::<f32>()
                .unwrap();
            let above = v.iter().filter(|x| **x > 1e-3).count() as f64 / v.len() as f64;
            let mean = v.iter().map(|x| *x as f64).sum::<f64>() / v.len() as f64;
            // Mean risk per horizon and kind: [B, J, 5, R].
            let [_, j, e, r] = r.dims();
            let mut per = [[0f64; HORIZONS]; 2];
            for (i, x) in v.iter().enumerate() {
                let scene = i / (j * e * r);
                let h = (i / r) % e;
                per[scene % 2][h] += *x as f64 / (TEST_SCENES / 2 * j * r) as f64;
            }
            let bias: Vec<f32> = model
                .profiler
                .as_ref()
                .and_then(|p| p.risk_bias.as_ref())
                .map(|f| host(f.val().reshape([1, 1])))
                .unwrap_or_default();
            format!(
                "endpoint risk mean {mean:.4}, {:.1} % above 1e-3, per horizon early {:.3?} \
                 late {:.3?}; tanh(gate) {gates:?}; risk bias {bias:?}",
                100.0 * above,
                per[0],
                per[1]
            )
        }
        None => String::new(),
    };
    Outcome {
        min_fde,
        weights,
        diagnostics,
    }
}

/// Mean and standard deviation of horizon `h`'s weight over the scenes of `kind`.
fn stats(rows: &[[f32; HORIZONS]], kinds: &[SceneKind], kind: SceneKind, h: usize) -> (f64, f64) {
    let column: Vec<f64> = rows.iter().map(|r| r[h] as f64).collect();
    kind_mean_sd(&column, kinds, kind)
}

fn env_list(name: &str) -> Option<Vec<String>> {
    std::env::var(name).ok().map(|v| {
        v.split(',')
            .map(|s| s.trim().to_string())
            .filter(|s| !s.is_empty())
            .collect()
    })
}

#[test]
#[ignore = "issue 28's target, not met yet: docs/deviations.md, \"A profile that responds\""]
fn the_profile_favours_each_scenes_decisive_horizon_and_the_risk_pays() {
    let steps: usize = std::env::var("RHP_PROFILE_STEPS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(400);
    let lr: f64 = std::env::var("RHP_PROFILE_LR")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(LR);
    let seeds: Vec<u64> = env_list("RHP_PROFILE_SEEDS")
        .map(|v| v.iter().filter_map(|s| s.parse().ok()).collect())
        .unwrap_or_else(|| vec![0, 1, 2]);
    let (mut form, mut gated) = (ModelForm::new(), true);
    for assignment in env_list("RHP_PROFILE_FORM").unwrap_or_default() {
        match assignment.as_str() {
            "risk_gate=off" => gated = false,
            "risk_gate=on" => gated = true,
            _ => form.set(&assignment).unwrap(),
        }
    }
    let mut failures = Vec::new();
    for seed in seeds {
        let none = train(Variant::I, &form, gated, seed, steps, lr);
        let truth = train(Variant::III, &form, gated, seed, steps, lr);
        let gain = 1.0 - truth.min_fde / none.min_fde;
        let (rows, kinds) = truth.weights.expect("III has horizon weights");
        let (e1, se1) = stats(&rows, &kinds, SceneKind::Early, 0);
        let (l1, sl1) = stats(&rows, &kinds, SceneKind::Late, 0);
        let (e5, se5) = stats(&rows, &kinds, SceneKind::Early, HORIZONS - 1);
        let (l5, sl5) = stats(&rows, &kinds, SceneKind::Late, HORIZONS - 1);
        let z1 = (e1 - l1) / se1.max(sl1).max(1e-12);
        let z5 = (l5 - e5) / se5.max(sl5).max(1e-12);
        eprintln!(
            "seed {seed}, {steps} steps at lr {lr}: minFDE@5 I {:.3} m, III {:.3} m ({:+.1} %); \
             1 s weight early {e1:.4} ± {se1:.4}, late {l1:.4} ± {sl1:.4} (z {z1:.1}); \
             5 s weight early {e5:.4} ± {se5:.4}, late {l5:.4} ± {sl5:.4} (z {z5:.1}); III's {}",
            none.min_fde,
            truth.min_fde,
            -100.0 * gain,
            truth.diagnostics
        );
        if gain < 0.30 {
            failures.push(format!(
                "seed {seed}: III only {:.1} % below I",
                100.0 * gain
            ));
        }
        if z1 <= 5.0 || z5 <= 5.0 {
            failures.push(format!(
                "seed {seed}: decisive-horizon weight differences of {z1:.1} (1 s) and {z5:.1} \
                 (5 s) standard deviations, not above 5"
            ));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("; "));
}
