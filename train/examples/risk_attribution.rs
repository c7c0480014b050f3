//! Where does a trained run's risk information enter its prediction? Evaluates the run's
//! model on a split's windows as it is and with one part of the risk path switched off at a
//! time (issue 28's attribution):
//! - `no risk`: the endpoint risks are 0 (a risk field of no reach: its four scales at the
//!   initialiser's smallest margin);
//! - `uniform weights`: the horizon attention's weights fixed at 1/5;
//! - `gate 0` / `gate 1`: `tanh(g)` of the decoder's risk gate forced to 0 / 1 (gated models);
//! - `ground-truth endpoints` / `constant-velocity endpoints` (runs whose risk comes from the
//!   coarse head): the same network with the endpoint risks computed from the neighbours'
//!   ground-truth futures (variant III's source) or their constant-velocity extrapolation
//!   (variant II's) instead of its own coarse endpoints. If the prediction improves with the
//!   ground truth, the endpoints hold the risk path back; if it does not, the profile does.
//!
//! For those runs a last line, `endpoints`, compares the coarse endpoints with the neighbours'
//! ground-truth states at the horizon ends (mean position error per horizon over the present
//! neighbours, m) and the endpoint risks they give with the ground truth's (Pearson
//! correlation over every window, intention, horizon and field, per horizon and in all; the
//! share of pairs where either is above 1e-6).
//!
//! One JSON line per probe on stdout: minADE and minFDE at 5 s (mean over windows of the best
//! of the c modes by ADE, as `train_log` reports them), the change against the model as it is,
//! and the horizon weights' spread across windows.
//!
//! `cargo run -p rhp-train --example risk_attribution -- --store S --run R [--split test] [--checkpoint best|last]`
use burn::module::Param;
use burn::prelude::*;
use rhp_model::kind::AnyModel;
use rhp_model::rhp::RhpModel;
use rhp_model::rhp::risk_field::RiskField;
use rhp_model::rhp::variant::{RiskSource, Variant};
use rhp_schemas::risk::FieldParams;
use rhp_train::data::{StreamOptions, WindowFiles};
use rhp_train::inference::Checkpoint;
use rhp_train::inference::load_any_run;
use rhp_train::metrics::min_ade_fde;

fn arg(name: &str) -> Option<String> {
    let args: Vec<String> = std::env::args().collect();
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1).cloned())
}

/// The model with every risk gate's `g` set to `g`.
fn with_gate(model: &RhpModel, g: f64) -> RhpModel {
    let mut m = model.clone();
    m.decoder.risk_gate = m
        .decoder
        .risk_gate
        .iter()
        .map(|p| Param::from_tensor(p.val().zeros_like().add_scalar(g)))
        .collect();
    m
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    rhp_train::allocator::keep_freed_memory();
    let store = std::path::PathBuf::from(arg("--store").ok_or("--store STORE")?);
    let run = arg("--run").ok_or("--run RUN")?;
    let split = arg("--split").unwrap_or_else(|| "test".into());
    let which = match arg("--checkpoint").as_deref() {
        None | Some("best") => Checkpoint::Best,
        Some("last") => Checkpoint::Last,
        Some(other) => return Err(format!("--checkpoint {other}: expected best or last").into()),
    };
    let device = Device::flex();
    let (cfg, model) = load_any_run(&store, &run, which, &device)?;
    let AnyModel::Rhp(model) = model else {
        return Err(format!("run {run} is not an RHP run").into());
    };
    if model.profiler.is_none() {
        return Err(format!("run {run}'s variant has no risk path").into());
    }
    let mut probes: Vec<(&str, RhpModel)> = vec![("as is", model.clone())];
    let mut no_risk = model.clone();
    let v = model
        .risk
        .values()
        .into_data()
        .convert::<f64>()
        .try_to_vec::<f64>()?;
    // The run's exponents, and scales of no reach (the initialiser's smallest margin, 1e-6).
    let reachless = FieldParams {
        gx: 0.0,
        gy: 0.0,
        bx: v[2],
        by: v[3],
        bp: v[4],
        bt: v[5],
        d_star: 0.0,
        t_star: 0.0,
    };
    no_risk.risk = RiskField::init(&reachless, &device);
    probes.push(("no risk", no_risk));
    let mut uniform = model.clone();
    if let Some(p) = uniform.profiler.as_mut() {
        p.uniform_weights = true;
    }
    probes.push(("uniform weights", uniform));
    if !model.decoder.risk_gate.is_empty() {
        probes.push(("gate 0", with_gate(&model, 0.0)));
        // tanh(20) is 1 in f32.
        probes.push(("gate 1", with_gate(&model, 20.0)));
    }
    let predicted = model.variant.risk_source() == RiskSource::Predicted;
    let truth_probe = probes.len();
    if predicted {
        for (name, variant) in [
            ("ground-truth endpoints", Variant::III),
            ("constant-velocity endpoints", Variant::II),
        ] {
            let mut m = model.clone();
            m.variant = variant;
            probes.push((name, m));
        }
    }
    let mut agreement = Agreement::default();
    let files = WindowFiles::discover(&store, &cfg.datasets)?;
    let mut sums = vec![(0.0f64, 0.0f64); probes.len()];
    let mut weights: Vec<Vec<Vec<f32>>> = vec![Vec::new(); probes.len()];
    let mut windows = 0usize;
    let mut stream = files.stream(StreamOptions {
        split: split.clone(),
        batch: 256,
        shuffle_buffer: 0,
        seed: 0,
        epoch: 0,
        prefetch: 2,
        shuffle: false,
        keep_last: true,
    });
    while let Some(batch) = stream.next_batch(&device)? {
        let b = batch.len();
        let mut risks: Vec<Option<Tensor<4>>> = Vec::new();
        let mut coarse = None;
        for (k, (_, m)) in probes.iter().enumerate() {
            let pred = m.forward(&batch);
            if predicted && (k == 0 || k == truth_probe) {
                risks.push(pred.endpoint_risk.clone());
                if k == 0 {
                    coarse = pred.coarse.clone();
                }
            }
            let (ade, fde) = min_ade_fde(&pred, &batch.ego_future);
            sums[k].0 += ade * b as f64;
            sums[k].1 += fde * b as f64;
            if let Some(w) = pred.horizon_weights {
                let v = w.into_data().convert::<f32>().try_to_vec::<f32>()?;
                weights[k].extend(v.chunks(5).map(<[f32]>::to_vec));
            }
        }
        if let (Some(coarse), [Some(own), Some(truth)]) = (coarse, risks.as_slice()) {
            agreement.add(&batch, coarse, own.clone(), truth.clone())?;
        }
        windows += b;
    }
    if windows == 0 {
        return Err(format!("no {split} windows").into());
    }
    let base = (sums[0].0 / windows as f64, sums[0].1 / windows as f64);
    for (k, (name, _)) in probes.iter().enumerate() {
        let (ade, fde) = (sums[k].0 / windows as f64, sums[k].1 / windows as f64);
        // Standard deviation of each horizon's weight across windows.
        let spread: Vec<f64> = (0..5)
            .map(|h| {
                let v: Vec<f64> = weights[k].iter().map(|w| w[h] as f64).collect();
                if v.is_empty() {
                    return 0.0;
                }
                let mean = v.iter().sum::<f64>() / v.len() as f64;
                (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / v.len() as f64).sqrt()
            })
            .collect();
        println!(
            "{}",
            serde_json::json!({
                "run": run, "split": split, "windows": windows, "probe": name,
                "min_ade_m": ade, "min_fde_m": fde,
                "min_fde_change": fde / base.1 - 1.0,
                "weight_spread": spread,
            })
        );
    }
    if predicted {
        println!(
            "{}",
            serde_json::json!({
                "run": run, "split": split, "windows": windows, "probe": "endpoints",
                "coarse_error_m": agreement.errors(),
                "risk_correlation": agreement.correlations(),
                "risk_correlation_all": agreement.all.correlation(),
                "share_nonzero_own": agreement.nonzero[0] as f64 / agreement.pairs.max(1) as f64,
                "share_nonzero_truth": agreement.nonzero[1] as f64 / agreement.pairs.max(1) as f64,
            })
        );
    }
    Ok(())
}

/// Running sums of a Pearson correlation.
#[derive(Default, Clone, Copy)]
struct Pearson {
    n: f64,
    x: f64,
    y: f64,
    xx: f64,
    yy: f64,
    xy: f64,
}

impl Pearson {
    fn add(&mut self, x: f64, y: f64) {
        self.n += 1.0;
        self.x += x;
        self.y += y;
        self.xx += x * x;
        self.yy += y * y;
        self.xy += x * y;
    }

    /// The correlation, or null where either side does not vary.
    fn correlation(&self) -> Option<f64> {
        let cov = self.xy - self.x * self.y / self.n;
        let vx = self.xx - self.x * self.x / self.n;
        let vy = self.yy - self.y * self.y / self.n;
        (vx > 0.0 && vy > 0.0).then(|| cov / (vx * vy).sqrt())
    }
}

/// The coarse endpoints against the ground truth, and the risks they give against the
/// ground truth's.
#[derive(Default)]
struct Agreement {
    /// Summed position error and count per horizon.
    error: [(f64, f64); 5],
    per_horizon: [Pearson; 5],
    all: Pearson,
    pairs: u64,
    nonzero: [u64; 2],
}

impl Agreement {
    /// One batch: `coarse` [B, A, 5, 4], both risks [B, J, 5, R].
    fn add(
        &mut self,
        batch: &rhp_model::Batch,
        coarse: Tensor<4>,
        own: Tensor<4>,
        truth: Tensor<4>,
    ) -> Result<(), Box<dyn std::error::Error>> {
        let [b, a, e, _] = coarse.dims();
        let valid = batch.endpoints_valid.clone().bool_and(
            batch
                .agent_valid()
                .unsqueeze_dim::<3>(2)
                .expand([b as i64, a as i64, e as i64]),
        );
        let err = (coarse.narrow(3, 0, 2) - batch.endpoints.clone().narrow(3, 0, 2))
            .square()
            .sum_dim(3)
            .sqrt()
            .reshape([b, a, e]);
        let err = err.into_data().convert::<f32>().try_to_vec::<f32>()?;
        let valid = valid.into_data().convert::<bool>().try_to_vec::<bool>()?;
        // Neighbours only: slot 0 is the ego.
        for i in 0..b {
            for s in 1..a {
                for h in 0..e {
                    let k = (i * a + s) * e + h;
                    if valid[k] {
                        self.error[h].0 += f64::from(err[k]);
                        self.error[h].1 += 1.0;
                    }
                }
            }
        }
        let [_, j, _, r] = own.dims();
        let own = own.into_data().convert::<f32>().try_to_vec::<f32>()?;
        let truth = truth.into_data().convert::<f32>().try_to_vec::<f32>()?;
        for (k, (&x, &y)) in own.iter().zip(&truth).enumerate() {
            let h = (k / r) % e;
            let (x, y) = (f64::from(x), f64::from(y));
            self.per_horizon[h].add(x, y);
            self.all.add(x, y);
            self.pairs += 1;
            self.nonzero[0] += u64::from(x > 1e-6);
            self.nonzero[1] += u64::from(y > 1e-6);
        }
        debug_assert_eq!(own.len(), b * j * e * r);
        Ok(())
    }

    fn errors(&self) -> Vec<f64> {
        self.error.iter().map(|(s, n)| s / n.max(1.0)).collect()
    }

    fn correlations(&self) -> Vec<Option<f64>> {
        self.per_horizon.iter().map(Pearson::correlation).collect()
    }
}
