//! Benchmark of the authors' network trained their way (`--model authors`: their loss, dropout
//! 0.3 on the risk attention, Adam at 5e-4 with each of their three modules clipped to a global
//! norm of 10): training windows/s of one optimiser step and batch-1 inference latency, from
//! the weights and the batch that `bench/authors/bench_train.py write DIR` saved, so that the
//! PyTorch side (`bench_train.py time DIR`) runs the same network on the same windows. Before
//! timing, the loss of the initial network on that batch (dropout off) must equal PyTorch's
//! within 1e-5 relative (1e-4 on a GPU, against PyTorch's CPU loss). Prints one JSON line per measurement. Used by `bench/train/authors.sh`.
//!
//! `cargo run --release --example authors_bench -- --dir DIR [--dataset highd] [--steps 20] [--device cpu]`
#[path = "../tests/support/authors_fixture.rs"]
mod authors_fixture;
#[path = "support/bench_args.rs"]
mod bench_args;

use bench_args::{arg, latency_ms};
use burn::prelude::*;
use rhp_model::authors::AuthorsDataset;
use rhp_model::authors::model::{AuthorsModel, AuthorsTrainConfig};
use rhp_model::kind::{LossContext, Trainable};
use rhp_model::loss::LossConfig;
use rhp_train::training::train_step;
use std::time::Instant;

fn fail(message: String) -> ! {
    eprintln!("authors_bench: {message}");
    std::process::exit(2)
}

fn main() {
    rhp_train::allocator::keep_freed_memory();
    let dir = std::path::PathBuf::from(arg("--dir", "bench/out/authors-train/highd"));
    let ds: AuthorsDataset = arg("--dataset", "highd")
        .parse()
        .unwrap_or_else(|e| fail(format!("{e}")));
    let steps: usize = arg("--steps", "20").parse().expect("--steps S");
    let runs: usize = arg("--latency-runs", "50")
        .parse()
        .expect("--latency-runs R");
    let name = arg("--device", "cpu");
    let device = rhp_train::device::plain_device(&name).unwrap_or_else(|e| fail(format!("{e}")));
    let ad = device.clone().autodiff();
    let fx = authors_fixture::Fixture::at(ds, dir);
    let net = fx.net("init", &ad);
    let batch = fx.batch(0, &ad);
    let b = fx.get("s0.grid_feature").0[0];
    let weights = LossConfig::new();
    let ctx = LossContext {
        weights: &weights,
        epoch: 0,
    };
    // The same loss as PyTorch's on the same weights and windows, dropout off.
    let mut off = AuthorsTrainConfig::new(ds);
    off.risk_dropout = 0.0;
    let check = AuthorsModel::new(net.clone(), &off);
    let loss0 = check.loss(&check.predict(&batch), &batch, ctx).values()[0];
    let theirs = fx.scalar("s0.loss");
    let rel = (loss0 - theirs).abs() / theirs.abs().max(1e-12);
    // PyTorch's loss is its CPU's: a GPU's own reduction orders get more room.
    let tolerance = if name == "cpu" { 1e-5 } else { 1e-4 };
    if rel.is_nan() || rel >= tolerance {
        fail(format!(
            "the initial loss {loss0} differs from PyTorch's {theirs} (relative {rel:.2e})"
        ));
    }
    // As `rhp-train --model authors` trains: dropout on, one Adam (their three share every
    // setting and Adam is element-wise), each module clipped on its own.
    let mut model = AuthorsModel::new(net, &AuthorsTrainConfig::new(ds));
    let mut optim = authors_fixture::their_adam();
    let step = authors_fixture::their_first_epoch_step(&weights);
    for _ in 0..3 {
        model = train_step(model, &mut optim, &batch, &step).0;
    }
    let t = Instant::now();
    let mut loss_last = f64::NAN;
    for _ in 0..steps {
        let (next, values) = train_step(model, &mut optim, &batch, &step);
        model = next;
        loss_last = values[0];
    }
    let secs = t.elapsed().as_secs_f64();
    let n = ds.agents() - 1;
    let common = format!(
        "\"impl\": \"burn-{name}\", \"model\": \"authors\", \"dataset\": \"{}\", \"neighbours\": {n}",
        ds.folder()
    );
    println!(
        "{{{common}, \"what\": \"train\", \"batch\": {b}, \"steps\": {steps}, \"samples_per_s\": {:.2}, \"loss0\": {loss0:.6}, \"loss0_pytorch\": {theirs:.6}, \"loss_last\": {loss_last:.6}}}",
        (steps * b) as f64 / secs
    );
    let net = model.valid().net;
    let full = fx.batch(0, &device);
    let Some(a) = full.authors else {
        fail("the fixture's batch has no authors' inputs".into())
    };
    let mut one = a.input;
    one.grid = one.grid.narrow(0, 0, 1);
    one.adj = one.adj.narrow(0, 0, 1);
    one.direction = one.direction.narrow(0, 0, 1);
    let (median, p90) = latency_ms(runs, || {
        let _ = net.forward(&one).trajectory.into_data();
    });
    println!(
        "{{{common}, \"what\": \"infer\", \"batch\": 1, \"median_ms\": {:.3}, \"p90_ms\": {:.3}}}",
        median, p90
    );
}
