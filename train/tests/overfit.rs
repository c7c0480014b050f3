//! A small fixed batch is overfitted: the error falls by an order of magnitude for the full
//! model and for variant A. Tiny sizes so the test stays fast in a debug build.
use burn::optim::AdamConfig;
use burn::prelude::*;
use rhp_model::loss::LossConfig;
use rhp_model::rhp::config::{InputNorm, OutputScales, RhpConfig};
use rhp_model::rhp::variant::Variant;
use rhp_schemas::risk::FieldParams;
use rhp_train::metrics::min_ade_fde;
use rhp_train::training::{Step, train_step};

const F: usize = 6;

/// The device's seed is global: the tests take turns so that each one's initialisation is the
/// same on every run (in parallel, the other test's draws would interleave with its own).
static SEEDED: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn overfit(variant: Variant) {
    use rhp_model::rhp::form::Preset;
    overfit_with(
        variant,
        Preset::Project.form(),
        Preset::Project.gated_risk_memory(),
    );
}

fn overfit_with(variant: Variant, form: rhp_model::rhp::form::ModelForm, gated: bool) {
    overfit_steps(variant, form, gated, 700, 5e-3)
}

fn overfit_steps(
    variant: Variant,
    form: rhp_model::rhp::form::ModelForm,
    gated: bool,
    steps: usize,
    lr: f64,
) {
    let preset = format!("{form:?}");
    let _turn = SEEDED.lock().unwrap_or_else(|e| e.into_inner());
    let device = Device::flex().autodiff();
    device.seed(42);
    let cfg = RhpConfig::new(
        F,
        8,
        FieldParams::defaults_at(28.0, 1.9),
        OutputScales::ones(),
    )
    .with_variant(variant)
    .with_d_model(16)
    .with_n_heads(2)
    .with_d_ff(32)
    .with_modes(3)
    .with_form(form)
    .with_gated_risk_memory(gated)
    .with_input_norm(InputNorm::new(
        vec![0.0; F],
        vec![20.0, 2.0, 30.0, 0.3, 1.0, 1.0],
    ));
    let mut model = cfg.init(rhp_model::synthetic::intentions(8, 1, &device), &device);
    let batch = rhp_model::synthetic::batch(6, 3, F, 3, &device);
    let loss = LossConfig::new();
    let mut optim = AdamConfig::new().init();
    let (ade0, _) = min_ade_fde(&model.valid().forward(&batch), &batch.ego_future);
    let mut first = None;
    let mut last = [0.0; 5];
    // 700 steps: the trajectory of 5e-3 steps on one batch moves with the f32 rounding of the
    // fused kernels (the same maths, another summation order). 300 left the full model's
    // minADE just short of halving (3.14 -> 1.66 m) after the fused LSTM and attention, and 500
    // its coarse MSE just short of a tenth (10.4 -> 1.12) after the 8-lane sums; 700 passes
    // with room.
    for _ in 0..steps {
        let (m, v) = train_step(model, &mut optim, &batch, &Step::new(lr, &loss));
        model = m;
        first.get_or_insert(v);
        last = v;
    }
    let first = first.unwrap();
    let (ade1, fde1) = min_ade_fde(&model.valid().forward(&batch), &batch.ego_future);
    eprintln!(
        "{variant} ({preset}): minADE {ade0:.3} -> {ade1:.3} m (minFDE {fde1:.3}); loss {first:?} -> {last:?}"
    );
    // The loss falls by an order of magnitude (it holds a Gaussian NLL, so it may end below
    // zero), and so do its MSE terms; the displacement error at least halves.
    assert!(
        first[0] > 0.0 && last[0] < first[0] / 10.0,
        "{variant}: loss {} -> {}",
        first[0],
        last[0]
    );
    assert!(ade1 < ade0 / 2.0, "{variant}: minADE {ade0} -> {ade1}");
    assert!(
        last[3] < first[3] / 10.0,
        "{variant}: velocity MSE {} -> {}",
        first[3],
        last[3]
    );
    if variant.coarse_endpoints() {
        assert!(
            last[1] < first[1] / 10.0,
            "{variant}: coarse MSE {} -> {}",
            first[1],
            last[1]
        );
    }
}

#[test]
fn overfits_one_batch_rhp() {
    overfit(Variant::Rhp);
}

#[test]
fn overfits_one_batch_variant_a() {
    overfit(Variant::A);
}

/// The paper preset with one exception: its direct outputs (metres from an Xavier-initialised
/// layer) learn too slowly for this budget (see the next test), so the outputs stay residual
/// here; every other switch of the preset is on.
#[test]
fn overfits_one_batch_rhp_paper_preset_with_residual_outputs() {
    use rhp_model::rhp::form::{OutputForm, Preset};
    let form = Preset::Paper.form().with_output(OutputForm::Residual);
    overfit_with(Variant::Rhp, form, Preset::Paper.gated_risk_memory());
}

/// The learned baselines overfit the same kind of batch: the loss falls by an order of
/// magnitude (an NLL: it may end below zero) and the displacement error at least halves.
fn overfit_baseline(kind: rhp_model::kind::ModelKind) {
    use rhp_model::baselines::{LearnedConfig, RunStatistics};
    use rhp_model::kind::{ModelKind, Trainable};
    let _turn = SEEDED.lock().unwrap_or_else(|e| e.into_inner());
    let device = Device::flex().autodiff();
    device.seed(42);
    let cfg = LearnedConfig::new()
        .with_input_embedding(16)
        .with_encoder_size(32)
        .with_decoder_size(32)
        .with_dynamics_embedding(16)
        .with_conv_depth(16)
        .with_conv_3x1_depth(8)
        .with_social_embedding(16);
    let stats = RunStatistics {
        xy_mean: [0.0, 0.0],
        xy_std: [20.0, 2.0],
        scales: OutputScales::ones(),
    };
    let batch = rhp_model::synthetic::batch(6, 3, F, 3, &device);
    let loss = LossConfig::new();
    fn run<M: Trainable<Output = rhp_model::Prediction>>(
        mut model: M,
        batch: &rhp_model::Batch,
        loss: &LossConfig,
        steps: usize,
    ) -> ([f64; 5], [f64; 5], f64, f64) {
        let mut optim = AdamConfig::new().init();
        let (ade0, _) = min_ade_fde(&model.valid().predict(batch), &batch.ego_future);
        let mut first = None;
        let mut last = [0.0; 5];
        for _ in 0..steps {
            let (m, v) = train_step(model, &mut optim, batch, &Step::new(5e-3, loss));
            model = m;
            first.get_or_insert(v);
            last = v;
        }
        let (ade1, _) = min_ade_fde(&model.valid().predict(batch), &batch.ego_future);
        (first.unwrap(), last, ade0, ade1)
    }
    let (first, last, ade0, ade1) = match kind {
        // CS-LSTM fits one of six modes and two class heads (labels from the future, which the
        // history does not tell): it needs more steps than S-LSTM's one mode (at 400 its minADE
        // 3.17 -> 1.54 m had just halved).
        ModelKind::CsLstm => run(cfg.init_cs_lstm(&stats, &device), &batch, &loss, 600),
        ModelKind::SLstm => run(cfg.init_s_lstm(&stats, &device), &batch, &loss, 300),
        ModelKind::Rhp | ModelKind::Authors => unreachable!("the RHP model has its own test"),
    };
    eprintln!("{kind}: minADE {ade0:.3} -> {ade1:.3} m; loss {first:?} -> {last:?}");
    assert!(
        first[0] > 0.0 && last[0] < first[0] / 10.0,
        "{kind}: loss {} -> {}",
        first[0],
        last[0]
    );
    assert!(ade1 < ade0 / 2.0, "{kind}: minADE {ade0} -> {ade1}");
    if kind == ModelKind::CsLstm {
        // The classes of six windows from their histories: the cross-entropy falls, not to 0
        // (400 steps: 1.81 -> 1.01).
        assert!(
            last[4] < 0.75 * first[4],
            "{kind}: manoeuvre CE {} -> {}",
            first[4],
            last[4]
        );
    }
}

#[test]
fn overfits_one_batch_cs_lstm() {
    overfit_baseline(rhp_model::kind::ModelKind::CsLstm);
}

#[test]
fn overfits_one_batch_s_lstm() {
    overfit_baseline(rhp_model::kind::ModelKind::SLstm);
}

/// The whole paper preset, direct outputs included, at a longer budget: its positions are
/// metres from t0 (up to about 70 m at 5 s on this batch) out of a layer that Adam moves by
/// at most about `lr` per step, so the error falls at a rate the step size bounds (measured:
/// minADE 69.3 -> 58.8 m in 700 steps at 5e-3, 69.3 -> 36.6 m in 1500 at 2e-2, 69.3 -> 29.9 m
/// in 3000 at 1e-2).
#[test]
fn overfits_one_batch_rhp_paper_preset() {
    use rhp_model::rhp::form::Preset;
    overfit_steps(
        Variant::Rhp,
        Preset::Paper.form(),
        Preset::Paper.gated_risk_memory(),
        3000,
        1e-2,
    );
}
