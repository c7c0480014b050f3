//! How far apart can a profile that follows the endpoint risk put the two kinds of scenes of
//! the whole-model test (`tests/horizon_profile.rs`, issue 28)? The test asks the trained
//! horizon weights to favour each kind's decisive horizon by more than 5 standard deviations:
//! the 1 s weight higher in early scenes, the 5 s weight higher in late ones. This computes
//! the weights that the risk itself would give, with no training: for each intention, a
//! softmax over the five horizons of `tau` times its endpoint risk, raw or standardised per
//! intention and horizon (mean and standard deviation over 512 reference scenes, so that a
//! horizon counts where its risk is unusually high), averaged over the intentions of a scene
//! as the model's weights are. For each risk channel and `tau` it prints the test's two
//! z-scores and the z-score of the weighted mean horizon (sum of h * w_h, in s).
//!
//! The scenes and intentions are the test's (J = 24 intentions drawn from scenes of seed
//! 1000 + SEED, 256 test scenes of seed 7), the field the test's initial one.
//!
//! `cargo build --workspace --example profile_bound && target/debug/examples/profile_bound [--seed 0]`
//! (a workspace build, so that its dependencies are the tests' build: bench/README.md)
use burn::prelude::*;
use rhp_model::rhp::config::{OutputScales, RhpConfig};
use rhp_model::rhp::form::ModelForm;
use rhp_model::rhp::variant::Variant;
use rhp_model::synthetic::{SceneKind, ego_horizon_states, horizon_scenes, host, kind_mean_sd};
use rhp_schemas::features::{FUTURE_STEPS, HORIZONS};
use rhp_schemas::risk::FieldParams;

#[path = "support/bench_args.rs"]
mod bench_args;

/// Features per step and intentions, as in the whole-model test.
const F: usize = 6;
const J: usize = 24;
const REFERENCE_SCENES: usize = 512;
const TEST_SCENES: usize = 256;
/// Softmax temperatures (inverse): how sharply the weights follow the risk.
const TAUS: [f64; 4] = [1.0, 3.0, 10.0, 30.0];

/// Endpoint risks [scene][intention][horizon][channel] of `scenes` scenes of `seed`.
struct Risk {
    values: Vec<f32>,
    channels: usize,
}

impl Risk {
    fn at(&self, scene: usize, intention: usize, horizon: usize, channel: usize) -> f64 {
        self.values[((scene * J + intention) * HORIZONS + horizon) * self.channels + channel] as f64
    }
}

fn risks(
    form: &ModelForm,
    seed: u64,
    scenes: usize,
    data_seed: u64,
) -> Result<(Risk, Vec<SceneKind>), Box<dyn std::error::Error>> {
    let device = Device::flex();
    let (intention_scenes, _) = horizon_scenes(J, F, 1_000 + seed, &device);
    let unit = vec![1.0; FUTURE_STEPS * 2];
    let model = RhpConfig::new(
        F,
        J,
        FieldParams::defaults_at(26.0, 1.9),
        OutputScales::new(unit.clone(), unit),
    )
    .with_variant(Variant::III)
    .with_form(form.clone())
    .init(ego_horizon_states(&intention_scenes), &device);
    let (batch, kinds) = horizon_scenes(scenes, F, data_seed, &device);
    let risk = model
        .forward(&batch)
        .endpoint_risk
        .ok_or("variant III has endpoint risks")?;
    let channels = risk.dims()[3];
    Ok((
        Risk {
            values: host(risk)?,
            channels,
        },
        kinds,
    ))
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let seed: u64 = bench_args::arg("--seed", "0").parse()?;
    println!(
        "| endpoint risk | channel | scaling | tau | 1 s weight early / late (z) | 5 s weight early / late (z) | mean horizon early / late, s (z) |"
    );
    println!("|---|---|---|---|---|---|---|");
    for form_name in ["totals", "directional"] {
        let mut form = ModelForm::new();
        form.set(&format!("endpoint_risk={form_name}"))?;
        let (reference, _) = risks(&form, seed, REFERENCE_SCENES, 8)?;
        let (test, kinds) = risks(&form, seed, TEST_SCENES, 7)?;
        // Totals: the channels' sum (both fields); directional: each channel on its own.
        let selections: Vec<(String, Vec<usize>)> = if form_name == "totals" {
            vec![("sum".into(), (0..test.channels).collect())]
        } else {
            (0..test.channels)
                .map(|c| (c.to_string(), vec![c]))
                .collect()
        };
        for (label, channels) in selections {
            let value = |r: &Risk, s: usize, j: usize, h: usize| -> f64 {
                channels.iter().map(|c| r.at(s, j, h, *c)).sum()
            };
            // Mean and standard deviation per intention and horizon over the reference scenes.
            let mut mean = vec![0f64; J * HORIZONS];
            let mut sd = vec![0f64; J * HORIZONS];
            for j in 0..J {
                for h in 0..HORIZONS {
                    let xs: Vec<f64> = (0..REFERENCE_SCENES)
                        .map(|s| value(&reference, s, j, h))
                        .collect();
                    let m = xs.iter().sum::<f64>() / xs.len() as f64;
                    let v = xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / xs.len() as f64;
                    mean[j * HORIZONS + h] = m;
                    sd[j * HORIZONS + h] = v.sqrt();
                }
            }
            let silent = (0..TEST_SCENES)
                .all(|s| (0..J).all(|j| (0..HORIZONS).all(|h| value(&test, s, j, h) == 0.0)));
            if silent {
                println!("| {form_name} | {label} | - | - | zero in every scene | | |");
                continue;
            }
            for standardised in [false, true] {
                for tau in TAUS {
                    // Per scene: the intentions' softmax weights over the horizons, averaged.
                    let mut weights = vec![[0f64; HORIZONS]; TEST_SCENES];
                    for (s, w) in weights.iter_mut().enumerate() {
                        for j in 0..J {
                            let score: Vec<f64> = (0..HORIZONS)
                                .map(|h| {
                                    let x = value(&test, s, j, h);
                                    let k = j * HORIZONS + h;
                                    tau * if standardised {
                                        (x - mean[k]) / (sd[k] + 1e-3)
                                    } else {
                                        x
                                    }
                                })
                                .collect();
                            let top = score.iter().copied().fold(f64::MIN, f64::max);
                            let total: f64 = score.iter().map(|x| (x - top).exp()).sum();
                            for h in 0..HORIZONS {
                                w[h] += (score[h] - top).exp() / total / J as f64;
                            }
                        }
                    }
                    // (early mean, late mean, z of `sign` * (late - early)).
                    let compare = |per_scene: Vec<f64>, sign: f64| {
                        let (e, se) = kind_mean_sd(&per_scene, &kinds, SceneKind::Early);
                        let (l, sl) = kind_mean_sd(&per_scene, &kinds, SceneKind::Late);
                        format!(
                            "{e:.3} / {l:.3} ({:.1})",
                            sign * (l - e) / se.max(sl).max(1e-12)
                        )
                    };
                    let first = compare(weights.iter().map(|w| w[0]).collect(), -1.0);
                    let last = compare(weights.iter().map(|w| w[HORIZONS - 1]).collect(), 1.0);
                    let centre = compare(
                        weights
                            .iter()
                            .map(|w| (0..HORIZONS).map(|h| (h + 1) as f64 * w[h]).sum())
                            .collect(),
                        1.0,
                    );
                    let scaling = if standardised { "standardised" } else { "raw" };
                    println!(
                        "| {form_name} | {label} | {scaling} | {tau} | {first} | {last} | {centre} |"
                    );
                }
            }
        }
    }
    Ok(())
}
