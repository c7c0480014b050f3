//! Does the risk-horizon profiler respond to the window, and if not, why? Re-trains a run's
//! configuration from its own initialisation (same seed, same data order) and, every `--every`
//! steps, measures on a fixed batch of validation windows:
//! - the gradient norms reaching the profiler, the risk field, the decoder's risk attention and
//!   gate, against the decoder's queries (the loss's own scale);
//! - `tanh(g)` of the risk gate;
//! - the endpoint risks (mean, share of non-zero values) and the size of their part of the
//!   profiler's first layer against the intentions' part (`|W_r r|` vs `|W_i x_i|`), and how much
//!   each varies across windows;
//! - the horizon weights per intention before the average (their spread across windows and
//!   across intentions, and their entropy) and after it (as `train_log` reports them).
//!
//! One JSON line per probe on stdout.
//!
//! `cargo run -p rhp-train --example profiler_probe -- --store S --run R [--every 20] [--epochs E] [--gate open|off|as-is] [--form k=v,...]`
//!
//! `--gate open` starts the run's gate at g = 1 (tanh 0.76); `--gate off` trains the ungated
//! model (the paper's: `--form risk_gate=off`) from the same seed.
use burn::module::Module;
use burn::prelude::*;
use rhp_model::kind::Trainable;
use rhp_model::rhp::variant::RiskSource;
use rhp_model::{Batch, rhp::RhpModel};
use rhp_train::data::{StreamOptions, WindowFiles};
use rhp_train::run::{RunDir, load_intentions};

fn arg(name: &str) -> Option<String> {
    let args: Vec<String> = std::env::args().collect();
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1).cloned())
}

fn host<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_to_vec::<f32>()
        .expect("f32 tensor data")
}

/// The L2 norm of a parameter's gradient (0 where it has none).
fn grad_norm<const D: usize>(
    p: &burn::module::Param<Tensor<D>>,
    grads: &burn::tensor::Gradients,
) -> f64 {
    p.val().grad(grads).map_or(0.0, |g| {
        host(g.square().sum())
            .first()
            .map_or(0.0, |v| f64::from(*v).sqrt())
    })
}

/// Root of the summed squares of several norms.
fn combine(norms: &[f64]) -> f64 {
    norms.iter().map(|n| n * n).sum::<f64>().sqrt()
}

/// Mean over the other axes of the standard deviation along `axis` of `v` shaped `dims` (3-D).
fn spread_along(v: &[f32], dims: [usize; 3], axis: usize) -> f64 {
    let [a, b, c] = dims;
    let at = |i: usize, j: usize, k: usize| f64::from(v[(i * b + j) * c + k]);
    let len = dims[axis];
    let mut total = 0.0;
    let mut count = 0;
    let inner: [usize; 2] = match axis {
        0 => [b, c],
        1 => [a, c],
        _ => [a, b],
    };
    for x in 0..inner[0] {
        for y in 0..inner[1] {
            let vals: Vec<f64> = (0..len)
                .map(|z| match axis {
                    0 => at(z, x, y),
                    1 => at(x, z, y),
                    _ => at(x, y, z),
                })
                .collect();
            let mean = vals.iter().sum::<f64>() / len as f64;
            total += (vals.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / len as f64).sqrt();
            count += 1;
        }
    }
    total / count.max(1) as f64
}

/// Mean entropy (nats) of the rows of 5 weights in `v`.
fn entropy(v: &[f32]) -> f64 {
    let rows = v.len() / 5;
    v.chunks_exact(5)
        .map(|w| {
            w.iter()
                .map(|p| f64::from(*p))
                .filter(|p| *p > 0.0)
                .map(|p| -p * p.ln())
                .sum::<f64>()
        })
        .sum::<f64>()
        / rows.max(1) as f64
}

fn probe(model: &RhpModel, batch: &Batch, step: u64, cfg_loss: &rhp_model::loss::LossConfig) {
    let pred = model.forward(batch);
    let grads = cfg_loss.forward(model, &pred, batch).total.backward();
    let Some(profiler) = &model.profiler else {
        println!("{{\"step\": {step}, \"profiler\": null}}");
        return;
    };
    let lin = |l: &burn::nn::Linear| {
        combine(&[
            grad_norm(&l.weight, &grads),
            l.bias.as_ref().map_or(0.0, |b| grad_norm(b, &grads)),
        ])
    };
    let g_profiler = combine(&[
        lin(&profiler.embed_in),
        lin(&profiler.embed_out),
        grad_norm(&profiler.horizon, &grads),
        lin(&profiler.attn.query),
        lin(&profiler.attn.key),
        lin(&profiler.attn.value),
        lin(&profiler.attn.output),
    ]);
    let g_risk_in = grad_norm(&profiler.embed_in.weight, &grads);
    let g_field = grad_norm(&model.risk.raw, &grads);
    let g_risk_attn = combine(
        &model
            .decoder
            .risk_attn
            .iter()
            .flat_map(|a| [lin(&a.query), lin(&a.key), lin(&a.value), lin(&a.output)])
            .collect::<Vec<_>>(),
    );
    let g_gate = combine(
        &model
            .decoder
            .risk_gate
            .iter()
            .map(|g| grad_norm(g, &grads))
            .collect::<Vec<_>>(),
    );
    let g_queries = grad_norm(&model.decoder.queries, &grads);

    // The profiler's internals on the same batch, without gradients.
    let valid = model.valid();
    let inner = valid.profiler.as_ref().expect("the profiler");
    let out = valid.forward(
        &batch
            .clone()
            .to_device(&batch.hist.device().without_autodiff()),
    );
    let risk = out.endpoint_risk.clone().expect("endpoint risks");
    let [b, j, e, r] = risk.dims();
    let risk_host = host(risk.clone());
    let nonzero = risk_host.iter().filter(|v| **v > 1e-3).count() as f64 / risk_host.len() as f64;
    let mean_risk = risk_host.iter().map(|v| f64::from(*v)).sum::<f64>() / risk_host.len() as f64;
    // The first layer's two parts: W [4 + R, D] (Burn's Linear weight is [d_in, d_out]).
    let w = inner.embed_in.weight.val();
    let d = w.dims()[1];
    let w_int = w.clone().narrow(0, 0, 4);
    let w_risk = w.narrow(0, 4, r);
    let x_int = inner
        .intentions_scaled
        .clone()
        .reshape([j * e, 4])
        .matmul(w_int)
        .reshape([1, j, e, d]);
    let x_risk = risk
        .reshape([b * j * e, r])
        .matmul(w_risk)
        .reshape([b, j, e, d]);
    let norm = |t: Tensor<4>| -> f64 {
        let v = host(t.square().sum_dim(3).sqrt().mean());
        f64::from(v[0])
    };
    let int_part = norm(x_int);
    let risk_part = norm(x_risk.clone());
    // How much the risk part varies across windows (the only window-dependent input).
    let risk_part_spread = {
        let per = host(x_risk.square().sum_dim(3).sqrt().reshape([b, j, e]));
        spread_along(&per, [b, j, e], 0)
    };
    let (_, weights) = inner.forward_per_intention(out.endpoint_risk.expect("endpoint risks"));
    let (spread_windows, spread_intentions, entropy_intention, entropy_avg, spread_avg) =
        match weights {
            Some(w) => {
                let v = host(w.clone());
                let avg = host(w.mean_dim(1).reshape([b, e]));
                (
                    spread_along(&v, [b, j, e], 0),
                    spread_along(&v, [b, j, e], 1),
                    entropy(&v),
                    entropy(&avg),
                    spread_along(&avg, [b, 1, e], 0),
                )
            }
            None => (f64::NAN, f64::NAN, f64::NAN, f64::NAN, f64::NAN),
        };
    println!(
        "{{\"step\": {step}, \"gate\": {}, \"grad\": {{\"queries\": {g_queries:.3e}, \"profiler\": {g_profiler:.3e}, \"profiler_embed_in\": {g_risk_in:.3e}, \"risk_field\": {g_field:.3e}, \"decoder_risk_attn\": {g_risk_attn:.3e}, \"gate\": {g_gate:.3e}}}, \"risk\": {{\"mean\": {mean_risk:.4e}, \"nonzero_share\": {nonzero:.4}, \"embed_intention_part\": {int_part:.4}, \"embed_risk_part\": {risk_part:.4}, \"embed_risk_part_spread_across_windows\": {risk_part_spread:.4e}}}, \"weights\": {{\"per_intention_spread_across_windows\": {spread_windows:.4e}, \"per_intention_spread_across_intentions\": {spread_intentions:.4e}, \"per_intention_entropy\": {entropy_intention:.5}, \"averaged_entropy\": {entropy_avg:.5}, \"averaged_spread_across_windows\": {spread_avg:.4e}}}}}",
        model
            .risk_gate()
            .map_or("null".to_string(), |g| format!("{g:.4e}")),
    );
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    rhp_train::allocator::keep_freed_memory();
    let store = std::path::PathBuf::from(arg("--store").ok_or("--store STORE")?);
    let run = RunDir::new(&store, &arg("--run").ok_or("--run RUN")?);
    let every: u64 = arg("--every").map_or(Ok(20), |s| s.parse())?;
    let gate = arg("--gate").unwrap_or_else(|| "as-is".into());
    let open_gate = gate == "open";
    let mut cfg = run.read_config()?;
    if gate == "off" {
        cfg.model.gated_risk_memory = false;
    }
    // `--form k=v,...`: the run's model with some of its choices switched (same seed).
    if let Some(assignments) = arg("--form") {
        for a in assignments.split(',') {
            cfg.model.form.set(a)?;
        }
    }
    if let Some(e) = arg("--epochs") {
        cfg.epochs = e.parse()?;
    }
    let device = Device::flex().autodiff();
    let intentions = load_intentions(&run.intentions(), &device)?;
    device.seed(cfg.seed);
    let mut model = cfg.model.init(intentions, &device);
    if model.variant.risk_source() == RiskSource::None {
        return Err("the run's variant has no profiler".into());
    }
    if open_gate {
        // What the profiler does when P reaches the decoder from the first step.
        model.decoder.risk_gate = model
            .decoder
            .risk_gate
            .into_iter()
            // A new leaf: the shifted tensor must not carry the old one's graph.
            .map(|g| g.map(|t| t.add_scalar(1.0).detach().require_grad()))
            .collect();
    }
    let mut optim = cfg.optimizer();
    let files = WindowFiles::discover(&store, &cfg.datasets)?;
    let probe_batch = files
        .stream(StreamOptions {
            split: "val".into(),
            batch: 256,
            shuffle_buffer: 0,
            seed: 0,
            epoch: 0,
            prefetch: 1,
            shuffle: false,
            keep_last: true,
        })
        .next_batch(&device)?
        .ok_or("no validation windows")?;
    let mut step = 0u64;
    probe(&model, &probe_batch, step, &cfg.loss);
    for epoch in 0..cfg.epochs {
        let lr = cfg.lr_at(epoch);
        let mut stream = files.stream(StreamOptions {
            split: "train".into(),
            batch: cfg.batch,
            shuffle_buffer: cfg.shuffle_buffer,
            seed: cfg.seed,
            epoch,
            prefetch: 4,
            shuffle: true,
            keep_last: false,
        });
        while let Some(batch) = stream.next_batch(&device)? {
            let (m, _) = rhp_train::training::train_step(
                model,
                &mut optim,
                &batch,
                &rhp_train::training::Step::new(lr, &cfg.loss),
            );
            model = m;
            step += 1;
            if step.is_multiple_of(every) {
                probe(&model, &probe_batch, step, &cfg.loss);
            }
        }
        eprintln!("probe: epoch {} done ({step} steps)", epoch + 1);
    }
    probe(&model, &probe_batch, step, &cfg.loss);
    Ok(())
}
