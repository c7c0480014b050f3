//! Tests of the whole model and its parts.
use super::config::*;
use super::decoder::*;
use super::layers::*;
use super::profiler::*;
use super::*;
use crate::loss::LossConfig;
use crate::rhp::form::{InputScale, ModelForm, ModelKept, Preset};
use crate::rhp::risk_field::RiskField;
use crate::rhp::variant::{RiskQuery, RiskSource, Variant};
use crate::synthetic;
use burn::module::{Module, Param};
use burn::nn::attention::{MhaInput, MultiHeadAttentionConfig};
use burn::nn::transformer::TransformerDecoderConfig;
use burn::nn::{Linear, LinearConfig, LstmConfig};
use burn::prelude::*;
use burn::tensor::activation::relu;
use rhp_schemas::features::{FUTURE_STEPS, HISTORY_STEPS, HORIZON_INDEX, HORIZONS, STEP_S};
use rhp_schemas::risk::FieldParams;

const F: usize = 6;

fn config(variant: Variant, j: usize) -> RhpConfig {
    RhpConfig::new(
        F,
        j,
        FieldParams::defaults_at(28.0, 1.9),
        OutputScales::ones(),
    )
    .with_variant(variant)
    .with_d_model(16)
    .with_n_heads(2)
    .with_d_ff(32)
    .with_modes(3)
}

fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().unwrap()
}

fn max_abs_diff(a: &Prediction, b: &Prediction) -> f32 {
    let d = |x: Tensor<4>, y: Tensor<4>| values((x - y).abs().max());
    [
        d(a.mu.clone(), b.mu.clone()),
        d(a.sigma.clone(), b.sigma.clone()),
        d(a.vel.clone(), b.vel.clone()),
        values((a.rho.clone() - b.rho.clone()).abs().max()),
        values((a.log_probs.clone() - b.log_probs.clone()).abs().max()),
    ]
    .iter()
    .flatten()
    .fold(0.0f32, |m, v| m.max(*v))
}

#[test]
fn shapes_probabilities_and_ranges() {
    let device = Device::flex();
    device.seed(1);
    let cfg = config(Variant::Rhp, 7);
    cfg.validate().unwrap();
    let model = cfg.init(synthetic::intentions(7, 1, &device), &device);
    let batch = synthetic::batch(3, 4, F, 2, &device);
    let p = model.forward(&batch);
    assert_eq!(p.mu.dims(), [3, 3, FUTURE_STEPS, 2]);
    assert_eq!(p.sigma.dims(), [3, 3, FUTURE_STEPS, 2]);
    assert_eq!(p.rho.dims(), [3, 3, FUTURE_STEPS]);
    assert_eq!(p.vel.dims(), [3, 3, FUTURE_STEPS, 2]);
    assert_eq!(p.coarse.as_ref().unwrap().dims(), [3, 5, HORIZONS, 4]);
    assert_eq!(
        p.endpoint_risk.as_ref().unwrap().dims(),
        [3, 7, HORIZONS, 2]
    );
    let probs = values(p.probs().sum_dim(1));
    assert!(probs.iter().all(|s| (s - 1.0).abs() < 1e-5), "{probs:?}");
    let w = values(p.horizon_weights.clone().unwrap().sum_dim(1));
    assert!(w.iter().all(|s| (s - 1.0).abs() < 1e-5), "{w:?}");
    assert!(values(p.sigma.clone()).iter().all(|s| *s > 0.0));
    assert!(values(p.rho.clone()).iter().all(|r| r.abs() < 1.0));
    assert!(values(p.mu.clone()).iter().all(|m| m.is_finite()));
}

#[test]
fn the_closed_risk_gate_keeps_p_out_until_it_opens() {
    let device = Device::flex();
    device.seed(5);
    let ego_ctx = Tensor::<3>::random(
        [2, HISTORY_STEPS, 16],
        burn::tensor::Distribution::Normal(0.0, 1.0),
        &device,
    );
    let p1 = Tensor::<3>::random(
        [2, 7, 16],
        burn::tensor::Distribution::Normal(0.0, 1.0),
        &device,
    );
    let p2 = Tensor::<3>::random(
        [2, 7, 16],
        burn::tensor::Distribution::Normal(0.0, 1.0),
        &device,
    );
    let diff = |d: &Decoder| {
        let (a, la) = d.forward(ego_ctx.clone(), Some(p1.clone()));
        let (b, lb) = d.forward(ego_ctx.clone(), Some(p2.clone()));
        values((a - b).abs().max())[0].max(values((la - lb).abs().max())[0])
    };
    let cfg = DecoderConfig::new(16, 2, 32, 2, 3);
    let mut gated = cfg.init(&device);
    assert_eq!(gated.risk_gate.len(), 2);
    assert_eq!(diff(&gated), 0.0, "a closed gate lets P through");
    gated.risk_gate = gated
        .risk_gate
        .into_iter()
        .map(|g| g.map(|t| t.add_scalar(0.5)))
        .collect();
    assert!(diff(&gated) > 1e-4, "an open gate must let P through");
    let ungated = cfg.clone().with_gated_risk_memory(false).init(&device);
    assert!(ungated.risk_gate.is_empty());
    assert!(diff(&ungated) > 1e-4);
}

#[test]
fn extreme_outputs_keep_sigma_positive_and_rho_inside() {
    // Push the decoder's raw outputs far out by scaling its output layer.
    let device = Device::flex();
    device.seed(3);
    let mut model = config(Variant::A, 0).init(Tensor::zeros([0, HORIZONS, 4], &device), &device);
    let w = model.decoder.out.weight.val().mul_scalar(1e4);
    model.decoder.out.weight = Param::from_tensor(w);
    let p = model.forward(&synthetic::batch(4, 2, F, 4, &device));
    assert!(
        values(p.sigma.clone())
            .iter()
            .all(|s| *s > 0.0 && s.is_finite())
    );
    assert!(values(p.rho.clone()).iter().all(|r| r.abs() < 1.0));
}

#[test]
fn no_neighbours_and_empty_slots_work() {
    let device = Device::flex();
    device.seed(5);
    let model = config(Variant::Rhp, 4).init(synthetic::intentions(4, 2, &device), &device);
    // N = 0: the ego alone.
    let p = model.forward(&synthetic::batch(2, 0, F, 6, &device));
    assert!(values(p.mu.clone()).iter().all(|m| m.is_finite()));
    let risk = values(p.endpoint_risk.clone().unwrap());
    assert!(
        risk.iter().all(|r| *r == 0.0),
        "no neighbour, no endpoint risk"
    );
    // N = 5 slots, all empty: the same prediction as N = 0.
    let mut rng_batch = synthetic::batch(2, 0, F, 6, &device);
    let pad = |t: Tensor<4>, n: usize| {
        let [b, _, x, y] = t.dims();
        Tensor::cat(vec![t, Tensor::zeros([b, n, x, y], &device)], 1)
    };
    let [b, _, h] = rng_batch.hist_valid.dims();
    rng_batch.hist = pad(rng_batch.hist, 5);
    rng_batch.endpoints = pad(rng_batch.endpoints, 5);
    let none = Tensor::<3>::zeros([b, 5, h], &device).greater_elem(0.5);
    rng_batch.hist_valid = Tensor::cat(vec![rng_batch.hist_valid, none], 1);
    let [_, _, e] = rng_batch.endpoints_valid.dims();
    rng_batch.endpoints_valid = Tensor::cat(
        vec![
            rng_batch.endpoints_valid,
            Tensor::<3>::zeros([b, 5, e], &device).greater_elem(0.5),
        ],
        1,
    );
    rng_batch.last_state = Tensor::cat(
        vec![rng_batch.last_state, Tensor::zeros([b, 5, 4], &device)],
        1,
    );
    let q = model.forward(&rng_batch);
    assert!(max_abs_diff(&p, &q) < 1e-5, "diff {}", max_abs_diff(&p, &q));
}

#[test]
fn padded_slots_do_not_change_the_output() {
    let device = Device::flex();
    device.seed(7);
    for variant in [Variant::Rhp, Variant::II, Variant::III, Variant::D] {
        let model = config(variant, 5).init(synthetic::intentions(5, 3, &device), &device);
        let batch = synthetic::batch(4, 6, F, 8, &device);
        let p = model.forward(&batch);
        // Garbage wherever a slot or step is missing.
        let garbage = |t: Tensor<4>, keep: Tensor<4, Bool>| {
            let noise = Tensor::<4>::random(
                t.dims(),
                burn::tensor::Distribution::Uniform(-50.0, 50.0),
                &device,
            );
            t.mask_where(keep.bool_not(), noise)
        };
        let mut g = batch.clone();
        let dims = batch.hist.dims();
        g.hist = garbage(
            batch.hist.clone(),
            batch.hist_valid.clone().unsqueeze_dim::<4>(3).expand(dims),
        );
        let dims = batch.endpoints.dims();
        g.endpoints = garbage(
            batch.endpoints.clone(),
            batch
                .endpoints_valid
                .clone()
                .unsqueeze_dim::<4>(3)
                .expand(dims),
        );
        let [b, a, _] = batch.last_state.dims();
        let keep = batch
            .agent_valid()
            .unsqueeze_dim::<3>(2)
            .expand([b, a, 4])
            .unsqueeze_dim::<4>(3);
        g.last_state =
            garbage(batch.last_state.clone().unsqueeze_dim::<4>(3), keep).reshape([b, a, 4]);
        let q = model.forward(&g);
        assert_eq!(max_abs_diff(&p, &q), 0.0, "variant {variant}");
    }
}

#[test]
fn every_variant_runs_and_differentiates() {
    let device = Device::flex().autodiff();
    device.seed(9);
    let batch = synthetic::batch(3, 3, F, 10, &device);
    for variant in Variant::ALL {
        let cfg = config(variant, 4);
        let model = cfg.init(synthetic::intentions(4, 4, &device), &device);
        assert_eq!(
            model.coarse.is_some(),
            variant.coarse_endpoints(),
            "{variant}"
        );
        assert_eq!(
            model.profiler.is_some(),
            variant.risk_source() != RiskSource::None,
            "{variant}"
        );
        let p = model.forward(&batch);
        let with_attention = matches!(
            variant.query(),
            RiskQuery::Learned | RiskQuery::Mean | RiskQuery::Horizon(_)
        ) && model.profiler.is_some();
        assert_eq!(p.horizon_weights.is_some(), with_attention, "{variant}");
        let loss = LossConfig::new().forward(&model, &p, &batch);
        let v = loss.values();
        assert!(v.iter().all(|x| x.is_finite()), "{variant}: {v:?}");
        assert_eq!(
            v[1] == 0.0,
            !variant.coarse_endpoints(),
            "{variant}: coarse term {}",
            v[1]
        );
        let grads = loss.total.backward();
        let g = model
            .decoder
            .queries
            .val()
            .grad(&grads)
            .expect("decoder queries get a gradient");
        assert!(values(g.abs().sum())[0] > 0.0, "{variant}");
        // The risk gate starts closed (g = 0), so at initialisation P's own gradient is 0
        // by design; the gate's is not (that is how it opens).
        assert_eq!(
            model.decoder.risk_gate.is_empty(),
            model.profiler.is_none(),
            "{variant}"
        );
        for gate in &model.decoder.risk_gate {
            let g = gate.val().grad(&grads).expect("the gate gets a gradient");
            assert!(values(g.abs().sum())[0] > 0.0, "{variant}: the gate opens");
        }
        if variant.risk_source() == RiskSource::Predicted {
            let mut model = model.clone();
            model.decoder.risk_gate = model
                .decoder
                .risk_gate
                .into_iter()
                .map(|g| g.map(|t| t.add_scalar(0.5)))
                .collect();
            let p = model.forward(&batch);
            let grads = LossConfig::new()
                .forward(&model, &p, &batch)
                .total
                .backward();
            let g = model
                .risk
                .raw
                .val()
                .grad(&grads)
                .expect("risk field gets a gradient");
            assert!(
                values(g.abs().sum())[0] > 0.0,
                "{variant}: risk field learns"
            );
        }
    }
}

/// A model of `variant` with `form` (built once per test: the device's seed is global, so
/// two builds in parallel tests need not draw the same weights).
fn with_form(variant: Variant, form: ModelForm, gated: bool, device: &Device) -> RhpModel {
    device.seed(17);
    config(variant, 4)
        .with_form(form)
        .with_gated_risk_memory(gated)
        .init(synthetic::intentions(4, 5, device), device)
}

/// `base` with one choice of [`ModelForm`] switched and every weight kept; the switch that
/// changes a parameter's shape (`endpoint_risk=directional`, the profiler's first layer
/// takes 8 risks instead of 2) gets that layer fresh.
fn switched(base: &RhpModel, assignment: &str, device: &Device) -> RhpModel {
    let mut m = base.clone();
    m.form.set(assignment).unwrap();
    match assignment {
        "causal_decoder=on" => m.decoder.causal = true,
        "horizon_norm=off" => m.profiler.as_mut().unwrap().horizon_norm = None,
        "risk_residual=plain" => m.decoder.risk_norm.clear(),
        "endpoint_risk=directional" => {
            let p = m.profiler.as_mut().unwrap();
            let d = p.embed_in.weight.dims()[1];
            p.embed_in = LinearConfig::new(4 + 8, d).init(device);
        }
        _ => {}
    }
    m
}

/// `output=direct`: the raw outputs are the positions and velocities themselves, where the
/// default adds them (scaled) to the constant-velocity extrapolation; nothing else moves.
#[test]
fn direct_outputs_are_the_residual_outputs_without_constant_velocity() {
    let device = Device::flex();
    let batch = synthetic::batch(3, 3, F, 21, &device);
    for variant in [Variant::A, Variant::B] {
        let base = with_form(variant, ModelForm::new(), true, &device);
        let res = base.forward(&batch);
        let dir = switched(&base, "output=direct", &device).forward(&batch);
        let [b, c, t, _] = res.mu.dims();
        // Constant velocity of the ego from its state at t0 (scales are 1 here).
        let v0 = batch
            .last_state
            .clone()
            .slice([0..b, 0..1, 2..4])
            .reshape([b, 1, 1, 2]);
        let times = Tensor::<1>::from_data(
            TensorData::new((1..=t).map(|k| (k as f64 * STEP_S) as f32).collect(), [t]),
            &device,
        )
        .reshape([1, 1, t, 1]);
        let p0 = batch
            .last_state
            .clone()
            .slice([0..b, 0..1, 0..2])
            .reshape([b, 1, 1, 2]);
        let cv = p0 + v0.clone() * times;
        assert!(
            max_diff(res.mu.clone() - cv, dir.mu.clone()) < 1e-4,
            "{variant}"
        );
        assert!(
            max_diff(res.vel.clone() - v0, dir.vel.clone()) < 1e-4,
            "{variant}"
        );
        assert!(max_diff(res.sigma.clone(), dir.sigma.clone()) == 0.0);
        assert!(
            max_diff(
                res.log_probs.clone().unsqueeze::<4>(),
                dir.log_probs.unsqueeze()
            ) == 0.0
        );
        assert_eq!(dir.mu.dims(), [b, c, t, 2]);
        if let (Some(cr), Some(cd)) = (res.coarse, dir.coarse) {
            // Coarse: [pos_t0, 0] + raw against cv_end + raw.
            let [_, a, e, _] = cr.dims();
            let last = batch.last_state.clone();
            let pos = last.clone().narrow(2, 0, 2).unsqueeze_dim::<4>(2);
            let vel = last.narrow(2, 2, 2).unsqueeze_dim::<4>(2);
            let horizon_t = Tensor::<1>::from_data(
                TensorData::new(
                    HORIZON_INDEX
                        .iter()
                        .map(|k| ((k + 1) as f64 * STEP_S) as f32)
                        .collect(),
                    [e],
                ),
                &device,
            )
            .reshape([1, 1, e, 1]);
            let cv_end = Tensor::cat(
                vec![
                    pos.clone() + vel.clone() * horizon_t,
                    vel.expand([b, a, e, 2]),
                ],
                3,
            );
            let start = Tensor::cat(
                vec![
                    pos.expand([b, a, e, 2]),
                    Tensor::zeros([b, a, e, 2], &device),
                ],
                3,
            );
            assert!(max_diff(cr - cv_end, cd - start) < 1e-4, "{variant} coarse");
        }
    }
}

/// `sigma=exp-clip`: sigma = exp(clip(raw)), rho = clip(raw) from the same raw outputs
/// that the default maps through softplus and tanh; nothing else moves.
#[test]
fn exp_clip_sigma_and_rho_come_from_the_same_raw_outputs() {
    let device = Device::flex();
    let batch = synthetic::batch(3, 3, F, 22, &device);
    let base = with_form(Variant::A, ModelForm::new(), true, &device);
    let soft = base.forward(&batch);
    let clip = switched(&base, "sigma=exp-clip", &device).forward(&batch);
    let raw_sigma = values(soft.sigma.clone())
        .iter()
        .map(|s| ((f64::from(*s) - SIGMA_FLOOR).exp() - 1.0).ln())
        .collect::<Vec<_>>();
    let want: Vec<f64> = raw_sigma
        .iter()
        .map(|r| r.clamp(LOG_SIGMA_MIN, LOG_SIGMA_MAX).exp())
        .collect();
    let got = values(clip.sigma.clone());
    for (g, w) in got.iter().zip(&want) {
        assert!((f64::from(*g) - w).abs() < 1e-3 * w.max(1.0), "{g} vs {w}");
    }
    let raw_rho = values(soft.rho.clone())
        .iter()
        .map(|r| (f64::from(*r) / RHO_MAX).atanh())
        .collect::<Vec<_>>();
    for (g, r) in values(clip.rho.clone()).iter().zip(&raw_rho) {
        assert!((f64::from(*g) - r.clamp(-RHO_CLIP, RHO_CLIP)).abs() < 1e-3);
    }
    assert!(max_diff(soft.mu, clip.mu) == 0.0);
    assert!(max_diff(soft.vel, clip.vel) == 0.0);
}

/// `risk_residual=plain`, `causal_decoder=on` and `endpoint_risk=directional` change the
/// decoder (or its risk input) and leave the encoder and coarse head as they are;
/// `detach_coarse=on` changes no value at all, only where gradients flow.
#[test]
fn decoder_and_risk_switches_change_only_their_part() {
    let device = Device::flex();
    let batch = synthetic::batch(3, 3, F, 23, &device);
    let base_model = with_form(Variant::Rhp, ModelForm::new(), false, &device);
    let base = base_model.forward(&batch);
    for assignment in [
        "risk_residual=plain",
        "causal_decoder=on",
        "endpoint_risk=directional",
        "detach_coarse=on",
        "horizon_norm=off",
    ] {
        let model = switched(&base_model, assignment, &device);
        let p = model.forward(&batch);
        let coarse = max_diff(base.coarse.clone().unwrap(), p.coarse.clone().unwrap());
        assert_eq!(coarse, 0.0, "{assignment} moved the coarse head");
        let moved = max_abs_diff(&base, &p);
        if assignment == "detach_coarse=on" {
            assert_eq!(moved, 0.0, "{assignment} changed a value");
        } else {
            assert!(moved > 1e-5, "{assignment} changed nothing");
        }
        match assignment {
            "risk_residual=plain" => {
                assert!(model.decoder.risk_norm.is_empty());
                assert_eq!(base_model.decoder.risk_norm.len(), 1);
            }
            "endpoint_risk=directional" => {
                assert_eq!(p.endpoint_risk.as_ref().unwrap().dims()[3], 8);
            }
            "horizon_norm=off" => {
                // The risks it embeds are the same; the weights over them are not.
                let risk = max_diff(
                    base.endpoint_risk.clone().unwrap(),
                    p.endpoint_risk.clone().unwrap(),
                );
                assert_eq!(risk, 0.0);
                let w = max_diff(
                    base.horizon_weights.clone().unwrap(),
                    p.horizon_weights.clone().unwrap(),
                );
                assert!(w > 1e-4, "the horizon weights did not move: {w}");
            }
            _ => {}
        }
    }
}

/// The horizon attention learns a weighting when its objective rewards one: reading the
/// risk at one horizon out of P, that horizon's weight grows far above 1/5 within a few
/// hundred Adam steps, with and without the horizon norm. (On the generated trajectories
/// the model's own loss leaves the weights near 1/5, `docs/deviations.md`: the gradient
/// path to them is not what keeps them flat.) The risks come from a local seeded generator;
/// the initialisation from the device's, which tests running beside this one also draw
/// from, so the bounds leave room for other initialisations (measured alone: 0.222 -> 0.662 with
/// the norm, 0.200 -> 0.754 without).
#[test]
fn the_horizon_weights_learn_when_the_objective_rewards_one_horizon() {
    use burn::optim::{AdamConfig, GradientsParams};
    use rand::{RngExt, SeedableRng};
    #[derive(Module, Debug)]
    struct ReadOne {
        profiler: Profiler,
        readout: Linear,
    }
    let device = Device::flex().autodiff();
    let (b, j, horizon) = (16, 4, 3);
    for norm in [true, false] {
        device.seed(5);
        let mut m = ReadOne {
            profiler: ProfilerConfig::new(16, 2, 2)
                .with_horizon_norm(norm)
                .init(synthetic::intentions(j, 5, &device), &device),
            readout: LinearConfig::new(16, 1).init(&device),
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let mut risks = || {
            let v: Vec<f32> = (0..b * j * HORIZONS * 2)
                .map(|_| rng.random_range(0.0..1.0))
                .collect();
            Tensor::<4>::from_data(TensorData::new(v, [b, j, HORIZONS, 2]), &device)
        };
        let probe = risks();
        let weight_at_horizon = |m: &ReadOne| {
            let (_, w) = m.profiler.forward_per_intention(probe.clone());
            values(w.unwrap().narrow(2, horizon, 1).mean())[0]
        };
        let before = weight_at_horizon(&m);
        let mut optim = AdamConfig::new().init();
        for _ in 0..400 {
            let risk = risks();
            let (p, _) = m.profiler.forward_per_intention(risk.clone());
            let read = dense(&m.readout, p).reshape([b, j]);
            let target = risk.narrow(2, horizon, 1).narrow(3, 0, 1).reshape([b, j]);
            let loss = (read - target).powi_scalar(2).mean();
            let grads = GradientsParams::from_grads(loss.backward(), &m);
            m = optim.step(1e-2, m, grads);
        }
        let after = weight_at_horizon(&m);
        eprintln!("horizon_norm {norm}: weight of the read horizon {before:.4} -> {after:.4}");
        assert!(
            (before - 0.2).abs() < 0.1,
            "{norm}: starts near 1/5: {before}"
        );
        assert!(
            after > 0.45 && after > before + 0.25,
            "{norm}: the read horizon's weight went from {before} to {after}"
        );
    }
}

/// The horizon attention's scores at initialisation: over the raw embeddings (RMS about
/// 0.1) the weights of every intention sit at 1/5; over LayerNorm outputs, as the model's
/// other attentions see them, they differ across intentions and horizons from the start.
/// Both forms are read from the same weights (the norm switched off on one copy), so the
/// comparison holds whatever the device's shared RNG drew.
#[test]
fn the_horizon_norm_puts_the_horizon_attention_out_of_its_uniform_start() {
    let device = Device::flex();
    let batch = synthetic::batch(4, 3, F, 29, &device);
    // Largest distance of any weight from 1/5.
    let spread = |model: &RhpModel| {
        let risk = model.forward(&batch).endpoint_risk.unwrap();
        let (_, w) = model.profiler.as_ref().unwrap().forward_per_intention(risk);
        values(w.unwrap().sub_scalar(0.2).abs().max())[0]
    };
    let mut ratios = Vec::new();
    for trial in 0..RATIO_TRIALS {
        device.seed(100 + trial as u64);
        let normed_model = config(Variant::Rhp, 4)
            .with_gated_risk_memory(false)
            .init(synthetic::intentions(4, 5, &device), &device);
        let raw_model = switched(&normed_model, "horizon_norm=off", &device);
        let (raw, normed) = (spread(&raw_model), spread(&normed_model));
        assert!(raw < 0.01, "raw embeddings: {raw}");
        ratios.push(normed / raw);
    }
    // Over 30 initialisations the ratio ran from 3.9 to 29 (median 13).
    ratios.sort_by(f32::total_cmp);
    let median = ratios[RATIO_TRIALS / 2];
    assert!(
        ratios[0] > 2.0 && median > 6.0,
        "normalised / raw spread ratios {ratios:?}"
    );
}
const RATIO_TRIALS: usize = 15;

/// `detach_coarse=on`: the risk path sends no gradient into the coarse head.
#[test]
fn detached_coarse_endpoints_take_no_gradient_from_the_risk_path() {
    let device = Device::flex().autodiff();
    let batch = synthetic::batch(3, 3, F, 24, &device);
    let base = with_form(Variant::Rhp, ModelForm::new(), false, &device);
    for (assignment, flows) in [("detach_coarse=off", true), ("detach_coarse=on", false)] {
        let model = switched(&base, assignment, &device);
        let p = model.forward(&batch);
        let grads = p.endpoint_risk.unwrap().sum().backward();
        let g = model
            .coarse
            .as_ref()
            .unwrap()
            .out
            .weight
            .val()
            .grad(&grads)
            .map_or(0.0, |g| values(g.abs().sum())[0]);
        assert_eq!(g > 0.0, flows, "{assignment}: coarse-head gradient {g}");
    }
}

/// The directional endpoint risks against an independent f64 computation: the features
/// crate's field per pair, split along the intention's axes by hand.
#[test]
fn directional_endpoint_risks_match_the_reference_components() {
    use rhp_features::risk::{AgentState, pair_risk_with};
    let device = Device::flex();
    let (b, n, j) = (2, 3, 4);
    let batch = synthetic::full_batch(b, n, F, 25, &device);
    let intentions = synthetic::intentions(j, 5, &device);
    let cfg = FieldParams::defaults_at(28.0, 1.9);
    let field = RiskField::init(&cfg, &device);
    let nbr = batch
        .endpoints
        .clone()
        .slice([0..b, 1..n + 1, 0..HORIZONS, 0..4]);
    let valid = batch
        .endpoints_valid
        .clone()
        .slice([0..b, 1..n + 1, 0..HORIZONS]);
    let got = values(rhp_kernels::risk::endpoint_risk_directional(
        &field.values(),
        &intentions,
        &nbr,
        &valid,
    ));
    let (iv, nv, vv) = (
        values(intentions),
        values(nbr),
        valid.into_data().try_to_vec::<bool>().unwrap(),
    );
    let p = FieldParams {
        gx: cfg.gx,
        gy: cfg.gy,
        bx: cfg.bx,
        by: cfg.by,
        d_star: cfg.d_star,
        t_star: cfg.t_star,
        bp: cfg.bp,
        bt: cfg.bt,
    };
    let state = |v: &[f32]| AgentState {
        x: v[0].into(),
        y: v[1].into(),
        vx: v[2].into(),
        vy: v[3].into(),
        heading: f64::from(v[3]).atan2(v[2].into()),
        width: 1.9,
    };
    let mut checked = 0;
    for s in 0..b {
        for ji in 0..j {
            for e in 0..HORIZONS {
                let ego = state(&iv[(ji * HORIZONS + e) * 4..][..4]);
                let mut want = [0.0f64; 8];
                for k in 0..n {
                    if !vv[(s * n + k) * HORIZONS + e] {
                        continue;
                    }
                    let other = state(&nv[((s * n + k) * HORIZONS + e) * 4..][..4]);
                    let r = pair_risk_with(&ego, &other, &p);
                    let (sin, cos) = ego.heading.sin_cos();
                    let (dx, dy) = (other.x - ego.x, other.y - ego.y);
                    let len = dx.hypot(dy);
                    let (ux, uy) = ((dx * cos + dy * sin) / len, (dy * cos - dx * sin) / len);
                    for (f, risk) in [r.subjective, r.objective].iter().enumerate() {
                        want[4 * f] += risk * ux.max(0.0);
                        want[4 * f + 1] += risk * (-ux).max(0.0);
                        want[4 * f + 2] += risk * uy.max(0.0);
                        want[4 * f + 3] += risk * (-uy).max(0.0);
                    }
                }
                let at = ((s * j + ji) * HORIZONS + e) * 8;
                for c in 0..8 {
                    let g = f64::from(got[at + c]);
                    assert!(
                        (g - want[c]).abs() < 1e-4 + 1e-3 * want[c],
                        "{s} {ji} {e} {c}: {g} vs {}",
                        want[c]
                    );
                    checked += usize::from(want[c] > 1e-3);
                }
            }
        }
    }
    assert!(
        checked > 10,
        "too few non-zero components to test ({checked})"
    );
}

/// `loss_units=metres`: the velocity and coarse MSE are plain; with scales of 2 they are 4
/// times the scaled terms, and the NLL and cross-entropy stay.
#[test]
fn metre_losses_are_the_scaled_ones_times_the_squared_scale() {
    let device = Device::flex();
    let batch = synthetic::batch(3, 3, F, 26, &device);
    device.seed(17);
    let mut cfg = config(Variant::B, 0);
    cfg.scales = OutputScales::new(vec![2.0; FUTURE_STEPS * 2], vec![2.0; FUTURE_STEPS * 2]);
    let base = cfg.init(Tensor::zeros([0, HORIZONS, 4], &device), &device);
    let mut terms = Vec::new();
    for assignment in ["loss_units=scales", "loss_units=metres"] {
        let model = switched(&base, assignment, &device);
        let p = model.forward(&batch);
        terms.push(LossConfig::new().forward(&model, &p, &batch).values());
    }
    let (scaled, metres) = (terms[0], terms[1]);
    assert!(
        (metres[1] - 4.0 * scaled[1]).abs() < 1e-4 * metres[1],
        "coarse {scaled:?} {metres:?}"
    );
    assert!(
        (metres[3] - 4.0 * scaled[3]).abs() < 1e-4 * metres[3],
        "vel {scaled:?} {metres:?}"
    );
    assert_eq!((metres[2], metres[4]), (scaled[2], scaled[4]));
}

/// `position_mse=on` adds the best mode's position MSE to the velocity term, computed here
/// from the predicted means and the true positions (metres, the best mode by mean error);
/// the paper preset's loss weights put 100 on the cross-entropy less 1.2 and 1/5 on the
/// coarse term (1/2 for SHRP2 alone).
#[test]
fn the_position_mse_and_the_paper_weights() {
    let device = Device::flex();
    let batch = synthetic::batch(3, 3, F, 28, &device);
    device.seed(18);
    let cfg = config(Variant::B, 0);
    let base = cfg.init(Tensor::zeros([0, HORIZONS, 4], &device), &device);
    let off = switched(&base, "loss_units=metres", &device);
    let on = switched(&off, "position_mse=on", &device);
    let p = on.forward(&batch);
    let (t_off, t_on) = (
        LossConfig::new().forward(&off, &p, &batch).values(),
        LossConfig::new().forward(&on, &p, &batch).values(),
    );
    // The position MSE of the best mode, from the host values.
    let best = values(crate::loss::best_mode(&p, &batch.ego_future).float());
    let mu = values(p.mu.clone());
    let fut = values(batch.ego_future.clone());
    let [b, c, t, _] = p.mu.dims();
    let mut sum = 0.0f64;
    for w in 0..b {
        let k = best[w] as usize;
        for s in 0..t {
            for d in 0..2 {
                let e = mu[((w * c + k) * t + s) * 2 + d] - fut[(w * t + s) * 4 + d];
                sum += f64::from(e) * f64::from(e);
            }
        }
    }
    let pos_mse = sum / (b * t) as f64;
    assert!(
        (t_on[3] - t_off[3] - pos_mse).abs() < 1e-4 * pos_mse.max(1.0),
        "vel {} -> {} with position MSE {pos_mse}",
        t_off[3],
        t_on[3]
    );
    assert_eq!((t_on[1], t_on[2], t_on[4]), (t_off[1], t_off[2], t_off[4]));
    // The paper's weights on the same terms.
    use crate::rhp::form::Preset;
    let w = LossConfig::of_preset(Preset::Paper, &["highD".to_string()]);
    let total = w.forward(&off, &p, &batch).values()[0];
    let want = 0.2 * t_off[1] + t_off[2] + t_off[3] + 100.0 * (t_off[4] - 1.2);
    assert!(
        (total - want).abs() < 1e-4 * want.abs(),
        "{total} vs {want}"
    );
    assert_eq!(
        LossConfig::of_preset(Preset::Paper, &["SHRP2".to_string()]).g1,
        0.5
    );
    let project = LossConfig::of_preset(Preset::Project, &["SHRP2".to_string()]);
    assert_eq!(
        (project.g0, project.g1, project.g2, project.ce_offset),
        (1.0, 1.0, 1.0, 0.0)
    );
}

/// The paper preset builds, runs and differentiates for every variant.
#[test]
fn the_paper_preset_runs_and_differentiates_for_every_variant() {
    let device = Device::flex().autodiff();
    let batch = synthetic::batch(3, 3, F, 27, &device);
    for variant in Variant::ALL {
        device.seed(19);
        let model = config(variant, 4)
            .with_form(crate::rhp::form::Preset::Paper.form())
            .with_gated_risk_memory(false)
            .init(synthetic::intentions(4, 4, &device), &device);
        let p = model.forward(&batch);
        if model.profiler.is_some() {
            assert_eq!(p.endpoint_risk.as_ref().unwrap().dims()[3], 8, "{variant}");
        }
        assert!(
            values(p.sigma.clone())
                .iter()
                .all(|s| *s >= 0.19 && *s <= 149.0)
        );
        assert!(values(p.rho.clone()).iter().all(|r| r.abs() <= 0.5));
        let loss = LossConfig::new().forward(&model, &p, &batch);
        assert!(loss.values().iter().all(|v| v.is_finite()), "{variant}");
        let grads = loss.total.backward();
        assert!(
            model.decoder.queries.val().grad(&grads).is_some(),
            "{variant}"
        );
        // The field learns wherever a risk it computes is above 0 (with direct outputs the
        // coarse endpoints start near each agent's position at t0, so variant C's 5 s risks,
        // between intentions 100 m ahead and those, are all 0 here).
        let used = |r: &Tensor<4>| match variant.query() {
            RiskQuery::LastOnly => r.clone().narrow(2, HORIZONS - 1, 1),
            _ => r.clone(),
        };
        let risky = p
            .endpoint_risk
            .as_ref()
            .is_some_and(|r| values(used(r)).iter().any(|v| *v > 1e-6));
        if variant.risk_source() == RiskSource::Predicted && risky {
            let g = model
                .risk
                .raw
                .val()
                .grad(&grads)
                .expect("risk field gradient");
            assert!(
                values(g.abs().sum())[0] > 0.0,
                "{variant}: the field learns"
            );
        }
        if variant == Variant::Rhp {
            assert!(risky, "RHP's batch has endpoint risk to learn from");
        }
    }
}

use rhp_kernels::test_support::max_diff;

#[test]
fn fused_lstm_matches_burns_lstm_values_and_gradients() {
    let device = Device::flex().autodiff();
    device.seed(11);
    let embed = LinearConfig::new(F, 16).init(&device);
    let lstm = LstmConfig::new(16, 16, true).init(&device);
    let normal = burn::tensor::Distribution::Normal(0.0, 1.0);
    let x = Tensor::<3>::random([5, HISTORY_STEPS, F], normal, &device);
    let pick = Tensor::<3>::random([5, HISTORY_STEPS, 16], normal, &device);
    // The fused recurrence (on Flex) and the composed one (every other backend's).
    let (w_x, w_h, bias) = lstm_weights(&lstm);
    for ours in [
        lstm_over_embedding(&embed, &lstm, x.clone()),
        lstm_steps(&embed, w_x.clone(), w_h.clone(), bias.clone(), x.clone()),
    ] {
        let burns = lstm.forward(relu(embed.forward(x.clone())), None).0;
        assert!(max_diff(ours.clone(), burns.clone()) < 1e-5);
        let g_ours = (ours * pick.clone()).sum().backward();
        let g_burns = (burns * pick.clone()).sum().backward();
        let params = [
            embed.weight.val(),
            lstm.input_gate.hidden_transform.weight.val(),
            lstm.forget_gate
                .as_ref()
                .unwrap()
                .input_transform
                .weight
                .val(),
            lstm.output_gate.hidden_transform.weight.val(),
            lstm.cell_gate.input_transform.weight.val(),
        ];
        for (k, w) in params.iter().enumerate() {
            let (a, b) = (w.grad(&g_ours).unwrap(), w.grad(&g_burns).unwrap());
            let scale = values(b.clone().abs().max())[0].max(1e-3);
            let diff = values((a - b).abs().max())[0];
            assert!(
                diff < 1e-4 * scale.max(1.0),
                "param {k}: {diff} (scale {scale})"
            );
        }
        let bias = lstm.cell_gate.hidden_transform.bias.as_ref().unwrap().val();
        let (a, b) = (bias.grad(&g_ours).unwrap(), bias.grad(&g_burns).unwrap());
        assert!(values((a - b).abs().max())[0] < 1e-4);
    }
    // Inference on plain Flex runs the fused forward without autodiff.
    let plain = Device::flex();
    let (embed, lstm) = (embed.valid(), lstm.valid());
    let x = x.inner();
    assert_eq!(rhp_kernels::on_fused_path(&x), cfg!(feature = "fused"));
    let ours = lstm_over_embedding(&embed, &lstm, x.clone());
    let burns = lstm.forward(relu(embed.forward(x)), None).0;
    assert_eq!(ours.device(), plain);
    assert!(max_diff(ours, burns) < 1e-5);
}

#[test]
fn single_query_attention_matches_burns_attention() {
    let device = Device::flex();
    device.seed(12);
    let attn = MultiHeadAttentionConfig::new(16, 4)
        .with_dropout(0.0)
        .init(&device);
    let normal = burn::tensor::Distribution::Normal(0.0, 1.0);
    let kv = Tensor::<3>::random([7, HORIZONS, 16], normal, &device);
    let query = Tensor::<3>::random([7, 1, 16], normal, &device);
    let out = attn.forward(MhaInput::new(query.clone(), kv.clone(), kv.clone()));
    let theirs = out.weights.reshape([7, 4, HORIZONS]).swap_dims(1, 2);
    // The fused kernel (Flex) and the composed maths (every other backend).
    for fusable in [true, false] {
        let (context, weights) = attend_one_with(&attn, query.clone(), kv.clone(), fusable);
        assert!(max_diff(context, out.context.clone()) < 1e-5);
        assert!(max_diff(weights, theirs.clone()) < 1e-6);
    }
}

#[test]
fn fused_single_query_attention_has_the_composed_gradients() {
    let device = Device::flex().autodiff();
    device.seed(13);
    let attn = MultiHeadAttentionConfig::new(16, 4)
        .with_dropout(0.0)
        .init(&device);
    let normal = burn::tensor::Distribution::Normal(0.0, 1.0);
    let kv = Tensor::<3>::random([6, HORIZONS, 16], normal, &device).require_grad();
    let query = Tensor::<3>::random([6, 1, 16], normal, &device).require_grad();
    let pick_c = Tensor::<3>::random([6, 1, 16], normal, &device);
    let pick_w = Tensor::<3>::random([6, HORIZONS, 4], normal, &device);
    let grads = |fusable: bool| {
        let (c, w) = attend_one_with(&attn, query.clone(), kv.clone(), fusable);
        let g = ((c * pick_c.clone()).sum() + (w * pick_w.clone()).sum()).backward();
        (
            kv.grad(&g).unwrap(),
            query.grad(&g).unwrap(),
            attn.query.weight.val().grad(&g).unwrap(),
            attn.key.weight.val().grad(&g).unwrap(),
            attn.value.weight.val().grad(&g).unwrap(),
        )
    };
    let (fused, composed) = (grads(true), grads(false));
    let close = |a: Tensor<3>, b: Tensor<3>, what: &str| {
        let scale = values(b.clone().abs().max())[0].max(1e-3);
        let diff = max_diff(a, b);
        assert!(
            diff < 1e-5 * scale.max(1.0),
            "{what}: {diff} (scale {scale})"
        );
    };
    close(fused.0, composed.0, "kv");
    close(fused.1, composed.1, "query");
    for (what, a, b) in [
        ("w_q", fused.2, composed.2),
        ("w_k", fused.3, composed.3),
        ("w_v", fused.4, composed.4),
    ] {
        close(a.unsqueeze(), b.unsqueeze(), what);
    }
}

#[test]
fn shared_memory_decoder_layer_matches_burns_layer() {
    let device = Device::flex();
    device.seed(13);
    let layer = TransformerDecoderConfig::new(16, 32, 2, 1).init(&device);
    let normal = burn::tensor::Distribution::Normal(0.0, 1.0);
    let (b, c) = (3, 4);
    let q = Tensor::<4>::random([b, c, FUTURE_STEPS, 16], normal, &device);
    let ctx = Tensor::<3>::random([b, HISTORY_STEPS, 16], normal, &device);
    let memory = ctx
        .clone()
        .unsqueeze_dim::<4>(1)
        .expand([b, c, HISTORY_STEPS, 16])
        .reshape([b * c, HISTORY_STEPS, 16]);
    for causal in [false, true] {
        let ours = decoder_layer(&layer.layers[0], q.clone(), &ctx, causal);
        let input = burn::nn::transformer::TransformerDecoderInput::new(
            q.clone().reshape([b * c, FUTURE_STEPS, 16]),
            memory.clone(),
        );
        let input = if causal {
            input.target_mask_attn(burn::nn::attention::generate_autoregressive_mask(
                b * c,
                FUTURE_STEPS,
                &device,
            ))
        } else {
            input
        };
        let theirs = layer.forward(input);
        assert!(
            max_diff(ours.reshape([b * c, FUTURE_STEPS, 16]), theirs) < 1e-5,
            "causal {causal}"
        );
    }
    // The causal layer's first step sees only itself: changing later steps leaves it.
    let later = q.clone().slice_assign(
        [0..b, 0..c, 1..FUTURE_STEPS, 0..16],
        Tensor::zeros([b, c, FUTURE_STEPS - 1, 16], &device),
    );
    let first = |x: Tensor<4>, causal: bool| {
        decoder_layer(&layer.layers[0], x, &ctx, causal).narrow(2, 0, 1)
    };
    assert!(max_diff(first(q.clone(), true), first(later.clone(), true)) < 1e-6);
    assert!(max_diff(first(q, false), first(later, false)) > 1e-3);
}

/// `attend_one_biased`: a bias b_l on token l's score multiplies its weight by e^(b_l) before
/// the weights are renormalised (computed here from the unbiased weights), and the context is
/// the attention's output projection of the value projection of the weighted keys.
#[test]
fn a_bias_on_the_scores_reweights_the_tokens_by_its_exponential() {
    let device = Device::flex();
    device.seed(13);
    let (s, l, d) = (3, 5, 8);
    let attn = MultiHeadAttentionConfig::new(d, 2).init(&device);
    let query = Tensor::<3>::random(
        [s, 1, d],
        burn::tensor::Distribution::Normal(0.0, 1.0),
        &device,
    );
    let kv = Tensor::<3>::random(
        [s, l, d],
        burn::tensor::Distribution::Normal(0.0, 1.0),
        &device,
    );
    let bias_v: Vec<f32> = (0..s * l)
        .map(|i| ((i * 7) % 5) as f32 * 0.4 - 0.8)
        .collect();
    let bias = Tensor::<2>::from_data(TensorData::new(bias_v.clone(), [s, l]), &device);
    let (_, plain) = attend_one(&attn, query.clone(), kv.clone());
    let (ctx, biased) = attend_one_biased(&attn, query.clone(), kv.clone(), bias);
    let (plain, biased) = (values(plain), values(biased));
    let h = 2;
    for si in 0..s {
        for hi in 0..h {
            let w: Vec<f64> = (0..l)
                .map(|li| plain[(si * l + li) * h + hi] as f64 * (bias_v[si * l + li] as f64).exp())
                .collect();
            let total: f64 = w.iter().sum();
            for li in 0..l {
                let got = biased[(si * l + li) * h + hi] as f64;
                assert!((got - w[li] / total).abs() < 1e-5, "{si} {hi} {li}: {got}");
            }
        }
    }
    // A zero bias is the plain attention, context included.
    let (ctx0, _) = attend_one_biased(
        &attn,
        query.clone(),
        kv.clone(),
        Tensor::zeros([s, l], &device),
    );
    let (ctx_plain, _) = attend_one_with(&attn, query, kv, false);
    assert!(values((ctx0 - ctx_plain).abs().max())[0] < 1e-5);
    assert_eq!(ctx.dims(), [s, 1, d]);
}

/// `risk_scale=log` feeds the profiler `ln(1 + r / 1e-4) / ln(1 + 1e4)`: the same profiler
/// fed those values (computed on the host) with `linear` gives the same memory and weights.
#[test]
fn the_log_risk_scale_is_the_linear_profiler_on_log_scaled_risks() {
    let device = Device::flex();
    device.seed(17);
    let (b, j) = (2, 4);
    let log_profiler = ProfilerConfig::new(16, 2, 2)
        .with_horizon_norm(true)
        .with_risk_scale(crate::rhp::form::RiskScale::Log)
        .init(synthetic::intentions(j, 3, &device), &device);
    let mut linear = log_profiler.clone();
    linear.risk_scale = crate::rhp::form::RiskScale::Linear;
    let raw: Vec<f32> = (0..b * j * HORIZONS * 2)
        .map(|i| [0.0, 1e-5, 1e-3, 0.05, 0.7, 1.3][i % 6])
        .collect();
    let scaled: Vec<f32> = raw
        .iter()
        .map(|r| ((1.0 + *r as f64 / 1e-4).ln() / (1.0 + 1e4f64).ln()) as f32)
        .collect();
    assert!(
        (scaled[2] - 0.2603).abs() < 1e-3,
        "1e-3 reads {}",
        scaled[2]
    );
    let t = |v: Vec<f32>| Tensor::<4>::from_data(TensorData::new(v, [b, j, HORIZONS, 2]), &device);
    let (p_log, w_log) = log_profiler.forward_per_intention(t(raw));
    let (p_lin, w_lin) = linear.forward_per_intention(t(scaled));
    assert!(values((p_log - p_lin).abs().max())[0] < 1e-5);
    assert!(values((w_log.unwrap() - w_lin.unwrap()).abs().max())[0] < 1e-6);
}

/// `uniform_weights` (the attribution probe) is the attention whose scores are all equal:
/// the same profiler with its key projection zeroed gives the same memory, and every weight
/// is 1/5.
#[test]
fn uniform_horizon_weights_are_the_attention_of_equal_scores() {
    let device = Device::flex();
    device.seed(19);
    let mut flat = ProfilerConfig::new(16, 2, 2)
        .with_horizon_norm(true)
        .init(synthetic::intentions(3, 4, &device), &device);
    flat.attn.key.weight = Param::from_tensor(flat.attn.key.weight.val().zeros_like());
    let mut uniform = flat.clone();
    uniform.uniform_weights = true;
    let risk = Tensor::<4>::random(
        [2, 3, HORIZONS, 2],
        burn::tensor::Distribution::Uniform(0.0, 1.0),
        &device,
    );
    let (p_flat, w_flat) = flat.forward_per_intention(risk.clone());
    let (p_uni, w_uni) = uniform.forward_per_intention(risk);
    assert!(values((w_flat.unwrap().sub_scalar(0.2)).abs().max())[0] < 1e-6);
    assert!(values((w_uni.unwrap().sub_scalar(0.2)).abs().max())[0] < 1e-7);
    assert!(values((p_flat - p_uni).abs().max())[0] < 1e-5);
}

/// `risk_entry=context`: the decoder has no risk cross-attention and no gate; P reaches the
/// prediction through the decoder layers' memory (another P, another prediction), and the
/// model equals one whose decoder is handed the history and P joined as its context.
#[test]
fn risk_in_context_joins_p_to_the_decoders_memory() {
    let device = Device::flex();
    device.seed(23);
    let model = config(Variant::III, 4)
        .with_form(ModelForm::new().with_risk_entry(crate::rhp::form::RiskEntry::Context))
        .init(synthetic::intentions(4, 5, &device), &device);
    assert!(model.decoder.risk_attn.is_empty() && model.decoder.risk_gate.is_empty());
    let batch = synthetic::batch(3, 3, F, 31, &device);
    let pred = model.forward(&batch);
    let d = 16;
    let ctx = Tensor::<3>::random(
        [3, HISTORY_STEPS, d],
        burn::tensor::Distribution::Normal(0.0, 1.0),
        &device,
    );
    let p = Tensor::<3>::random(
        [3, 4, d],
        burn::tensor::Distribution::Normal(0.0, 1.0),
        &device,
    );
    let (joined, _) = model.decoder.forward(ctx.clone(), Some(p.clone()));
    let mut plain = model.decoder.clone();
    plain.risk_in_context = false;
    let (by_hand, _) = plain.forward(Tensor::cat(vec![ctx.clone(), p.clone()], 1), None);
    assert!(values((joined.clone() - by_hand).abs().max())[0] < 1e-5);
    let (other, _) = model.decoder.forward(ctx, Some(p.mul_scalar(-1.0)));
    assert!(values((joined - other).abs().max())[0] > 1e-3);
    assert!(pred.horizon_weights.is_some());
}

/// `mode_loss=relaxed`: the NLL is the best mode's with weight 0.95 plus 0.05 shared by the
/// other modes, each mode's NLL computed here on the host from the bivariate Gaussian's
/// density; the best mode's term alone is the default's NLL.
#[test]
fn the_relaxed_mode_loss_weighs_every_modes_nll() {
    let device = Device::flex();
    let batch = synthetic::batch(3, 3, F, 33, &device);
    device.seed(21);
    let base = config(Variant::B, 0).init(Tensor::zeros([0, HORIZONS, 4], &device), &device);
    let relaxed = switched(&base, "mode_loss=relaxed", &device);
    let p = base.forward(&batch);
    let nll_best = LossConfig::new().forward(&base, &p, &batch).values()[2];
    let nll_relaxed = LossConfig::new().forward(&relaxed, &p, &batch).values()[2];
    let best = values(crate::loss::best_mode(&p, &batch.ego_future).float());
    let (mu, sigma, rho) = (
        values(p.mu.clone()),
        values(p.sigma.clone()),
        values(p.rho.clone()),
    );
    let fut = values(batch.ego_future.clone());
    let [b, c, t, _] = p.mu.dims();
    let nll = |w: usize, k: usize| -> f64 {
        (0..t)
            .map(|s| {
                let i = ((w * c + k) * t + s) * 2;
                let (sx, sy, r) = (
                    f64::from(sigma[i]),
                    f64::from(sigma[i + 1]),
                    f64::from(rho[(w * c + k) * t + s]),
                );
                let zx = (f64::from(fut[(w * t + s) * 4]) - f64::from(mu[i])) / sx;
                let zy = (f64::from(fut[(w * t + s) * 4 + 1]) - f64::from(mu[i + 1])) / sy;
                let q = (zx * zx + zy * zy - 2.0 * r * zx * zy) / (2.0 * (1.0 - r * r));
                (2.0 * std::f64::consts::PI * sx * sy * (1.0 - r * r).sqrt()).ln() + q
            })
            .sum::<f64>()
            / t as f64
    };
    let (mut want_best, mut want_relaxed) = (0.0, 0.0);
    for (w, k_best) in best.iter().enumerate() {
        let k_best = *k_best as usize;
        want_best += nll(w, k_best) / b as f64;
        for k in 0..c {
            let weight = if k == k_best {
                0.95
            } else {
                0.05 / (c - 1) as f64
            };
            want_relaxed += weight * nll(w, k) / b as f64;
        }
    }
    assert!(
        (nll_best - want_best).abs() < 1e-4 * want_best.abs().max(1.0),
        "{nll_best} vs {want_best}"
    );
    assert!(
        (nll_relaxed - want_relaxed).abs() < 1e-4 * want_relaxed.abs().max(1.0),
        "{nll_relaxed} vs {want_relaxed}"
    );
    assert!(
        (nll_relaxed - nll_best).abs() > 1e-3,
        "the other modes count"
    );
}

/// The ego's encoding of `batch` by `model`'s encoder (its t0 step, [B, D]).
fn ego_encoding(model: &RhpModel, batch: &Batch) -> Tensor<2> {
    let [b, _, t, f] = batch.hist.dims();
    let hist = (batch.hist.clone() - model.feature_mean.clone().reshape([1, 1, 1, f]))
        / model.feature_std.clone().reshape([1, 1, 1, f]);
    let ctx = model.encoder.forward(hist, batch.hist_valid.clone());
    let d = ctx.dims()[3];
    ctx.slice([0..b, 0..1, t - 1..t, 0..d]).reshape([b, d])
}

/// `batch` with one more neighbour slot, empty (no step present, zero features).
fn with_empty_slot(batch: &Batch) -> Batch {
    let [b, _, t, f] = batch.hist.dims();
    let device = batch.hist.device();
    let cat4 = |x: Tensor<4>, extra: Tensor<4>| Tensor::cat(vec![x, extra], 1);
    Batch {
        hist: cat4(batch.hist.clone(), Tensor::zeros([b, 1, t, f], &device)),
        hist_valid: Tensor::cat(
            vec![
                batch.hist_valid.clone(),
                Tensor::<3>::zeros([b, 1, t], &device).greater_elem(0.5),
            ],
            1,
        ),
        last_state: Tensor::cat(
            vec![batch.last_state.clone(), Tensor::zeros([b, 1, 4], &device)],
            1,
        ),
        ego_future: batch.ego_future.clone(),
        endpoints: cat4(
            batch.endpoints.clone(),
            Tensor::zeros([b, 1, HORIZONS, 4], &device),
        ),
        endpoints_valid: Tensor::cat(
            vec![
                batch.endpoints_valid.clone(),
                Tensor::<3>::zeros([b, 1, HORIZONS], &device).greater_elem(0.5),
            ],
            1,
        ),
        authors: None,
    }
}

/// `padding_mask`: with the mask (the default) an empty slot changes nothing in the ego's
/// encoding; without it (the authors' encoder) the slot's zeros are keys of the spatial
/// attention like any row, and the encoding moves.
#[test]
fn without_the_padding_mask_an_empty_slot_is_a_row_like_any_other() {
    let device = Device::flex();
    let batch = synthetic::full_batch(3, 2, F, 31, &device);
    let padded = with_empty_slot(&batch);
    let masked = with_form(Variant::A, ModelForm::new(), true, &device);
    // The same weights without the mask (as `RhpConfig::init` builds it for the form).
    let mut unmasked = masked.clone();
    unmasked.encoder.padding_mask = false;
    assert!(masked.encoder.padding_mask);
    let built = config(Variant::A, 4)
        .with_form(ModelForm::new().with_padding_mask(false))
        .init(synthetic::intentions(4, 5, &device), &device);
    assert!(!built.encoder.padding_mask, "the form reaches the encoder");
    let same = max_diff(
        ego_encoding(&masked, &batch),
        ego_encoding(&masked, &padded),
    );
    assert!(
        same < 1e-5,
        "with the mask an empty slot moved the ego by {same}"
    );
    let moved = max_diff(
        ego_encoding(&unmasked, &batch),
        ego_encoding(&unmasked, &padded),
    );
    assert!(
        moved > 1e-3,
        "without the mask an empty slot moved the ego by {moved} only"
    );
    // With every slot and step present there is nothing to mask: both encode alike.
    let mut whole = batch.clone();
    whole.hist_valid = whole
        .hist_valid
        .clone()
        .bool_or(whole.hist_valid.bool_not());
    let full = max_diff(
        ego_encoding(&masked, &whole),
        ego_encoding(&unmasked, &whole),
    );
    assert!(full < 1e-5, "every row present: {full}");
}

/// `input_scale=raw`: the network reads the features as they are (mean 0, std 1), whatever
/// statistics the configuration holds; `zscore` reads them over the statistics.
#[test]
fn raw_inputs_ignore_the_saved_statistics() {
    let device = Device::flex();
    let mean: Vec<f32> = (0..F).map(|i| i as f32 + 0.5).collect();
    let std: Vec<f32> = (0..F).map(|i| 2.0 + i as f32).collect();
    let build = |form: ModelForm| {
        config(Variant::A, 4)
            .with_input_norm(InputNorm::new(mean.clone(), std.clone()))
            .with_form(form)
            .init(synthetic::intentions(4, 5, &device), &device)
    };
    let z = build(ModelForm::new());
    assert_eq!(values(z.feature_mean.clone()), mean);
    assert_eq!(values(z.feature_std.clone()), std);
    let raw = build(ModelForm::new().with_input_scale(InputScale::Raw));
    assert_eq!(values(raw.feature_mean.clone()), vec![0.0; F]);
    assert_eq!(values(raw.feature_std.clone()), vec![1.0; F]);
}

/// The three switches parse, and the paper preset takes the authors' side of each.
#[test]
fn the_padding_input_and_kept_model_switches_parse_and_the_preset_takes_the_authors_side() {
    let mut form = ModelForm::new();
    assert!(form.padding_mask);
    assert_eq!(form.input_scale, InputScale::ZScore);
    assert_eq!(form.model_kept, ModelKept::Best);
    form.set("padding_mask=off").unwrap();
    form.set("input_scale=raw").unwrap();
    form.set("model_kept=last").unwrap();
    assert!(!form.padding_mask);
    assert_eq!(form.input_scale, InputScale::Raw);
    assert_eq!(form.model_kept, ModelKept::Last);
    assert!(form.set("input_scale=feet").is_err());
    assert!(form.set("model_kept=first").is_err());
    let paper = Preset::Paper.form();
    assert_eq!(
        (paper.padding_mask, paper.input_scale, paper.model_kept),
        (false, InputScale::Raw, ModelKept::Last)
    );
}
