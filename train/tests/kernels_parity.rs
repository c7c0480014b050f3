//! The fused CPU kernels against the composed operations every other backend runs, on the
//! whole model: the same weights and batch give the same loss terms and the same gradient of
//! every parameter with `Kernels::Fused` and with `Kernels::Burn` (`--kernels burn`), for the
//! RHP model in the project's form and in the paper preset, and for the learned baselines.
//! This covers, on the CPU, the maths that the GPU backends take.
//!
//! The kernel choice is process-wide, so this file is its own test binary and holds one test.
use burn::module::{ModuleVisitor, Param, ParamId};
use burn::prelude::*;
use burn::tensor::Gradients;
use rhp_kernels::{Kernels, set_kernels};
use rhp_model::Batch;
use rhp_model::kind::{LossContext, Trainable};
use rhp_model::loss::LossConfig;
use rhp_model::rhp::config::{InputNorm, OutputScales, RhpConfig};
use rhp_schemas::risk::FieldParams;
use std::collections::BTreeMap;

const F: usize = 6;
/// Relative tolerance of the loss terms: the same f32 maths in other summation orders and
/// through the kernels' vectorised exp / tanh / sigmoid approximations.
const LOSS_RTOL: f64 = 1e-4;
/// Tolerance of each gradient entry, relative to the largest entry of its parameter (measured:
/// at most 5e-6).
const GRAD_RTOL: f32 = 1e-4;

/// Every float parameter's gradient, by parameter id.
struct Collect<'a> {
    grads: &'a Gradients,
    out: BTreeMap<ParamId, Vec<f32>>,
}

impl ModuleVisitor for Collect<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = param.val().grad(self.grads) {
            let v = g.into_data().convert::<f32>().try_to_vec::<f32>().unwrap();
            self.out.insert(param.id, v);
        }
    }
}

/// The loss terms and every parameter's gradient of `model` on `batch` under `kernels`.
fn loss_and_grads<M: Trainable>(
    model: &M,
    batch: &Batch,
    kernels: Kernels,
) -> ([f64; 5], BTreeMap<ParamId, Vec<f32>>) {
    set_kernels(kernels);
    let pred = model.predict(batch);
    let weights = LossConfig::new();
    let terms = model.loss(
        &pred,
        batch,
        LossContext {
            weights: &weights,
            epoch: 0,
        },
    );
    let values = terms.values();
    let grads = terms.total.backward();
    let mut collect = Collect {
        grads: &grads,
        out: BTreeMap::new(),
    };
    model.visit(&mut collect);
    set_kernels(Kernels::Fused);
    (values, collect.out)
}

fn assert_same_on_both_paths<M: Trainable>(name: &str, model: &M, batch: &Batch) {
    let (fused_loss, fused_grads) = loss_and_grads(model, batch, Kernels::Fused);
    let (burn_loss, burn_grads) = loss_and_grads(model, batch, Kernels::Burn);
    for (k, (a, b)) in fused_loss.iter().zip(&burn_loss).enumerate() {
        let tol = LOSS_RTOL * b.abs().max(1.0);
        assert!(
            (a - b).abs() <= tol,
            "{name}: loss term {k}: fused {a} vs Burn {b}"
        );
    }
    assert!(
        fused_grads.len() > 10,
        "{name}: {} gradients",
        fused_grads.len()
    );
    // A parameter with a gradient on one path only must have none to speak of on the other:
    // the composed single-query attention keeps the key bias, whose gradient the softmax
    // makes zero, and the fused kernel leaves it out.
    let largest = |v: &[f32]| v.iter().fold(0.0f32, |m, x| m.max(x.abs()));
    for (only, other) in [(&fused_grads, &burn_grads), (&burn_grads, &fused_grads)] {
        for (id, g) in only.iter().filter(|(id, _)| !other.contains_key(id)) {
            assert!(
                largest(g) < 1e-5,
                "{name}: parameter {id} has a gradient on one path only"
            );
        }
    }
    // Parameters whose gradient is about 0 (the key bias again, a closed path) compare
    // against a floor of a thousandth of the model's largest gradient entry.
    let floor = 1e-3 * burn_grads.values().fold(0.0f32, |m, g| m.max(largest(g)));
    let mut worst = 0.0f32;
    for (id, a) in fused_grads
        .iter()
        .filter(|(id, _)| burn_grads.contains_key(id))
    {
        let b = &burn_grads[id];
        let scale = largest(b).max(floor);
        let diff = a
            .iter()
            .zip(b)
            .fold(0.0f32, |m, (x, y)| m.max((x - y).abs()));
        worst = worst.max(diff / scale);
        assert!(
            diff <= GRAD_RTOL * scale,
            "{name}: parameter {id}: gradients differ by {diff} (largest entry {scale})"
        );
    }
    eprintln!(
        "{name}: {} parameters; loss {:.6} vs {:.6}; worst relative gradient difference {worst:.2e}",
        fused_grads.len(),
        fused_loss[0],
        burn_loss[0]
    );
}

#[test]
fn the_fused_kernels_and_burns_operations_give_the_same_loss_and_gradients() {
    use rhp_model::rhp::form::Preset;
    let device = Device::flex().autodiff();
    let batch = rhp_model::synthetic::batch(6, 4, F, 31, &device);
    for preset in [Preset::Project, Preset::Paper] {
        device.seed(7);
        let model = RhpConfig::new(
            F,
            8,
            FieldParams::defaults_at(28.0, 1.9),
            OutputScales::ones(),
        )
        .with_d_model(32)
        .with_n_heads(4)
        .with_d_ff(64)
        .with_modes(3)
        .with_form(preset.form())
        .with_gated_risk_memory(preset.gated_risk_memory())
        .with_input_norm(InputNorm::new(
            vec![0.0; F],
            vec![20.0, 2.0, 30.0, 0.3, 1.0, 1.0],
        ))
        .init(rhp_model::synthetic::intentions(8, 1, &device), &device);
        // The gate starts closed, which would leave P's part of the model without gradients
        // to compare: open it.
        let mut model = model;
        model.decoder.risk_gate = model
            .decoder
            .risk_gate
            .into_iter()
            .map(|g| g.map(|t| t.add_scalar(0.5).detach().require_grad()))
            .collect();
        assert_same_on_both_paths(&format!("rhp ({preset})"), &model, &batch);
    }
    let stats = rhp_model::baselines::RunStatistics {
        xy_mean: [0.0, 0.0],
        xy_std: [20.0, 2.0],
        scales: OutputScales::ones(),
    };
    let cfg = rhp_model::baselines::LearnedConfig::new();
    device.seed(8);
    assert_same_on_both_paths("cs-lstm", &cfg.init_cs_lstm(&stats, &device), &batch);
    device.seed(9);
    assert_same_on_both_paths("s-lstm", &cfg.init_s_lstm(&stats, &device), &batch);
}
