//! The authors' released RHP network (repository `bilab-nyu/RHP`), ported so that their own
//! trained weights load and reproduce their outputs: a model of its own, beside the RHP model
//! of [`crate::rhp`] and sharing nothing with it.
//!
//! - [`state_dict`]: the PyTorch `state_dict` files (`epoch12_{gda,f,g}.tar`) through Burn's
//!   own PyTorch reader, with every expected key and shape checked;
//! - [`templates`]: their intention templates (MAT v7 files, variable `C2`);
//! - [`net`]: the network in Burn's composed tensor operations, exact for inference and for
//!   training (feet, the loader's (y, x) order, their attention layouts and scales, clips and
//!   risk constants);
//! - [`inputs`]: the network's inputs built from this project's `tracks`, for the windows of
//!   `windows`, and [`frame`]: its outputs in this project's agent frame and metres;
//! - [`batch`], [`loss`], [`model`]: what training it their way reads (their targets, their
//!   loss, their dropout and per-module clipping; docs/authors-training.md); the imported run
//!   folder and the training itself are `rhp_train::authors`.
//!
//! The facts come from `shared/design/AUTHORS-CODE.md` (checked against the authors' source);
//! docs/authors-checkpoints.md says how to fetch, import and evaluate the released files.
pub mod batch;
pub mod frame;
pub mod inputs;
pub mod loss;
pub mod model;
pub mod net;
pub mod state_dict;
pub mod templates;

use crate::error::{Error, Result};

/// Metres per foot: the authors' loaders keep positions in feet.
pub const FT: f64 = 0.3048;
/// Modes of their decoder.
pub const MODES: usize = 6;
/// Features per agent and step of their loader.
pub const FEATURES: usize = 13;

/// The two released configurations.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum AuthorsDataset {
    /// highD: 31 agents, 1 encoder block, 1 decoder layer, two template sets by direction.
    #[serde(rename = "highD")]
    HighD,
    /// SHRP2: 19 agents, 3 encoder blocks, 2 decoder layers, learned risk-field offsets.
    #[serde(rename = "SHRP2")]
    Shrp2,
}

impl AuthorsDataset {
    /// The dataset name of this project's store (`highD`, `SHRP2`).
    pub fn name(self) -> &'static str {
        match self {
            Self::HighD => "highD",
            Self::Shrp2 => "SHRP2",
        }
    }

    /// The folder name of the authors' repository (`highd`, `shrp2`).
    pub fn folder(self) -> &'static str {
        match self {
            Self::HighD => "highd",
            Self::Shrp2 => "shrp2",
        }
    }

    /// Agent rows of the input: the ego and 30 (highD) or 18 (SHRP2) neighbours.
    pub fn agents(self) -> usize {
        match self {
            Self::HighD => 31,
            Self::Shrp2 => 19,
        }
    }

    /// Encoder blocks.
    pub fn encoder_blocks(self) -> usize {
        match self {
            Self::HighD => 1,
            Self::Shrp2 => 3,
        }
    }

    /// Transformer decoder layers.
    pub fn decoder_layers(self) -> usize {
        match self {
            Self::HighD => 1,
            Self::Shrp2 => 2,
        }
    }

    /// Template channels: (x, y, vx, vy) on highD, plus psi on SHRP2.
    pub fn template_channels(self) -> usize {
        match self {
            Self::HighD => 4,
            Self::Shrp2 => 5,
        }
    }

    /// Inputs of the risk embedding: 8 directional risks and the template channels.
    pub fn risk_embedding_inputs(self) -> usize {
        8 + self.template_channels()
    }

    /// Template normalisation (ft, ft/s) of the risk embedding's template channels.
    pub fn template_scale(self) -> &'static [f32] {
        match self {
            Self::HighD => &[350.0, 16.0, 100.0, 2.0],
            Self::Shrp2 => &[350.0, 80.0, 70.0, 10.0, 1.0],
        }
    }

    /// Output scales of the coarse endpoint predictor: (x, y, vx, vy).
    pub fn endpoint_scale(self) -> [f32; 4] {
        match self {
            Self::HighD => [10.0, 1.0, 10.0, 1.0],
            Self::Shrp2 => [20.0, 5.0, 20.0, 5.0],
        }
    }

    /// The template files of the authors' `data/<folder>/`, in the order the network stacks them.
    pub fn template_files(self) -> &'static [&'static str] {
        match self {
            Self::HighD => &["ego_goal_down.mat", "ego_goal_up.mat"],
            Self::Shrp2 => &["ego_goal_5s.mat"],
        }
    }

    /// The default method name of an imported run.
    pub fn method(self) -> &'static str {
        match self {
            Self::HighD => "authors-highd",
            Self::Shrp2 => "authors-shrp2",
        }
    }
}

impl std::str::FromStr for AuthorsDataset {
    type Err = Error;

    fn from_str(s: &str) -> Result<Self> {
        match s.to_ascii_lowercase().as_str() {
            "highd" => Ok(Self::HighD),
            "shrp2" => Ok(Self::Shrp2),
            _ => Err(Error::Input(format!(
                "unknown dataset `{s}` of the authors' checkpoints (highD, SHRP2)"
            ))),
        }
    }
}

impl std::fmt::Display for AuthorsDataset {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}
