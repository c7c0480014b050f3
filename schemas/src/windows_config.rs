//! The configuration a `windows` file was made with, as `rhp-features` records it in the file's
//! `rhp.config` key-value metadata ([`crate::artifact::CONFIG_KEY`]): one type for the stage
//! that writes it and the stages that read it (`rhp-train` starts its risk field from
//! `params`).
//!
//! ```
//! use rhp_schemas::windows_config::WindowsConfig;
//! let config = WindowsConfig::new(Default::default(), 60.0, 8, 1, Default::default(), Default::default());
//! let text = config.to_json();
//! assert!(text.starts_with(r#"{"anchors":"window","dca_cap_m":100.0,"#));
//! assert_eq!(WindowsConfig::from_json(&text).unwrap(), config);
//! ```
use crate::artifact::CONFIG_KEY;
use crate::enums::{Anchors, NeighbourSelection, WindowsLayout};
use crate::features::{DCA_CAP_M, FUTURE_STEPS, HISTORY_STEPS, Sampling, TCA_CAP_S, WINDOW_HZ};
use crate::risk::RiskParams;
use crate::{Error, Result};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The `stage` a windows file's configuration names.
pub const WINDOWS_STAGE: &str = "windows";

/// What a `windows` file was made with. Every field is written by `rhp-features`; the fixed
/// window geometry (steps, rate, caps) is recorded too, so a reader can tell files of another
/// build apart.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WindowsConfig {
    /// Always [`WINDOWS_STAGE`].
    pub stage: String,
    /// The risk field's parameters of the per-step risk features.
    pub params: RiskParams,
    /// Radius (m) of the per-step risk and of the window neighbours.
    pub radius_m: f64,
    /// Neighbour slots N per window.
    pub neighbours: usize,
    /// A window every `stride` anchors.
    pub stride: usize,
    /// Which frames anchor a window.
    pub anchors: Anchors,
    /// How the neighbours are chosen.
    pub neighbour_selection: NeighbourSelection,
    /// How the windows are stored (every tensor, or keys and neighbour ids).
    pub layout: WindowsLayout,
    /// History steps per window ([`HISTORY_STEPS`]).
    pub history_steps: usize,
    /// Future steps per window ([`FUTURE_STEPS`]).
    pub future_steps: usize,
    /// Window rate in Hz ([`WINDOW_HZ`]).
    pub hz: f64,
    /// Cap (s) of the closest-approach time feature ([`TCA_CAP_S`]).
    pub tca_cap_s: f64,
    /// Cap (m) of the closest-approach distance feature ([`DCA_CAP_M`]).
    pub dca_cap_m: f64,
}

impl WindowsConfig {
    /// The configuration of windows made with these settings; the window geometry is this
    /// build's ([`HISTORY_STEPS`], [`FUTURE_STEPS`], [`WINDOW_HZ`], the caps).
    pub fn new(
        params: RiskParams,
        radius_m: f64,
        neighbours: usize,
        stride: usize,
        sampling: Sampling,
        layout: WindowsLayout,
    ) -> Self {
        WindowsConfig {
            stage: WINDOWS_STAGE.to_string(),
            params,
            radius_m,
            neighbours,
            stride,
            anchors: sampling.anchors,
            neighbour_selection: sampling.neighbours,
            layout,
            history_steps: HISTORY_STEPS,
            future_steps: FUTURE_STEPS,
            hz: WINDOW_HZ,
            tca_cap_s: TCA_CAP_S,
            dca_cap_m: DCA_CAP_M,
        }
    }

    /// The anchors and neighbour selection together.
    pub fn sampling(&self) -> Sampling {
        Sampling {
            anchors: self.anchors,
            neighbours: self.neighbour_selection,
        }
    }

    /// The JSON stored under `rhp.config`. It goes through a `serde_json::Value`, whose maps
    /// sort their keys (serde_json without `preserve_order`), at every level (`params` too):
    /// the text every windows file has held, and the stage's configuration hash is of it, so
    /// the order must not follow the fields'.
    pub fn to_json(&self) -> String {
        // `json!` of a struct of numbers, strings and unit enums cannot fail (no map keys).
        serde_json::json!(self).to_string()
    }

    /// Parses `text` (a windows file's `rhp.config`): every field must be there, and `stage`
    /// must be `windows`. Errors are bad input, as [`Error::Usage`] without a file to name.
    pub fn from_json(text: &str) -> Result<Self> {
        let config: WindowsConfig = serde_json::from_str(text)
            .map_err(|e| Error::usage(format!("{CONFIG_KEY}: not a windows configuration: {e}")))?;
        if config.stage != WINDOWS_STAGE {
            return Err(Error::usage(format!(
                "{CONFIG_KEY}: the configuration of stage `{}`, not `{WINDOWS_STAGE}`",
                config.stage
            )));
        }
        Ok(config)
    }

    /// Reads the configuration of the windows file at `path` from its footer (no data page is
    /// read, no schema checked); errors name the file.
    pub fn from_file(path: &Path) -> Result<Self> {
        let text = config_text(path)?;
        Self::from_json(&text).map_err(|e| Error::Schema {
            path: path.to_path_buf(),
            message: e.to_string(),
        })
    }

    /// The risk parameters alone of the windows file at `path` (its `rhp.config`'s `params`;
    /// the other fields need not be there): for readers that need only them, which also read
    /// the windows rhp-train's synthetic generator writes (`stage` and `params` only). Errors
    /// name the file.
    pub fn params_from_file(path: &Path) -> Result<RiskParams> {
        /// The one field read; serde skips the others.
        #[derive(Deserialize)]
        struct ParamsOnly {
            params: RiskParams,
        }
        let text = config_text(path)?;
        let bad = |message: String| Error::Schema {
            path: path.to_path_buf(),
            message,
        };
        let value: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| bad(format!("{CONFIG_KEY}: {e}")))?;
        if value.get("params").is_none() {
            return Err(bad(format!("{CONFIG_KEY} has no `params`")));
        }
        let only: ParamsOnly =
            serde_json::from_value(value).map_err(|e| bad(format!("{CONFIG_KEY} params: {e}")))?;
        Ok(only.params)
    }
}

/// The `rhp.config` text of the Parquet file at `path` (a panic of the footer decoder on a
/// corrupt file is an error naming it, as for every reader of the store).
fn config_text(path: &Path) -> Result<String> {
    crate::runtime::parquet_io::guard_decode(path, || {
        let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
        let reader = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(file)
            .map_err(|source| Error::Parquet {
            path: path.to_path_buf(),
            source,
        })?;
        crate::runtime::parquet_io::key_value(
            reader.metadata().file_metadata().key_value_metadata(),
            CONFIG_KEY,
        )
        .ok_or_else(|| Error::Schema {
            path: path.to_path_buf(),
            message: format!("no `{CONFIG_KEY}` metadata"),
        })
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// What `rhp-features` wrote before the type existed (an untyped `json!`), for `config`.
    fn untyped(config: &WindowsConfig) -> String {
        serde_json::json!({
            "stage": "windows",
            "params": config.params,
            "radius_m": config.radius_m,
            "neighbours": config.neighbours,
            "stride": config.stride,
            "anchors": config.anchors,
            "neighbour_selection": config.neighbour_selection,
            "layout": config.layout,
            "history_steps": HISTORY_STEPS,
            "future_steps": FUTURE_STEPS,
            "hz": WINDOW_HZ,
            "tca_cap_s": TCA_CAP_S,
            "dca_cap_m": DCA_CAP_M,
        })
        .to_string()
    }

    /// The typed configuration writes the same text as the untyped one did (the windows'
    /// metadata and the stage's configuration hash unchanged), and reads back to itself.
    #[test]
    fn writes_the_text_the_untyped_json_wrote() {
        let params = RiskParams {
            gy_m: 1.75,
            max_speed_mps: 55.5,
            ..RiskParams::default()
        };
        let configs = [
            WindowsConfig::new(
                RiskParams::default(),
                60.0,
                8,
                1,
                Sampling::default(),
                WindowsLayout::Dense,
            ),
            WindowsConfig::new(
                params,
                42.5,
                crate::features::PAPER_NEIGHBOURS,
                3,
                Sampling::paper(),
                WindowsLayout::Keys,
            ),
        ];
        for config in configs {
            let text = config.to_json();
            assert_eq!(text, untyped(&config));
            assert_eq!(WindowsConfig::from_json(&text).unwrap(), config);
        }
    }

    /// A configuration with a field missing, or of another stage, is refused.
    #[test]
    fn incomplete_or_foreign_configurations_are_refused() {
        let config = WindowsConfig::new(
            RiskParams::default(),
            60.0,
            8,
            1,
            Sampling::default(),
            WindowsLayout::Dense,
        );
        let mut value = serde_json::json!(config);
        value.as_object_mut().unwrap().remove("stride");
        let err = WindowsConfig::from_json(&value.to_string()).unwrap_err();
        assert!(err.is_bad_input());
        assert!(err.to_string().contains("stride"), "{err}");
        let mut value = serde_json::json!(config);
        value["stage"] = "risk".into();
        let err = WindowsConfig::from_json(&value.to_string()).unwrap_err();
        assert!(err.to_string().contains("stage `risk`"), "{err}");
    }

    /// Both readers take the file's footer: the full configuration, or `params` alone where
    /// the rest is missing; a configuration without `params` is an error naming the file.
    #[test]
    fn files_read_back_through_their_footer() {
        use crate::runtime::parquet_io::{WriteOptions, write_batches};
        use arrow::array::{Int64Array, RecordBatch};
        use std::sync::Arc;
        let schema = Arc::new(arrow::datatypes::Schema::new(vec![
            arrow::datatypes::Field::new("id", arrow::datatypes::DataType::Int64, false),
        ]));
        let batch = RecordBatch::try_new(schema.clone(), vec![Arc::new(Int64Array::from(vec![1]))])
            .unwrap();
        let dir = tempfile::tempdir().unwrap();
        let write = |name: &str, config_json: Option<String>| {
            let path = dir.path().join(name);
            let options = WriteOptions {
                config_json: config_json.unwrap_or_default(),
                ..WriteOptions::default()
            };
            write_batches(&path, &schema, std::slice::from_ref(&batch), &options).unwrap();
            path
        };
        let params = RiskParams {
            bt: 3.0,
            ..RiskParams::default()
        };
        let config = WindowsConfig::new(
            params.clone(),
            60.0,
            8,
            2,
            Sampling::default(),
            WindowsLayout::Keys,
        );
        let full = write("full.parquet", Some(config.to_json()));
        assert_eq!(WindowsConfig::from_file(&full).unwrap(), config);
        assert_eq!(WindowsConfig::params_from_file(&full).unwrap(), params);
        let partial = serde_json::json!({ "stage": "windows", "params": params }).to_string();
        let partial = write("partial.parquet", Some(partial));
        assert_eq!(WindowsConfig::params_from_file(&partial).unwrap(), params);
        let err = WindowsConfig::from_file(&partial).unwrap_err().to_string();
        assert!(err.contains("partial.parquet: "), "{err}");
        let none = write("none.parquet", Some("{}".into()));
        let err = WindowsConfig::params_from_file(&none)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("none.parquet: rhp.config has no `params`"),
            "{err}"
        );
    }
}
