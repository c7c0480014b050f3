//! `rhp-train --model authors` end to end on a generated store: the authors' network trained
//! their way on highD windows (their inputs built from `tracks` by the loader, dropout on),
//! killed after an epoch and resumed to the same parameters as the uninterrupted run,
//! fine-tuned from (`--init-from`), then scored by `rhp-eval` with its last model (the
//! authors' default).
mod common;

use common::*;
use rhp_model::kind::ModelKind;
use rhp_train::run::RunDir;
use rhp_train::stage::{TrainRequest, run};

fn request(store: &std::path::Path, run_name: &str, epochs: usize, resume: bool) -> TrainRequest {
    TrainRequest {
        model: ModelKind::Authors,
        epochs: Some(epochs),
        batch: 16,
        lr: 5e-4,
        resume,
        ..train_args(store, "highD-k4", run_name)
    }
}

/// The parameters of a run's last checkpoint.
fn last_parameters(store: &std::path::Path, run_name: &str) -> Vec<Vec<f32>> {
    let dir = RunDir::new(store, run_name);
    let dev = burn::prelude::Device::flex();
    let path = dir.latest_checkpoint().unwrap().unwrap().join("model.bpk");
    let (model, _) = rhp_train::authors::train::load_saved(&dir, &path, &dev).unwrap();
    let values = rhp_model::params::values_by_id(&model);
    rhp_model::params::param_ids(&model)
        .into_iter()
        .map(|id| values[&id].clone())
        .collect()
}

#[test]
fn the_authors_model_trains_resumes_exactly_and_is_evaluated() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    highd_store(&dir.path().join("raw"), &store, 2, 0.5, 11);
    rhp_features::stage::run(&features_config(&store)).unwrap();
    rhp_cluster::stage::run(&cluster_options(&store, true)).unwrap();

    let full = run(&request(&store, "whole", 2, false)).unwrap();
    assert_eq!(full.epochs, 2);
    assert!(full.steps >= 4, "{full:?}");
    let cfg = RunDir::new(&store, "whole").read_config().unwrap();
    let a = cfg.authors.as_ref().unwrap();
    // Their settings: lr 5e-4, x 0.4 per epoch on highD, clipping at 10 per module, dropout.
    assert_eq!((cfg.lr, cfg.lr_decay, cfg.grad_clip), (5e-4, 0.4, 10.0));
    assert_eq!(a.risk_dropout, 0.3);
    let log = rhp_train::run::read_log(&RunDir::new(&store, "whole").log()).unwrap();
    assert!(log.iter().all(|r| r.terms.iter().all(|t| t.is_finite())));

    // One epoch, then --resume to two: the same parameters as the uninterrupted run.
    run(&request(&store, "split", 1, false)).unwrap();
    run(&request(&store, "split", 2, true)).unwrap();
    let (p, q) = (
        last_parameters(&store, "whole"),
        last_parameters(&store, "split"),
    );
    assert_eq!(p.len(), q.len());
    for (x, y) in p.iter().zip(&q) {
        let d = x
            .iter()
            .zip(y)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(d <= 1e-6, "resumed parameters differ by {d}");
    }

    // --init-from another authors run starts from its last checkpoint (an AuthorsModel record).
    let finetune = TrainRequest {
        init_from: Some("whole".into()),
        intentions: None,
        ..request(&store, "finetuned", 1, false)
    };
    assert_eq!(run(&finetune).unwrap().epochs, 1);

    // rhp-eval scores the last model by default, beside the kinematic baselines.
    let report = rhp_train::eval::stage::run(&rhp_train::eval::stage::EvalOptions {
        plots: false,
        ..rhp_train::eval::stage::EvalOptions::new(&store, "whole")
    })
    .unwrap();
    assert!(report.stage.failed.is_empty(), "{:?}", report.stage);
    let ours: Vec<_> = report
        .summary
        .iter()
        .filter(|r| r.method == "whole" && r.group == "all" && r.horizon_s == 5)
        .collect();
    assert!(!ours.is_empty(), "{:?}", report.summary);
    assert!(
        ours.iter()
            .all(|r| r.windows > 0 && r.min_fde_m.is_finite() && r.min_fde_m > 0.0)
    );
    assert!(report.summary.iter().any(|r| r.method == "cv"));
}
