//! The GPU code path without a GPU: the highD configuration (D = 64, 1 + 1 layers, c = 6,
//! J = 100 intentions, N = 8) trained for a few steps on `--device wgpu`, which on a machine
//! without a GPU is Mesa's lavapipe (a Vulkan implementation on the CPU; Debian's
//! `mesa-vulkan-drivers`, installed by `pipelines/setup.sh`). Every GPU backend runs the
//! model's composed operations (the fused kernels are Flex's alone), so this is the path the
//! CUDA build takes too. The run starts from the same weights as the same run on Flex
//! (`stage::fresh` draws them on Flex), sees the same batches, and its losses must agree with
//! Flex's; `rhp-eval` then evaluates it on wgpu, against the Flex run's evaluation on the CPU.
//!
//! `cargo test -p rhp-train --features wgpu --test wgpu_lavapipe` (run by `.ci/run`).
#![cfg(feature = "wgpu")]
use rhp_train::eval::stage::EvalOptions;
use rhp_train::kinematic::Baseline;
use rhp_train::run::{RunDir, read_log};
use rhp_train::stage::{self, TrainRequest};
use rhp_train::synthetic;

/// Relative difference of the losses allowed at each step: the composed f32 operations on
/// lavapipe against Flex's fused kernels (other summation orders, other exp/tanh), growing
/// with the steps as Adam follows slightly different gradients.
const LOSS_RTOL: f64 = 2e-3;
/// Relative difference allowed in the evaluation's minADE / minFDE.
const METRIC_RTOL: f64 = 1e-2;

fn args(store: &std::path::Path, run: &str, device: &str) -> TrainRequest {
    TrainRequest {
        intentions: Some("highD-k100".into()),
        epochs: Some(1),
        batch: 8,
        seed: 11,
        device: device.into(),
        ..TrainRequest::new(store, run)
    }
}

fn evaluate(store: &std::path::Path, run: &str, device: &str) -> Vec<(String, usize, f64, f64)> {
    let args = EvalOptions {
        device: device.into(),
        baselines: vec![Baseline::ConstantVelocity],
        plots: false,
        ..EvalOptions::new(store, run)
    };
    let report = rhp_train::eval::stage::run(&args).unwrap();
    assert_eq!(report.stage.done, 1, "{:?}", report.stage);
    report
        .summary
        .into_iter()
        .filter(|r| r.method == run && r.group == "all" && r.dataset == "all")
        .map(|r| (r.group, r.horizon_s, r.min_ade_m, r.min_fde_m))
        .collect()
}

#[test]
fn a_wgpu_run_trains_and_evaluates_like_the_flex_run() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path();
    let w = store.join("windows").join("highD");
    std::fs::create_dir_all(&w).unwrap();
    // 40 windows: 28 train (3 steps of 8), 8 val, 4 test.
    synthetic::write_windows(&w.join("01.parquet"), 40, 8, 1, 64).unwrap();
    synthetic::write_intentions(&store.join("intentions").join("highD-k100.parquet"), 100).unwrap();

    let t = std::time::Instant::now();
    let flex = stage::run(&args(store, "flex", "cpu")).unwrap();
    let flex_s = t.elapsed().as_secs_f64();
    let t = std::time::Instant::now();
    let gpu = stage::run(&args(store, "gpu", "wgpu")).unwrap();
    let gpu_s = t.elapsed().as_secs_f64();
    eprintln!("Flex run {flex_s:.1} s, wgpu (lavapipe) run {gpu_s:.1} s");
    assert_eq!((flex.steps, gpu.steps), (3, 3));

    let log = |run: &str| read_log(&RunDir::new(store, run).log()).unwrap();
    let (a, b) = (log("flex"), log("gpu"));
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(&b) {
        assert_eq!((x.kind, x.step), (y.kind, y.step));
        for k in 0..5 {
            let (p, q) = (x.terms[k], y.terms[k]);
            let rel = (p - q).abs() / p.abs().max(q.abs()).max(1e-6);
            eprintln!(
                "{} step {} term {k}: Flex {p:.6} wgpu {q:.6} (rel {rel:.1e})",
                x.kind, x.step
            );
            assert!(
                rel <= LOSS_RTOL,
                "{} step {} loss term {k}: Flex {p} vs wgpu {q} (relative {rel:e})",
                x.kind,
                x.step
            );
        }
    }

    let t = std::time::Instant::now();
    let on_gpu = evaluate(store, "gpu", "wgpu");
    eprintln!("rhp-eval on wgpu {:.1} s", t.elapsed().as_secs_f64());
    let on_cpu = evaluate(store, "flex", "cpu");
    assert!(!on_gpu.is_empty());
    assert_eq!(on_gpu.len(), on_cpu.len());
    for (g, c) in on_gpu.iter().zip(&on_cpu) {
        assert_eq!((&g.0, g.1), (&c.0, c.1));
        for (p, q) in [(g.2, c.2), (g.3, c.3)] {
            assert!(p.is_finite() && p > 0.0);
            assert!(
                (p - q).abs() <= METRIC_RTOL * q.abs(),
                "horizon {} s: wgpu run {p} m vs Flex run {q} m",
                g.1
            );
        }
    }
}
