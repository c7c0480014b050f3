//! Benchmark of the model on generated batches: training windows/s (batch 128) and batch-1
//! inference latency, for the highD configuration (D = 64, 1 + 1 layers, J = 100, c = 6).
//! Prints one JSON line per measurement. Used by `bench/train/bench.sh`.
//!
//! `cargo run --release -p rhp-train --example bench -- [--neighbours 8] [--steps 20] [--device cpu|ndarray|wgpu|cuda|tch|tch-cuda]`
#[path = "support/bench_args.rs"]
mod bench_args;

use bench_args::{arg, latency_ms};
use burn::grad_clipping::GradientClippingConfig;
use burn::optim::AdamConfig;
use burn::prelude::*;
use rhp_model::loss::LossConfig;
use rhp_model::rhp::config::{OutputScales, RhpConfig};
use rhp_schemas::risk::FieldParams;
use rhp_train::training::{Step, train_step};
use std::time::Instant;

fn main() {
    rhp_train::allocator::keep_freed_memory();
    let n: usize = arg("--neighbours", "8").parse().expect("--neighbours N");
    let steps: usize = arg("--steps", "20").parse().expect("--steps S");
    let batch: usize = arg("--batch", "128").parse().expect("--batch B");
    let runs: usize = arg("--latency-runs", "50")
        .parse()
        .expect("--latency-runs R");
    let name = arg("--device", "cpu");
    let device = rhp_train::device::plain_device(&name).unwrap_or_else(|e| {
        eprintln!("bench: {e}");
        std::process::exit(2)
    });
    let f = rhp_schemas::features::STEP_FEATURES.len();
    let cfg = RhpConfig::new(
        f,
        100,
        FieldParams::defaults_at(30.0, 1.9),
        OutputScales::ones(),
    );
    let ad = device.clone().autodiff();
    // The same initial weights on every backend: initialised on Flex (seeded), then loaded.
    let flex = Device::flex().autodiff();
    flex.seed(0);
    let init = cfg.init(rhp_model::synthetic::intentions(100, 0, &flex), &flex);
    let intentions = rhp_model::synthetic::intentions(100, 0, &ad);
    let mut model = cfg
        .init(intentions.clone(), &ad)
        .try_load_record(init.into_record())
        .expect("the record of the same configuration loads");
    let data = rhp_model::synthetic::full_batch(batch, n, f, 1, &ad);
    let loss = LossConfig::new();
    // Loss of the initial model on the fixed batch: equal across backends up to f32 rounding.
    let loss0 = loss.forward(&model, &model.forward(&data), &data).values()[0];
    // As in training (TrainConfig::optimizer) and in torch_rhp.py: Adam, global-norm clip at 5.
    let mut optim = AdamConfig::new()
        .with_grad_clipping(Some(GradientClippingConfig::Norm(5.0)))
        .init();
    for _ in 0..3 {
        model = train_step(model, &mut optim, &data, &Step::new(5e-4, &loss)).0;
    }
    let t = Instant::now();
    // Loss of the last timed step: below loss0 if the backend's gradients train the model.
    let mut loss_last = f64::NAN;
    for _ in 0..steps {
        let (next, values) = train_step(model, &mut optim, &data, &Step::new(5e-4, &loss));
        model = next;
        loss_last = values[0];
    }
    let secs = t.elapsed().as_secs_f64();
    let backend = &name;
    println!(
        "{{\"impl\": \"burn-{backend}\", \"what\": \"train\", \"neighbours\": {n}, \"batch\": {batch}, \"steps\": {steps}, \"samples_per_s\": {:.2}, \"loss0\": {loss0:.6}, \"loss_last\": {loss_last:.6}}}",
        (steps * batch) as f64 / secs
    );
    let model = model.valid();
    let one = rhp_model::synthetic::full_batch(1, n, f, 2, &device);
    let (median, p90) = latency_ms(runs, || {
        let p = model.forward(&one);
        let _ = p.mu.into_data();
    });
    println!(
        "{{\"impl\": \"burn-{backend}\", \"what\": \"infer\", \"neighbours\": {n}, \"batch\": 1, \"median_ms\": {:.3}, \"p90_ms\": {:.3}}}",
        median, p90
    );
}
