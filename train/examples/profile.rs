//! Where a training step's time goes: each part of the model timed alone, forward and
//! forward + backward (of the sum of its output), on the benchmark's generated batch of the highD
//! configuration. Medians over `--steps` repetitions, milliseconds, one JSON line per part.
//!
//! `cargo run --release -p rhp-train --example profile -- [--neighbours 8] [--steps 5] [--only PART]`
use burn::optim::AdamConfig;
use burn::prelude::*;
use rhp_model::loss::LossConfig;
use rhp_model::rhp::config::{OutputScales, RhpConfig};
use rhp_model::rhp::profiler::RiskFields;
use rhp_schemas::features::{HISTORY_STEPS, HORIZONS};
use rhp_schemas::risk::FieldParams;
use rhp_train::training::{Step, train_step};
#[path = "support/bench_args.rs"]
mod bench_args;

use bench_args::arg;
use std::time::Instant;

/// Median of `steps` timings of `f` (ms), after one warm-up call.
fn time(steps: usize, mut f: impl FnMut()) -> f64 {
    f();
    let mut t: Vec<f64> = (0..steps)
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    t.sort_by(|a, b| a.total_cmp(b));
    t[t.len() / 2]
}

fn main() {
    rhp_train::allocator::keep_freed_memory();
    let n: usize = arg("--neighbours", "8").parse().expect("--neighbours N");
    let steps: usize = arg("--steps", "5").parse().expect("--steps S");
    let b: usize = arg("--batch", "128").parse().expect("--batch B");
    // `--only PART` times one part (e.g. under `perf record`).
    let only = arg("--only", "");
    let want = |part: &str| only.is_empty() || only == part;
    let f = rhp_schemas::features::STEP_FEATURES.len();
    let cfg = RhpConfig::new(
        f,
        100,
        FieldParams::defaults_at(30.0, 1.9),
        OutputScales::ones(),
    );
    let device = Device::flex().autodiff();
    device.seed(0);
    let model = cfg.init(rhp_model::synthetic::intentions(100, 0, &device), &device);
    let data = rhp_model::synthetic::full_batch(b, n, f, 1, &device);
    let a = n + 1;
    let report = |part: &str, fwd: f64, both: f64| {
        println!(
            "{{\"part\": \"{part}\", \"neighbours\": {n}, \"forward_ms\": {fwd:.1}, \"forward_backward_ms\": {both:.1}}}"
        );
    };

    let hist = data.hist.clone();
    let enc = |backward: bool| {
        let ctx = model.encoder.forward(hist.clone(), data.hist_valid.clone());
        if backward {
            let _ = ctx.sum().backward();
        } else {
            let _ = ctx.into_data();
        }
    };
    if want("encoder") {
        report(
            "encoder",
            time(steps, || enc(false)),
            time(steps, || enc(true)),
        );
    }

    let d = cfg.d_model;
    let ctx = Tensor::<4>::random(
        [b, a, HISTORY_STEPS, d],
        burn::tensor::Distribution::Normal(0.0, 1.0),
        &device,
    )
    .require_grad();
    let coarse_head = model.coarse.as_ref().expect("rhp has the coarse head");
    let profiler = model.profiler.as_ref().expect("rhp has the profiler");
    let ends = Tensor::<4>::random(
        [b, n, HORIZONS, 4],
        burn::tensor::Distribution::Normal(0.0, 10.0),
        &device,
    )
    .require_grad();
    let ends_valid = data.endpoints_valid.clone().narrow(1, 1, n);
    let risk = |backward: bool| {
        let r = profiler.endpoint_risk(
            &model.risk,
            ends.clone(),
            ends_valid.clone(),
            RiskFields::Both,
            rhp_model::rhp::form::EndpointRiskForm::Totals,
        );
        if backward {
            let _ = r.sum().backward();
        } else {
            let _ = r.into_data();
        }
    };
    if want("endpoint_risk") {
        report(
            "endpoint_risk",
            time(steps, || risk(false)),
            time(steps, || risk(true)),
        );
    }
    let risk_in = Tensor::<4>::random(
        [b, 100, HORIZONS, 2],
        burn::tensor::Distribution::Uniform(0.0, 1.0),
        &device,
    )
    .require_grad();
    let prof = |backward: bool| {
        let (p, w) = profiler.forward(risk_in.clone());
        let s = p.sum() + w.expect("rhp has horizon weights").sum();
        if backward {
            let _ = s.backward();
        } else {
            let _ = s.into_data();
        }
    };
    if want("profiler") {
        report(
            "profiler",
            time(steps, || prof(false)),
            time(steps, || prof(true)),
        );
    }
    let memory = Tensor::<3>::random(
        [b, 100, d],
        burn::tensor::Distribution::Normal(0.0, 1.0),
        &device,
    )
    .require_grad();
    // Slices of the tracked `ctx` are taken inside each closure: a backward pass consumes the
    // graph of every node it reaches, so a slice taken once could not be differentiated twice.
    let dec = |backward: bool| {
        let ego_ctx = ctx.clone().narrow(1, 0, 1).reshape([b, HISTORY_STEPS, d]);
        let (raw, logits) = model.decoder.forward(ego_ctx, Some(memory.clone()));
        let s = raw.sum() + logits.sum();
        if backward {
            let _ = s.backward();
        } else {
            let _ = s.into_data();
        }
    };
    if want("decoder") {
        report(
            "decoder",
            time(steps, || dec(false)),
            time(steps, || dec(true)),
        );
    }
    let head = |backward: bool| {
        let last = ctx
            .clone()
            .narrow(2, HISTORY_STEPS - 1, 1)
            .reshape([b, a, d]);
        let c = coarse_head.forward(last);
        if backward {
            let _ = c.sum().backward();
        } else {
            let _ = c.into_data();
        }
    };
    if want("coarse_head") {
        report(
            "coarse_head",
            time(steps, || head(false)),
            time(steps, || head(true)),
        );
    }

    let loss = LossConfig::new();
    let full = |backward: bool| {
        let p = model.forward(&data);
        let l = loss.forward(&model, &p, &data);
        if backward {
            let _ = l.total.backward();
        } else {
            let _ = l.values();
        }
    };
    if want("model+loss") {
        report(
            "model+loss",
            time(steps, || full(false)),
            time(steps, || full(true)),
        );
    }
    let mut optim = AdamConfig::new().init();
    let mut m = Some(cfg.init(rhp_model::synthetic::intentions(100, 0, &device), &device));
    if want("train_step") {
        let step = time(steps, || {
            let cur = m.take().expect("model");
            m = Some(train_step(cur, &mut optim, &data, &Step::new(5e-4, &loss)).0);
        });
        report("train_step", step, step);
    }
}
