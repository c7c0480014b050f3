//! The authors' training step here against theirs in PyTorch, step for step: the committed
//! fixtures (bench/authors/make_train_fixtures.py: their modules' initial state dicts, three
//! batches in their loader's layout, their loss terms, gradients and the parameters after
//! three optimiser steps, dropout off) go through `rhp_train`'s own step (the loss of
//! `authors::loss`, the clipping of each of their three modules to a global norm of 10, Adam,
//! the learning-rate decay crossed once).
#[path = "support/authors_fixture.rs"]
mod authors_fixture;

use authors_fixture::{Fixture, Stored, THEIR_LR, read_all, their_adam, their_first_epoch_step};
use burn::optim::{AdamConfig, GradientsParams};
use burn::prelude::*;
use rhp_model::authors::AuthorsDataset;
use rhp_model::authors::model::{AuthorsModel, AuthorsTrainConfig, CLIP_NORM};
use rhp_model::authors::net::StateDictEntry;
use rhp_model::authors::templates::Templates;
use rhp_model::kind::{LossContext, Trainable};
use rhp_model::loss::LossConfig;
use rhp_train::training::{Step, train_step};
use std::collections::HashMap;

/// One state-dict tensor cut into its parts: (exact zero gradient, ours, theirs) per part.
type Parts<'a> = Vec<(bool, &'a [f32], &'a [f64])>;

/// Relative difference of two tensors: max |a - b| over max |b| (a non-finite value on either
/// side is an infinite difference).
fn rel(a: &[f32], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    let scale = b.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(1e-30);
    a.iter()
        .zip(b)
        .map(|(x, y)| {
            let d = (*x as f64 - y).abs();
            if d.is_finite() { d } else { f64::INFINITY }
        })
        .fold(0.0, f64::max)
        / scale
}

/// Whether part `part` of state-dict tensor `key` has an exact gradient of 0: the key bias of
/// a softmax attention (it shifts every score of a query alike: their custom attentions'
/// `kff` / `kt` biases, and the middle third of every `in_proj_bias`), or a bias added to every
/// mode's probability logit alike (`mlp_prob`, `prob_predictor`). Both frameworks compute
/// round-off there, and Adam turns round-off into steps of up to the learning rate: such a
/// part is compared by those bounds, not value for value.
fn exact_zero_gradient(key: &str, part: usize) -> bool {
    key.ends_with(".kff.bias")
        || key.ends_with(".kt.bias")
        || key == "mlp_prob.bias"
        || key == "prob_predictor.bias"
        || (key.ends_with("in_proj_bias") && part == 1)
}

/// The parts of a state-dict tensor (ours from the parameters, theirs cut to the same
/// lengths), with whether each has an exact gradient of 0.
fn parts<'a>(
    e: &StateDictEntry,
    by_id: &'a HashMap<burn::module::ParamId, Vec<f32>>,
    theirs: &'a [f64],
) -> Option<Parts<'a>> {
    let mut out = Vec::new();
    let mut at = 0;
    for (k, id) in e.parts.iter().enumerate() {
        let ours = by_id.get(id)?;
        out.push((
            exact_zero_gradient(&e.key, k),
            ours.as_slice(),
            &theirs[at..at + ours.len()],
        ));
        at += ours.len();
    }
    assert_eq!(at, theirs.len(), "{}", e.key);
    Some(out)
}

/// A state-dict tensor assembled from its parameters' values.
fn assemble(
    e: &StateDictEntry,
    by_id: &HashMap<burn::module::ParamId, Vec<f32>>,
) -> Option<Vec<f32>> {
    let mut v = Vec::new();
    for id in &e.parts {
        v.extend_from_slice(by_id.get(id)?);
    }
    Some(v)
}

fn max_abs(v: impl Iterator<Item = f64>) -> f64 {
    v.fold(0.0, |m, x| m.max(x.abs()))
}

const MODULES: [&str; 3] = ["gda", "f", "g"];

fn training_config(ds: AuthorsDataset) -> AuthorsTrainConfig {
    let mut cfg = AuthorsTrainConfig::new(ds);
    cfg.risk_dropout = 0.0;
    cfg
}

/// Step 0: the loss terms and every parameter's gradient against theirs.
fn first_step_terms_and_gradients(ds: AuthorsDataset) {
    let fx = Fixture::load(ds);
    let dev = Device::flex().autodiff();
    let model = AuthorsModel::new(fx.net("init", &dev), &training_config(ds));
    let batch = fx.batch(0, &dev);
    let weights = LossConfig::new();
    let epoch = fx.scalar("s0.epoch") as usize;
    let out = model.predict(&batch);
    let terms = model.loss(
        &out,
        &batch,
        LossContext {
            weights: &weights,
            epoch,
        },
    );
    let v = terms.values();
    for (name, ours) in [
        ("loss", v[0]),
        ("loss_goal", v[1]),
        ("loss_nll", v[2]),
        ("loss_mse", v[3]),
        ("loss_cls", v[4]),
    ] {
        let theirs = fx.scalar(&format!("s0.{name}"));
        let r = (ours - theirs).abs() / theirs.abs().max(1e-12);
        eprintln!("{ds} {name}: ours {ours:.8e} theirs {theirs:.8e} rel {r:.2e}");
        assert!(r < 1e-5, "{ds} {name}: {ours} vs {theirs} ({r:.2e})");
    }
    // A changed loss weight would show: their total with the other dataset's goal divisor is
    // far from theirs.
    let other = match ds {
        AuthorsDataset::HighD => 2.0,
        AuthorsDataset::Shrp2 => 5.0,
    };
    let changed = v[2] + 100.0 * (v[4] - 1.2) + v[3] + v[1] / other;
    let theirs = fx.scalar("s0.loss");
    assert!(
        (changed - theirs).abs() / theirs.abs() > 1e-3,
        "a changed goal weight must show: {changed} vs {theirs}"
    );
    let grads = GradientsParams::from_grads(terms.total.backward(), &model);
    let by_id = rhp_model::params::grads_by_id(&model, &grads);
    let (mut compared, mut worst) = (0, 0.0f64);
    for (module, entries) in MODULES.iter().zip(model.net.state_dict_layout()) {
        // The module's largest gradient: the scale of its round-off.
        let prefix = format!("s0.grad.{module}.");
        let module_scale = max_abs(
            fx.steps
                .iter()
                .filter(|(k, _)| k.starts_with(&prefix))
                .flat_map(|(_, (_, v))| v.iter().copied()),
        );
        for e in entries {
            let key = format!("{prefix}{}", e.key);
            let Some((shape, theirs)) = fx.steps.get(&key) else {
                // No gradient in PyTorch (the encoder's unused spatial ffn, highD's risk_para):
                // none here either, or only zeros.
                if let Some(ours) = assemble(&e, &by_id) {
                    assert!(
                        ours.iter().all(|g| *g == 0.0),
                        "{ds} {key}: a gradient where PyTorch has none"
                    );
                }
                continue;
            };
            assert_eq!(shape, &e.shape, "{key}");
            let Some(parts) = parts(&e, &by_id, theirs) else {
                panic!("{ds} {key}: PyTorch has a gradient, we have none");
            };
            for (k, (zero, ours, theirs)) in parts.into_iter().enumerate() {
                if zero {
                    let (a, b) = (
                        max_abs(ours.iter().map(|x| *x as f64)),
                        max_abs(theirs.iter().copied()),
                    );
                    assert!(
                        a <= 1e-6 * module_scale && b <= 1e-6 * module_scale,
                        "{ds} {key} part {k}: an exact-zero gradient at {a:.2e} (ours) / {b:.2e} (theirs) of {module_scale:.2e}"
                    );
                } else {
                    let r = rel(ours, theirs);
                    assert!(
                        r < 1e-4,
                        "{ds} gradient {key} part {k}: relative difference {r:.2e}"
                    );
                    worst = worst.max(r);
                    compared += 1;
                }
            }
        }
    }
    eprintln!("{ds}: {compared} gradients compared, worst relative difference {worst:.2e}");
    assert!(compared > 60, "{ds}: {compared} gradients compared");
}

/// Three optimiser steps (their schedule crosses one decay) against their parameters; returns
/// the worst relative difference (max-abs difference over max-abs value, per tensor).
fn three_steps(ds: AuthorsDataset, per_tensor: bool) -> f64 {
    let fx = Fixture::load(ds);
    let dev = Device::flex().autodiff();
    let cfg = training_config(ds);
    let mut model = AuthorsModel::new(fx.net("init", &dev), &cfg);
    // One Adam over all parameters with their settings (lr 5e-4, betas 0.9 / 0.999, eps 1e-8):
    // their three optimisers take the same element-wise steps.
    let mut optim = if per_tensor {
        AdamConfig::new()
            .with_epsilon(1e-8)
            .with_grad_clipping(Some(burn::grad_clipping::GradientClippingConfig::Norm(
                CLIP_NORM,
            )))
            .init()
    } else {
        their_adam()
    };
    let weights = LossConfig::new();
    let mut lr_sum = 0.0;
    for s in 0..3 {
        let epoch = fx.scalar(&format!("s{s}.epoch")) as usize;
        let lr = THEIR_LR * cfg.lr_decay().powi(epoch as i32);
        let theirs_lr = fx.scalar(&format!("s{s}.lr"));
        assert!(
            (lr - theirs_lr).abs() <= 1e-12 * theirs_lr,
            "{lr} vs {theirs_lr}"
        );
        lr_sum += lr;
        let batch = fx.batch(s, &dev);
        let step = Step {
            lr,
            loss: &weights,
            epoch,
            clip: (!per_tensor).then_some(f64::from(CLIP_NORM)),
        };
        let (m, v) = train_step(model, &mut optim, &batch, &step);
        model = m;
        let theirs = fx.scalar(&format!("s{s}.loss"));
        if !per_tensor {
            let r = (v[0] - theirs).abs() / theirs.abs();
            assert!(
                r < 1e-5,
                "{ds} step {s} loss {} vs {theirs} ({r:.2e})",
                v[0]
            );
        }
    }
    let read = |which: &str| -> [HashMap<String, Stored>; 3] {
        MODULES.map(|m| {
            read_all(&fx.dir.join(format!("{which}_{m}.tar")))
                .into_iter()
                .collect()
        })
    };
    let (finals, inits) = (read("final"), read("init"));
    let values = rhp_model::params::values_by_id(&model);
    let (mut worst, mut worst_update) = (0.0f64, 0.0f64);
    let mut failed = Vec::new();
    for (k, (entries, module)) in model
        .net
        .state_dict_layout()
        .iter()
        .zip(MODULES)
        .enumerate()
    {
        for e in entries {
            let (_, t) = &finals[k][&e.key];
            let t0 = &inits[k][&e.key].1;
            let ours_all = assemble(e, &values).unwrap();
            worst = worst.max(rel(&ours_all, t));
            let mut at = 0;
            for (p, (zero, ours, theirs)) in parts(e, &values, t).unwrap().into_iter().enumerate() {
                let start = &t0[at..at + ours.len()];
                at += ours.len();
                if zero {
                    // Steps of round-off: each side within Adam's largest move, sum of lr.
                    let moved = |v: &mut dyn Iterator<Item = f64>| max_abs(v);
                    let a = moved(&mut ours.iter().zip(start).map(|(x, y)| *x as f64 - y));
                    let b = moved(&mut theirs.iter().zip(start).map(|(x, y)| x - y));
                    if a > 1.01 * lr_sum || b > 1.01 * lr_sum {
                        failed.push(format!(
                            "{module} {} part {p}: moved {a:.2e} / {b:.2e}",
                            e.key
                        ));
                    }
                    continue;
                }
                // The difference against the size of their update (final - initial), in L2.
                let l2 = |v: &mut dyn Iterator<Item = f64>| v.map(|x| x * x).sum::<f64>().sqrt();
                let update = l2(&mut theirs.iter().zip(start).map(|(x, y)| x - y));
                let off = l2(&mut ours.iter().zip(theirs).map(|(x, y)| *x as f64 - y));
                let of_update = if update > 0.0 { off / update } else { off };
                worst_update = worst_update.max(of_update);
                if of_update > 1e-3 {
                    failed.push(format!(
                        "{module} {} part {p}: {of_update:.2e} of their update",
                        e.key
                    ));
                }
            }
        }
    }
    eprintln!(
        "{ds}: parameters after 3 steps (per-tensor clipping: {per_tensor}): worst difference {worst:.2e} of the value, {worst_update:.2e} of their update"
    );
    if !per_tensor {
        assert!(failed.is_empty(), "{ds} after 3 steps: {failed:#?}");
    }
    worst_update
}

#[test]
fn highd_first_step_equals_pytorch() {
    first_step_terms_and_gradients(AuthorsDataset::HighD);
}

#[test]
fn shrp2_first_step_equals_pytorch() {
    first_step_terms_and_gradients(AuthorsDataset::Shrp2);
}

#[test]
fn highd_three_steps_equal_pytorch_and_per_tensor_clipping_does_not() {
    three_steps(AuthorsDataset::HighD, false);
    let worst = three_steps(AuthorsDataset::HighD, true);
    assert!(
        worst > 0.1,
        "per-tensor clipping must differ: {worst:.2e} of their update"
    );
}

#[test]
fn shrp2_three_steps_equal_pytorch() {
    three_steps(AuthorsDataset::Shrp2, false);
}

/// `--init-from` an imported run: the training starts from exactly the imported network. The
/// fixture's initial state dicts are imported as if released (`rhp-train import-authors`); the
/// network `--init-from` builds holds the same parameters and templates, and its first
/// training step's loss is the imported network's loss on that batch, and PyTorch's.
#[test]
fn init_from_an_imported_run_continues_from_its_network() {
    use rhp_train::authors::run::{ImportOptions, import, load_run, run_root};
    use rhp_train::authors::train::initial_network;
    let ds = AuthorsDataset::HighD;
    let fx = Fixture::load(ds);
    let released = tempfile::tempdir().unwrap();
    for m in MODULES {
        std::fs::copy(
            fx.dir.join(format!("init_{m}.tar")),
            released.path().join(format!("epoch12_{m}.tar")),
        )
        .unwrap();
    }
    for f in ds.template_files() {
        std::fs::copy(fx.dir.join(f), released.path().join(f)).unwrap();
    }
    let store = tempfile::tempdir().unwrap();
    import(&ImportOptions::new(
        store.path(),
        ds,
        released.path(),
        released.path(),
    ))
    .unwrap();
    let dev = Device::flex().autodiff();
    let mut cfg = training_config(ds);
    cfg.init_from = Some(ds.method().to_string());
    let (started, templates) = initial_network(store.path(), &cfg, &dev).unwrap();
    assert_eq!(templates, Templates::read(ds, released.path()).unwrap());
    let (_, imported) = load_run(&run_root(store.path(), ds.method()), &dev).unwrap();
    let (a, b) = (
        AuthorsModel::new(started, &cfg),
        AuthorsModel::new(imported, &cfg),
    );
    let (va, vb) = (
        rhp_model::params::values_by_id(&a),
        rhp_model::params::values_by_id(&b),
    );
    for (ea, eb) in a
        .net
        .state_dict_layout()
        .iter()
        .flatten()
        .zip(b.net.state_dict_layout().iter().flatten())
    {
        assert_eq!(ea.key, eb.key);
        assert_eq!(assemble(ea, &va), assemble(eb, &vb), "{}", ea.key);
    }
    let batch = fx.batch(0, &dev);
    let weights = LossConfig::new();
    let ctx = LossContext {
        weights: &weights,
        epoch: 0,
    };
    let imported_loss = b.loss(&b.predict(&batch), &batch, ctx).values()[0];
    let mut optim = their_adam();
    let step = their_first_epoch_step(&weights);
    let (_, first) = train_step(a, &mut optim, &batch, &step);
    assert_eq!(first[0], imported_loss);
    let theirs = fx.scalar("s0.loss");
    assert!(
        (first[0] - theirs).abs() / theirs < 1e-5,
        "{} vs {theirs}",
        first[0]
    );

    // A run that is neither imported nor an authors run, or of the other configuration, is
    // refused, naming it.
    let mut other = training_config(AuthorsDataset::Shrp2);
    other.init_from = Some(ds.method().to_string());
    let err = initial_network(store.path(), &other, &dev).unwrap_err();
    assert!(err.to_string().contains("a highD network"), "{err}");
    let mut missing = training_config(ds);
    missing.init_from = Some("no-such-run".into());
    assert!(initial_network(store.path(), &missing, &dev).is_err());
}
