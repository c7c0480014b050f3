//! The choices where this project's RHP differs from the paper (or, where the paper is silent,
//! from the authors' released code): one value per deviation, and the presets that pick them
//! together. `docs/deviations.md` gives each one's reason and its measured effect.
//!
//! | key | project (default) | paper preset | source of the paper's choice |
//! |---|---|---|---|
//! | `output` | `residual`: scaled residuals over constant velocity | `direct`: metres relative to each agent's position at t0 | paper: the MLP outputs the positions |
//! | `loss_units` | `scales`: velocity and coarse MSE over per-step scales | `metres` | paper: plain MSE |
//! | `sigma` | `softplus`: softplus + floor, rho = 0.99 tanh | `exp-clip`: exp(clip(raw, -1.609, 5)), rho clipped to +-0.5 | authors (the paper is silent) |
//! | `risk_residual` | `norm`: LayerNorm after the risk cross-attention | `plain`: a plain residual | authors (the paper gives only the attention) |
//! | `risk_gate` | `on`: tanh gate starting at 0 | `off` | paper and authors: no gate |
//! | `causal_decoder` | `off` | `on`: the decoder's self-attention is causal | authors (the paper is silent) |
//! | `endpoint_risk` | `totals`: r_s and r_o per intention and horizon | `directional`: 4 + 4 front / rear / left / right components | paper, section 3.1 |
//! | `detach_coarse` | `off` | `on`: no gradient from the risk path into the coarse head | authors (the paper is silent) |
//! | `horizon_norm` | `on`: LayerNorm over the horizon attention's keys and query | `off` | paper and authors: the embeddings as they are |
//! | `position_mse` | `off` | `off` | paper: only the velocity MSE (the authors add the positions' MSE: `on`) |
//! | `padding_mask` | `on`: empty slots and missing steps masked in the encoder | `off` | authors (the paper is silent): no padding mask |
//! | `input_scale` | `zscore`: features over the training split's statistics | `raw` | authors (the paper is silent): raw features |
//! | `model_kept` | `best`: `rhp-eval` scores the best network by validation loss | `last` | authors (the paper is silent): the last epoch's network released |
//!
//! (`risk_scale`, `risk_bias`, `risk_entry` and `mode_loss` are changes of this project's
//! aimed at the risk path; both presets leave them off.) The paper preset also takes the
//! authors' loss weights where the paper leaves them open
//! (`rhp_model::loss::LossConfig::of_preset`): gamma_0 = 100 on the mode cross-entropy (less their offset 1.2) and
//! gamma_1 = 1/5 (1/2 on SHRP2) on the coarse endpoints.
use burn::config::Config;
use std::fmt;
use std::str::FromStr;

/// How the trajectory and coarse-endpoint outputs are formed from the network's raw values.
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum OutputForm {
    /// Residuals over each agent's constant-velocity extrapolation, in units of the training
    /// split's per-step output scales.
    Residual,
    /// Metres (and m/s) relative to each agent's position at t0, unscaled (the paper).
    Direct,
}

/// Units of the velocity and coarse-endpoint MSE terms.
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum LossUnits {
    /// Divided by the training split's per-step output scales.
    Scales,
    /// Plain metres and m/s (the paper).
    Metres,
}

/// How the standard deviations and the correlation are formed.
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum SigmaForm {
    /// `sigma = (softplus(raw) + 1e-3) * scale`, `rho = 0.99 tanh(raw)`.
    Softplus,
    /// `sigma = exp(clip(raw, -1.609, 5))` m, `rho = clip(raw, -0.5, 0.5)` (the authors'
    /// bounds, without their second exponential in the loss).
    ExpClip,
}

/// Which modes the trajectory NLL trains.
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum ModeLoss {
    /// The best mode alone (winner takes all; the paper's best-mode terms).
    Best,
    /// The best mode with weight 1 - [`RELAXED_MODE_WEIGHT`], every other mode sharing the
    /// rest: a mode that is never the best still moves towards the data instead of staying
    /// where it was initialised (relaxed winner-takes-all).
    Relaxed,
}

/// The share of the NLL that [`ModeLoss::Relaxed`] spreads over the modes that are not the
/// best.
pub const RELAXED_MODE_WEIGHT: f64 = 0.05;

/// Where the risk features P enter the decoder.
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum RiskEntry {
    /// A cross-attention over P before each decoder layer, added to the queries (the paper;
    /// its residual is [`RiskResidual`], its gate `risk_gate`).
    Attention,
    /// P's J tokens join the ego's encoded history as the memory of each decoder layer's
    /// cross-attention: one softmax shares the queries' attention between the history and the
    /// risk features, so P never overwrites a query (no residual, no gate).
    Context,
}

/// The residual around the decoder's cross-attention over the risk features.
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum RiskResidual {
    /// `LayerNorm(q + attention)`.
    Norm,
    /// `q + attention` (the authors).
    Plain,
}

/// The endpoint risks per intention and horizon that the profiler embeds.
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum EndpointRiskForm {
    /// The summed subjective and objective risks (2 values with both fields).
    Totals,
    /// Each field's sum split into front, rear, left and right components along the
    /// intention's own axes (8 values with both fields; the paper, section 3.1).
    Directional,
}

/// How the endpoint risks enter the profiler's embedding.
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum RiskScale {
    /// As the field gives them: sums of values in 0..1 that fall off with a power of at
    /// least 2 of the distance, so most (intention, horizon) pairs read 0 (the paper).
    Linear,
    /// `ln(1 + r / r0) / ln(1 + 1 / r0)` with `r0` = [`RISK_LOG_FLOOR`]: 0 stays 0 and 1 stays
    /// 1, but a risk of 1e-3 reads 0.26 instead of 0.001, so the pairs a few field widths
    /// away from a neighbour still tell the embedding how far away they are.
    Log,
}

/// What the network reads of the per-step input features.
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum InputScale {
    /// `(x - mean) / std` with the training split's statistics, saved in the run.
    ZScore,
    /// The features as the windows hold them (m, m/s, m/s^2; the authors feed their raw
    /// feet).
    Raw,
}

/// Which saved network of a run `rhp-eval` scores unless `--checkpoint` says otherwise.
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum ModelKept {
    /// The network of the lowest validation loss (`best/`).
    Best,
    /// The last epoch's network (the authors release theirs).
    Last,
}

/// The risk below which [`RiskScale::Log`] is nearly linear.
pub const RISK_LOG_FLOOR: f64 = 1e-4;

/// One value per deviation from the paper (module docs).
#[derive(Config, Debug, PartialEq)]
pub struct ModelForm {
    /// Output form.
    #[config(default = "OutputForm::Residual")]
    pub output: OutputForm,
    /// Loss units.
    #[config(default = "LossUnits::Scales")]
    pub loss_units: LossUnits,
    /// Sigma and rho.
    #[config(default = "SigmaForm::Softplus")]
    pub sigma: SigmaForm,
    /// Residual around the risk cross-attention.
    #[config(default = "RiskResidual::Norm")]
    pub risk_residual: RiskResidual,
    /// Causal self-attention in the decoder.
    #[config(default = false)]
    pub causal_decoder: bool,
    /// Endpoint-risk form.
    #[config(default = "EndpointRiskForm::Totals")]
    pub endpoint_risk: EndpointRiskForm,
    /// Stop the gradient of the risk path at the coarse endpoints.
    #[config(default = false)]
    pub detach_coarse: bool,
    /// LayerNorm over the risk embeddings before the horizon attention (its keys and query).
    /// Without it the attention's scores start about 100 times smaller than in the model's
    /// other attentions, whose inputs are LayerNorm outputs, and the horizon weights stay at
    /// 1/5 (`docs/deviations.md`, the profiler). Runs trained before it existed read as `off`.
    #[config(default = true)]
    pub horizon_norm: bool,
    /// Add the best mode's position MSE to the velocity MSE (the authors' `L_mse`; the paper
    /// names only the velocity term). Runs trained before it existed read as `off`.
    #[config(default = false)]
    pub position_mse: bool,
    /// How the endpoint risks enter the profiler. Runs trained before it existed read as
    /// `linear`.
    #[config(default = "RiskScale::Linear")]
    pub risk_scale: RiskScale,
    /// Add each horizon's endpoint risk (its values summed, as the embedding reads them),
    /// times a learned factor that starts at 1, to the horizon attention's scores: the
    /// weights then lean towards the horizons where an intention meets risk from the first
    /// step, and training tunes by how much. The paper's attention has no such term. Runs
    /// trained before it existed read as `off`.
    #[config(default = false)]
    pub risk_bias: bool,
    /// Where P enters the decoder. Runs trained before it existed read as `attention`.
    #[config(default = "RiskEntry::Attention")]
    pub risk_entry: RiskEntry,
    /// Which modes the NLL trains. Runs trained before it existed read as `best`.
    #[config(default = "ModeLoss::Best")]
    pub mode_loss: ModeLoss,
    /// Mask the empty neighbour slots and missing steps out of the encoder's attentions and
    /// its recurrent state (the authors' encoder has no padding mask: an empty slot's zeros
    /// are keys like any other row). Runs trained before it existed read as `on`.
    #[config(default = true)]
    pub padding_mask: bool,
    /// What the network reads of the input features. Runs trained before it existed read as
    /// `zscore`.
    #[config(default = "InputScale::ZScore")]
    pub input_scale: InputScale,
    /// Which saved network the evaluation scores by default. Runs trained before it existed
    /// read as `best`.
    #[config(default = "ModelKept::Best")]
    pub model_kept: ModelKept,
}

/// A set of choices picked together.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Preset {
    /// This project's defaults.
    Project,
    /// The paper's choices (the authors' code where the paper is silent).
    Paper,
}

impl FromStr for Preset {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "default" | "project" => Ok(Preset::Project),
            "paper" => Ok(Preset::Paper),
            other => Err(format!(
                "unknown preset `{other}` (expected default or paper)"
            )),
        }
    }
}

impl fmt::Display for Preset {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Preset::Project => "default",
            Preset::Paper => "paper",
        })
    }
}

impl Preset {
    /// The model form of the preset.
    pub fn form(self) -> ModelForm {
        match self {
            Preset::Project => ModelForm::new(),
            Preset::Paper => ModelForm::new()
                .with_output(OutputForm::Direct)
                .with_loss_units(LossUnits::Metres)
                .with_sigma(SigmaForm::ExpClip)
                .with_risk_residual(RiskResidual::Plain)
                .with_causal_decoder(true)
                .with_endpoint_risk(EndpointRiskForm::Directional)
                .with_detach_coarse(true)
                .with_horizon_norm(false)
                .with_padding_mask(false)
                .with_input_scale(InputScale::Raw)
                .with_model_kept(ModelKept::Last),
        }
    }

    /// Whether the decoder's risk cross-attention is gated under the preset (a field of the
    /// model configuration older than [`ModelForm`]).
    pub fn gated_risk_memory(self) -> bool {
        self == Preset::Project
    }
}

/// The keys of [`ModelForm::set`] with their values (`--help` and errors).
pub const FORM_KEYS: &str = "output=residual|direct, loss_units=scales|metres, sigma=softplus|exp-clip, risk_residual=norm|plain, risk_gate=on|off, causal_decoder=on|off, endpoint_risk=totals|directional, detach_coarse=on|off, horizon_norm=on|off, position_mse=on|off, risk_scale=linear|log, risk_bias=on|off, risk_entry=attention|context, mode_loss=best|relaxed, padding_mask=on|off, input_scale=zscore|raw, model_kept=best|last";

fn on_off(key: &str, value: &str) -> Result<bool, String> {
    match value {
        "on" | "true" => Ok(true),
        "off" | "false" => Ok(false),
        _ => Err(format!("{key}={value}: expected on or off")),
    }
}

impl ModelForm {
    /// Sets one choice from `key=value` (keys and values: [`FORM_KEYS`]).
    pub fn set(&mut self, assignment: &str) -> Result<(), String> {
        let (key, value) = assignment
            .split_once('=')
            .ok_or_else(|| format!("`{assignment}`: expected KEY=VALUE ({FORM_KEYS})"))?;
        let bad = || format!("{key}={value}: unknown value ({FORM_KEYS})");
        match key {
            "output" => {
                self.output = match value {
                    "residual" => OutputForm::Residual,
                    "direct" => OutputForm::Direct,
                    _ => return Err(bad()),
                }
            }
            "loss_units" => {
                self.loss_units = match value {
                    "scales" => LossUnits::Scales,
                    "metres" => LossUnits::Metres,
                    _ => return Err(bad()),
                }
            }
            "sigma" => {
                self.sigma = match value {
                    "softplus" => SigmaForm::Softplus,
                    "exp-clip" => SigmaForm::ExpClip,
                    _ => return Err(bad()),
                }
            }
            "risk_residual" => {
                self.risk_residual = match value {
                    "norm" => RiskResidual::Norm,
                    "plain" => RiskResidual::Plain,
                    _ => return Err(bad()),
                }
            }
            "causal_decoder" => self.causal_decoder = on_off(key, value)?,
            "endpoint_risk" => {
                self.endpoint_risk = match value {
                    "totals" => EndpointRiskForm::Totals,
                    "directional" => EndpointRiskForm::Directional,
                    _ => return Err(bad()),
                }
            }
            "detach_coarse" => self.detach_coarse = on_off(key, value)?,
            "horizon_norm" => self.horizon_norm = on_off(key, value)?,
            "position_mse" => self.position_mse = on_off(key, value)?,
            "risk_bias" => self.risk_bias = on_off(key, value)?,
            "mode_loss" => {
                self.mode_loss = match value {
                    "best" => ModeLoss::Best,
                    "relaxed" => ModeLoss::Relaxed,
                    _ => return Err(bad()),
                }
            }
            "risk_entry" => {
                self.risk_entry = match value {
                    "attention" => RiskEntry::Attention,
                    "context" => RiskEntry::Context,
                    _ => return Err(bad()),
                }
            }
            "padding_mask" => self.padding_mask = on_off(key, value)?,
            "input_scale" => {
                self.input_scale = match value {
                    "zscore" => InputScale::ZScore,
                    "raw" => InputScale::Raw,
                    _ => return Err(bad()),
                }
            }
            "model_kept" => {
                self.model_kept = match value {
                    "best" => ModelKept::Best,
                    "last" => ModelKept::Last,
                    _ => return Err(bad()),
                }
            }
            "risk_scale" => {
                self.risk_scale = match value {
                    "linear" => RiskScale::Linear,
                    "log" => RiskScale::Log,
                    _ => return Err(bad()),
                }
            }
            _ => return Err(format!("unknown key `{key}` ({FORM_KEYS})")),
        }
        Ok(())
    }

    /// Risk values per field and intention and horizon: 1 total or 4 components.
    pub fn risk_values_per_field(&self) -> usize {
        match self.endpoint_risk {
            EndpointRiskForm::Totals => 1,
            EndpointRiskForm::Directional => 4,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Each key changes its own field and nothing else; the paper preset differs from the
    /// default in every field.
    #[test]
    fn each_key_changes_only_its_field() {
        let base = ModelForm::new();
        let paper = Preset::Paper.form();
        let cases = [
            ("output=direct", "output"),
            ("loss_units=metres", "loss_units"),
            ("sigma=exp-clip", "sigma"),
            ("risk_residual=plain", "risk_residual"),
            ("causal_decoder=on", "causal_decoder"),
            ("endpoint_risk=directional", "endpoint_risk"),
            ("detach_coarse=on", "detach_coarse"),
            ("horizon_norm=off", "horizon_norm"),
        ];
        let fields = |f: &ModelForm| {
            [
                format!("{:?}", f.output),
                format!("{:?}", f.loss_units),
                format!("{:?}", f.sigma),
                format!("{:?}", f.risk_residual),
                format!("{:?}", f.causal_decoder),
                format!("{:?}", f.endpoint_risk),
                format!("{:?}", f.detach_coarse),
                format!("{:?}", f.horizon_norm),
            ]
        };
        for (k, (assignment, _)) in cases.iter().enumerate() {
            let mut f = ModelForm::new();
            f.set(assignment).unwrap();
            let (a, b, p) = (fields(&f), fields(&base), fields(&paper));
            for i in 0..a.len() {
                if i == k {
                    assert_ne!(a[i], b[i], "{assignment}");
                    assert_eq!(a[i], p[i], "{assignment} is the paper's value");
                } else {
                    assert_eq!(a[i], b[i], "{assignment} changed field {i}");
                }
            }
        }
        assert!(ModelForm::new().set("output=sideways").is_err());
        assert!(ModelForm::new().set("colour=red").is_err());
        assert!(ModelForm::new().set("output").is_err());
        assert_eq!("paper".parse::<Preset>(), Ok(Preset::Paper));
        assert_eq!("default".parse::<Preset>(), Ok(Preset::Project));
        assert!("x".parse::<Preset>().is_err());
    }

    /// The paper's form survives a JSON round trip (as in a run's `config.json`).
    #[test]
    fn the_form_round_trips_through_json() {
        let json = serde_json::to_string(&Preset::Paper.form()).unwrap();
        let back: ModelForm = serde_json::from_str(&json).unwrap();
        assert_eq!(back, Preset::Paper.form());
    }
}
