//! SHRP2 bird's-eye-view reconstructions (Jiao & Calvert) -> `tracks` and `events`.
//!
//! Reads the release folder as it ships (FORMATS.md): `metadata_birdseye.csv` and, in one folder
//! per event category, `Ego_birdseye.h5` + `Surrounding_birdseye.h5` (SafeBaseline as
//! `Ego_birdseye_0.h5` ... `_4.h5` chunks), pandas fixed-format stores under key `data` (see
//! [`h5`]). The same tables exported as `.parquet` or `.csv` (same stem) are read too; where
//! several exports of one table exist, `.h5` is preferred, then `.parquet`, then `.csv`.
//!
//! One unit per ego file: `SHRP2/<category>[_k]` -> `store/tracks/SHRP2/<category>[_k].parquet`
//! (`tracks`) and `store/tracks/SHRP2/events/<category>[_k].parquet` (`events`, one row per
//! event). The conversion of one event, in the event's own frame (ego at the origin heading +x at
//! its first sample), on the event's clock (frame = 0-based 10 Hz sample index since the ego's
//! first `timestamp`, t = frame / 10 s):
//! - ego (agent 0): centroid `x_ekf, y_ekf`; heading `psi_ekf`; velocity `v (cos psi, sin psi)`;
//!   acceleration `acc_ekf (cos psi, sin psi) + v omega (-sin psi, cos psi)` (longitudinal plus
//!   centripetal, `omega = omega_ekf`); length and width from the metadata;
//! - objects (agent = `target_id`): the front bumper `x_ekf, y_ekf` moved back by half the
//!   object's length along `psi_ekf`; velocity from `v_ekf` and `psi_ekf`; acceleration by finite
//!   differences of the velocity at 10 Hz (central inside a run of consecutive samples,
//!   one-sided at its ends, 0 for a lone sample); length / width from the metadata where the
//!   object is the event's `target_id` with `target_length` / `target_width`, otherwise
//!   [`DEFAULT_OBJECT_LENGTH_M`] x [`DEFAULT_OBJECT_WIDTH_M`] with `length_is_default` set;
//! - decimated 10 Hz -> `--hz` by keeping the frames that are multiples of `10 / hz`;
//! - `in_event`: the ego's `event` flag at that step (null for an object step the ego lacks);
//! - `class` `vehicle`, `road` 0, lane and neighbour ids null.
pub mod h5;
mod read;
pub mod table;

use crate::bounds::{Bounds, Extent, Quantity};
use crate::{Error, Result};
use arrow::array::{ArrayRef, Float64Array, Int64Array, RecordBatch, StringArray};
use rhp_schemas::enums::{AgentClass, Dataset, Scenario};
use rhp_schemas::events::events_schema;
use rhp_schemas::runtime::cli::init_threads;
use rhp_schemas::runtime::parquet_io::{WriteOptions, write_batches};
use rhp_schemas::runtime::stage::{Output, StageOptions, Summary, Unit, run_units};
use rhp_schemas::tracks::TrackRows;
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use table::{Format, Frame};

/// Sample rate of the SHRP2 reconstructions (Hz).
pub const SOURCE_HZ: u32 = 10;
/// Name of the per-event metadata file at the top of the release folder.
pub const METADATA_FILE: &str = "metadata_birdseye.csv";
/// Length given to an object the metadata does not measure (m); flagged by `length_is_default`.
pub const DEFAULT_OBJECT_LENGTH_M: f64 = 4.5;
/// Width given to an object the metadata does not measure (m).
pub const DEFAULT_OBJECT_WIDTH_M: f64 = 1.8;
/// How far (ms) a `timestamp` may sit from the event's 100 ms grid.
pub const CLOCK_TOLERANCE_MS: i64 = 5;

/// The ego file's columns this reader needs.
pub const EGO_COLUMNS: [&str; 10] = [
    "event_id",
    "timestamp",
    "time",
    "x_ekf",
    "y_ekf",
    "psi_ekf",
    "v_ekf",
    "omega_ekf",
    "acc_ekf",
    "event",
];
/// The surrounding file's columns this reader needs.
pub const SURROUNDING_COLUMNS: [&str; 8] = [
    "event_id",
    "target_id",
    "timestamp",
    "time",
    "x_ekf",
    "y_ekf",
    "v_ekf",
    "psi_ekf",
];

/// The scenario label of a release category (`Crash` -> crash, ...); `None` for an unknown one.
pub fn scenario_of(category: &str) -> Option<Scenario> {
    Scenario::of_shrp2_category(category)
}

fn unknown_category(category: &str) -> String {
    format!(
        "unknown event category `{category}` (known: {})",
        rhp_schemas::enums::SHRP2_CATEGORIES
            .iter()
            .map(|(c, _)| *c)
            .collect::<Vec<_>>()
            .join(", ")
    )
}

/// Options of `rhp-ingest shrp2`.
#[derive(Debug, Clone)]
pub struct Shrp2Options {
    /// The release folder (`metadata_birdseye.csv` and one folder per category).
    pub raw: PathBuf,
    /// Only these category folders (comma-separated, e.g. `Crash,NearCrash`); outputs of the
    /// others are kept.
    pub categories: Option<Vec<String>>,
    /// Store and run options.
    pub stage: crate::options::IngestOptions,
}

impl Shrp2Options {
    /// Every category of the release folder `raw` into `store`, the other options at their
    /// defaults ([`crate::options::IngestOptions::new`]).
    pub fn new(raw: impl Into<PathBuf>, store: impl Into<PathBuf>) -> Self {
        Shrp2Options {
            raw: raw.into(),
            categories: None,
            stage: crate::options::IngestOptions::new(store),
        }
    }
}

/// The configuration of an SHRP2 ingest that affects its outputs.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Shrp2Config {
    /// Output rate in Hz.
    pub hz: u32,
    /// Source rate in Hz.
    pub source_hz: u32,
    /// [`DEFAULT_OBJECT_LENGTH_M`].
    pub default_object_length_m: f64,
    /// [`DEFAULT_OBJECT_WIDTH_M`].
    pub default_object_width_m: f64,
}

/// The decimation stride for `hz` (10 Hz source), or a usage error.
pub fn stride(hz: u32) -> Result<i64> {
    if hz == 0 || !SOURCE_HZ.is_multiple_of(hz) {
        return Err(Error::usage(format!(
            "--hz {hz} does not divide the SHRP2 source rate of {SOURCE_HZ} Hz (use 10, 5, 2 or 1)"
        )));
    }
    Ok(i64::from(SOURCE_HZ / hz))
}

/// One event of `metadata_birdseye.csv`.
#[derive(Debug, Clone, PartialEq)]
pub struct EventMeta {
    /// `event_category`.
    pub category: String,
    /// `ego_length` (m).
    pub ego_length: f64,
    /// `ego_width` (m).
    pub ego_width: f64,
    /// Optional `target_id`: the event's principal other vehicle.
    pub target_id: Option<i64>,
    /// Optional `target_length` (m).
    pub target_length: Option<f64>,
    /// Optional `target_width` (m).
    pub target_width: Option<f64>,
    /// Optional `impact_timestamp` (ms, the clock of `timestamp`).
    pub impact_timestamp: Option<i64>,
}

/// Reads `metadata_birdseye.csv` under the default bounds ([`read_metadata_within`]).
pub fn read_metadata(path: &Path) -> Result<BTreeMap<i64, EventMeta>> {
    read_metadata_within(path, &Bounds::DEFAULT)
}

/// Reads `metadata_birdseye.csv`: required columns `event_id`, `event_category`, `ego_length`,
/// `ego_width`; optional `target_id`, `target_length`, `target_width`, `impact_timestamp`
/// (empty where unknown). Other columns are ignored. Sizes must keep `bounds`.
pub fn read_metadata_within(path: &Path, bounds: &Bounds) -> Result<BTreeMap<i64, EventMeta>> {
    if !path.is_file() {
        return Err(Error::input(
            path,
            None,
            None,
            "missing: the release folder has no metadata file",
        ));
    }
    let f = table::read_csv(path)?;
    let ids = f.i64s("event_id")?;
    let cats = f.texts("event_category")?;
    let lengths = f.f64s("ego_length")?;
    let widths = f.f64s("ego_width")?;
    let optional = |name: &str| -> Result<Option<Vec<String>>> {
        if f.has(name) {
            f.texts(name).map(Some)
        } else {
            Ok(None)
        }
    };
    let target_ids = optional("target_id")?;
    let target_lengths = optional("target_length")?;
    let target_widths = optional("target_width")?;
    let impacts = optional("impact_timestamp")?;
    let size = |quantity: &Quantity, name: &str, row: usize, v: f64| -> Result<f64> {
        bounds
            .check(quantity, v)
            .map(|()| v)
            .map_err(|m| f.error(Some(row), Some(name), m))
    };
    let parse_f = |col: &Option<Vec<String>>,
                   name: &str,
                   quantity: Quantity,
                   row: usize|
     -> Result<Option<f64>> {
        let Some(v) = col else { return Ok(None) };
        let s = v[row].trim();
        if s.is_empty() || s.eq_ignore_ascii_case("nan") {
            return Ok(None);
        }
        match s.parse::<f64>() {
            Ok(x) => size(&quantity, name, row, x).map(Some),
            Err(_) => Err(f.error(
                Some(row),
                Some(name),
                format!("`{s}` is not a number (empty or NaN where unknown)"),
            )),
        }
    };
    let parse_i = |col: &Option<Vec<String>>, name: &str, row: usize| -> Result<Option<i64>> {
        let Some(v) = col else { return Ok(None) };
        let s = v[row].trim();
        if s.is_empty() || s.eq_ignore_ascii_case("nan") {
            return Ok(None);
        }
        match s.parse::<f64>() {
            Ok(x) if x.is_finite() && x.fract() == 0.0 => Ok(Some(x as i64)),
            _ => Err(f.error(Some(row), Some(name), format!("`{s}` is not an integer"))),
        }
    };
    let mut out = BTreeMap::new();
    for row in 0..f.rows {
        let category = cats[row].trim().to_string();
        if scenario_of(&category).is_none() {
            return Err(f.error(
                Some(row),
                Some("event_category"),
                unknown_category(&category),
            ));
        }
        let meta = EventMeta {
            category,
            ego_length: size(&Quantity::Length, "ego_length", row, lengths[row])?,
            ego_width: size(&Quantity::Width, "ego_width", row, widths[row])?,
            target_id: parse_i(&target_ids, "target_id", row)?,
            target_length: parse_f(&target_lengths, "target_length", Quantity::Length, row)?,
            target_width: parse_f(&target_widths, "target_width", Quantity::Width, row)?,
            impact_timestamp: parse_i(&impacts, "impact_timestamp", row)?,
        };
        if out.insert(ids[row], meta).is_some() {
            return Err(f.error(
                Some(row),
                Some("event_id"),
                format!("event {} is listed twice", ids[row]),
            ));
        }
    }
    Ok(out)
}

/// One input file pair of the release: a unit of the stage.
#[derive(Debug, Clone, PartialEq)]
pub struct InputFile {
    /// The category folder's name.
    pub category: String,
    /// The stem of the outputs and of the unit name: `<category>` or `<category>_<k>`.
    pub stem: String,
    /// The ego table.
    pub ego: PathBuf,
    /// The surrounding table, or the error that it is missing.
    pub surrounding: std::result::Result<PathBuf, String>,
}

fn chunk_of(file_name: &str, prefix: &str) -> Option<(Option<String>, Format)> {
    let path = Path::new(file_name);
    let format = Format::of(path)?;
    let stem = path.file_stem()?.to_str()?;
    let rest = stem.strip_prefix(prefix)?;
    if rest.is_empty() {
        return Some((None, format));
    }
    let k = rest.strip_prefix('_')?;
    (!k.is_empty() && k.chars().all(|c| c.is_ascii_digit())).then(|| (Some(k.to_string()), format))
}

/// Finds every ego file of the release folder `raw` (folders without one are ignored), with its
/// surrounding file.
pub fn discover(raw: &Path) -> Result<Vec<InputFile>> {
    let entries = std::fs::read_dir(raw).map_err(|e| {
        Error::input(
            raw,
            None,
            None,
            format!("cannot read the release folder ({e})"),
        )
    })?;
    let mut dirs: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_dir())
        .collect();
    dirs.sort();
    let mut out = Vec::new();
    for dir in dirs {
        let category = dir
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let mut files: Vec<String> = std::fs::read_dir(&dir)
            .map_err(|e| Error::io(&dir, e))?
            .filter_map(|e| e.ok())
            .filter(|e| e.path().is_file())
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .collect();
        files.sort();
        // chunk -> best ego file
        let mut egos: BTreeMap<Option<String>, (usize, String)> = BTreeMap::new();
        for f in &files {
            if let Some((chunk, format)) = chunk_of(f, "Ego_birdseye") {
                let rank = Format::ALL
                    .iter()
                    .position(|(x, _)| *x == format)
                    .unwrap_or(9);
                let e = egos.entry(chunk).or_insert((rank, f.clone()));
                if rank < e.0 {
                    *e = (rank, f.clone());
                }
            }
        }
        if egos.is_empty() {
            continue;
        }
        if scenario_of(&category).is_none() {
            return Err(Error::input(&dir, None, None, unknown_category(&category)));
        }
        for (chunk, (_, ego)) in egos {
            let mut best: Option<(usize, &String)> = None;
            for f in &files {
                if let Some((c, format)) = chunk_of(f, "Surrounding_birdseye")
                    && c == chunk
                {
                    let rank = Format::ALL
                        .iter()
                        .position(|(x, _)| *x == format)
                        .unwrap_or(9);
                    if best.is_none_or(|(r, _)| rank < r) {
                        best = Some((rank, f));
                    }
                }
            }
            let suffix = chunk.as_ref().map(|k| format!("_{k}")).unwrap_or_default();
            let surrounding = match best {
                Some((_, f)) => Ok(dir.join(f)),
                None => Err(format!(
                    "missing `Surrounding_birdseye{suffix}` (.h5, .parquet or .csv) beside it"
                )),
            };
            out.push(InputFile {
                stem: format!("{category}{suffix}"),
                category: category.clone(),
                ego: dir.join(ego),
                surrounding,
            });
        }
    }
    Ok(out)
}

/// Runs `rhp-ingest shrp2`: every input file of `args.raw` that is new or changed is converted.
pub fn run(args: &Shrp2Options) -> Result<Summary> {
    init_threads(args.stage.threads)?;
    let stride = stride(args.stage.hz)?;
    let bounds = args.stage.bounds;
    bounds.validate().map_err(Error::usage)?;
    let config = Shrp2Config {
        hz: args.stage.hz,
        source_hz: SOURCE_HZ,
        default_object_length_m: DEFAULT_OBJECT_LENGTH_M,
        default_object_width_m: DEFAULT_OBJECT_WIDTH_M,
    };
    rhp_schemas::store::Store::new(&args.stage.store).require_not_file()?;
    let meta_path = args.raw.join(METADATA_FILE);
    let mut files = discover(&args.raw)?;
    // Nothing skipped silently: a folder without SHRP2 events (another dataset's) is an error.
    if files.is_empty() {
        return Err(Error::usage(format!(
            "--raw {}: no SHRP2 events (category folders of Ego_birdseye .h5, .csv or .parquet files); rhp-ingest synth shrp2 --out {} makes some",
            args.raw.display(),
            args.raw.display()
        )));
    }
    if let Some(wanted) = &args.categories {
        for w in wanted {
            if scenario_of(w).is_none() {
                return Err(Error::usage(format!(
                    "--categories: {}",
                    unknown_category(w)
                )));
            }
            if !files.iter().any(|f| &f.category == w) {
                return Err(Error::usage(format!(
                    "--categories: no `{w}` folder with an Ego_birdseye file in {}",
                    args.raw.display()
                )));
            }
        }
        files.retain(|f| wanted.contains(&f.category));
    }
    let metadata = read_metadata_within(&meta_path, &bounds)?;
    let config_json = serde_json::to_string(&config).unwrap_or_default();
    let options = StageOptions {
        store: args.stage.store.clone(),
        stage: "tracks".into(),
        scope: "SHRP2/".into(),
        code_version: crate::code_version(),
        config_json: config_json.clone(),
        shard: args.stage.shard,
        remove_missing: args.categories.is_none(),
        keep_going: args.stage.keep_going,
        wait_for_lock: !args.stage.no_wait,
    };
    let recorded = |p: &Path| (p.to_path_buf(), p.display().to_string());
    let units: Vec<Unit> = files
        .iter()
        .map(|f| {
            let mut inputs = vec![recorded(&f.ego)];
            if let Ok(s) = &f.surrounding {
                inputs.push(recorded(s));
            }
            inputs.push(recorded(&meta_path));
            Unit {
                name: format!("SHRP2/{}", f.stem),
                inputs,
            }
        })
        .collect();
    let by_name: HashMap<String, &InputFile> = files
        .iter()
        .map(|f| (format!("SHRP2/{}", f.stem), f))
        .collect();
    let store = rhp_schemas::store::Store::new(&args.stage.store);
    let raw = args.raw.clone();
    Ok(run_units(&options, units, |unit| {
        let file = by_name[&unit.name];
        let surrounding = file
            .surrounding
            .as_ref()
            .map_err(|m| Error::input(&file.ego, None, None, m.clone()))?;
        let ego = Frame::read(&file.ego)?;
        let sur = Frame::read(surrounding)?;
        let source = file
            .ego
            .strip_prefix(&raw)
            .unwrap_or(&file.ego)
            .display()
            .to_string();
        let converted = convert_within(
            &ego,
            &sur,
            &metadata,
            &file.category,
            stride,
            &source,
            &bounds,
        )?;
        let tracks_path = store.tracks(Dataset::Shrp2.as_str(), &file.stem);
        let events_path = store.events(&file.stem);
        let events_rows = converted.events.len() as u64;
        let batch = converted.events.to_batch()?;
        let rows = converted.tracks.write(&tracks_path, &config_json)?;
        let options = WriteOptions {
            config_json: config_json.clone(),
            ..WriteOptions::default()
        };
        if let Err(e) = write_batches(&events_path, &events_schema(), &[batch], &options) {
            // Leave no half of the unit behind: the tracks file goes too.
            let _ = std::fs::remove_file(&tracks_path);
            return Err(e.into());
        }
        Ok::<_, Error>(vec![
            Output {
                path: tracks_path,
                rows,
            },
            Output {
                path: events_path,
                rows: events_rows,
            },
        ])
    })?)
}

/// Rows of one `events` file (see `rhp_schemas::events`).
#[derive(Debug, Default, Clone, PartialEq)]
#[allow(missing_docs)]
pub struct EventRows {
    pub event_id: Vec<i64>,
    pub category: Vec<String>,
    pub scenario: Vec<Scenario>,
    pub source_file: Vec<String>,
    pub ego_length: Vec<f64>,
    pub ego_width: Vec<f64>,
    pub num_samples: Vec<i64>,
    pub duration: Vec<f64>,
    pub num_objects: Vec<i64>,
    pub event_start: Vec<Option<f64>>,
    pub event_end: Vec<Option<f64>>,
    pub impact: Vec<Option<f64>>,
    pub target_id: Vec<Option<i64>>,
    pub timestamp_start: Vec<i64>,
}

impl EventRows {
    /// Number of events.
    pub fn len(&self) -> usize {
        self.event_id.len()
    }

    /// Whether there are no events.
    pub fn is_empty(&self) -> bool {
        self.event_id.is_empty()
    }

    /// The rows as one batch of the `events` schema, sorted by `recording` (the id as text).
    pub fn to_batch(&self) -> Result<RecordBatch> {
        let mut order: Vec<usize> = (0..self.len()).collect();
        order.sort_by_key(|&i| self.event_id[i].to_string());
        let pick = |v: &Vec<f64>| {
            Arc::new(Float64Array::from(
                order.iter().map(|&i| v[i]).collect::<Vec<_>>(),
            )) as ArrayRef
        };
        let pick_opt = |v: &Vec<Option<f64>>| {
            Arc::new(Float64Array::from(
                order.iter().map(|&i| v[i]).collect::<Vec<_>>(),
            )) as ArrayRef
        };
        let columns: Vec<ArrayRef> = vec![
            Arc::new(StringArray::from_iter_values(
                order.iter().map(|_| Dataset::Shrp2.as_str()),
            )),
            Arc::new(StringArray::from_iter_values(
                order.iter().map(|&i| self.event_id[i].to_string()),
            )),
            Arc::new(Int64Array::from(
                order.iter().map(|&i| self.event_id[i]).collect::<Vec<_>>(),
            )),
            Arc::new(StringArray::from_iter_values(
                order.iter().map(|&i| self.category[i].as_str()),
            )),
            Arc::new(StringArray::from_iter_values(
                order.iter().map(|&i| self.scenario[i].as_str()),
            )),
            Arc::new(StringArray::from_iter_values(
                order.iter().map(|&i| self.source_file[i].as_str()),
            )),
            pick(&self.ego_length),
            pick(&self.ego_width),
            Arc::new(Int64Array::from(
                order
                    .iter()
                    .map(|&i| self.num_samples[i])
                    .collect::<Vec<_>>(),
            )),
            pick(&self.duration),
            Arc::new(Int64Array::from(
                order
                    .iter()
                    .map(|&i| self.num_objects[i])
                    .collect::<Vec<_>>(),
            )),
            pick_opt(&self.event_start),
            pick_opt(&self.event_end),
            pick_opt(&self.impact),
            Arc::new(Int64Array::from(
                order.iter().map(|&i| self.target_id[i]).collect::<Vec<_>>(),
            )),
            Arc::new(Int64Array::from(
                order
                    .iter()
                    .map(|&i| self.timestamp_start[i])
                    .collect::<Vec<_>>(),
            )),
        ];
        RecordBatch::try_new(events_schema(), columns)
            .map_err(|source| Error::arrow("building events rows".into(), source))
    }
}

/// The `tracks` and `events` rows of one input file.
#[derive(Debug, Clone)]
pub struct Converted {
    /// `tracks` rows (unsorted; [`TrackRows::write`] sorts).
    pub tracks: TrackRows,
    /// One row per event.
    pub events: EventRows,
}

/// The 10 Hz frames of the timestamps `ts` (file order) on the clock starting at `ts0`;
/// errors name the row of `frame` and say which event.
fn frames_of(
    frame: &Frame,
    rows: &[usize],
    ts: &[i64],
    ts0: i64,
    event: i64,
    what: &str,
) -> Result<Vec<i64>> {
    let mut out = Vec::with_capacity(rows.len());
    let mut prev: Option<(i64, i64)> = None;
    for &r in rows {
        let t = ts[r];
        if let Some((pt, _)) = prev
            && t <= pt
        {
            return Err(frame.error(
                Some(r),
                Some("timestamp"),
                format!("event {event}{what}: timestamps not increasing ({t} ms after {pt} ms)"),
            ));
        }
        // Hostile timestamps (near the i64 range) must be an error, not an overflow.
        let Some(d) = t.checked_sub(ts0).filter(|d| d.checked_add(50).is_some()) else {
            return Err(frame.error(
                Some(r),
                Some("timestamp"),
                format!(
                    "event {event}{what}: {t} ms is out of range of the event's clock (first sample {ts0} ms)"
                ),
            ));
        };
        let f = (d + 50).div_euclid(100);
        if (d - 100 * f).abs() > CLOCK_TOLERANCE_MS {
            return Err(frame.error(
                Some(r),
                Some("timestamp"),
                format!("event {event}{what}: {t} ms is not on the event's 10 Hz clock (first sample {ts0} ms)"),
            ));
        }
        if f < 0 {
            return Err(frame.error(
                Some(r),
                Some("timestamp"),
                format!(
                    "event {event}{what}: {t} ms is before the event's first ego sample ({ts0} ms)"
                ),
            ));
        }
        if let Some((_, pf)) = prev
            && f <= pf
        {
            return Err(frame.error(
                Some(r),
                Some("timestamp"),
                format!("event {event}{what}: two samples in one 0.1 s step ({t} ms)"),
            ));
        }
        prev = Some((t, f));
        out.push(f);
    }
    Ok(out)
}

/// The `tracks` state computed from row `row` of `frame` (x, y, vx, vy, ax, ay, heading) must be
/// finite: inputs that are finite but huge (1e308) overflow products and differences.
fn check_derived(frame: &Frame, row: usize, state: &[f64; 7]) -> Result<()> {
    const NAMES: [&str; 7] = ["x", "y", "vx", "vy", "ax", "ay", "heading"];
    match state.iter().position(|v| !v.is_finite()) {
        Some(k) => Err(frame.error(
            Some(row),
            None,
            format!(
                "the `tracks` column `{}` computed from this row is {} (a value too large to compute with)",
                NAMES[k], state[k]
            ),
        )),
        None => Ok(()),
    }
}

/// Finite-difference derivative of `v` sampled at the 10 Hz `frames`: central inside each run of
/// consecutive frames, one-sided at a run's ends, 0 for a lone sample.
pub fn finite_difference(frames: &[i64], v: &[f64]) -> Vec<f64> {
    let dt = 1.0 / f64::from(SOURCE_HZ);
    let n = v.len();
    (0..n)
        .map(|i| {
            let prev = i > 0 && frames[i - 1] == frames[i] - 1;
            let next = i + 1 < n && frames[i + 1] == frames[i] + 1;
            match (prev, next) {
                (true, true) => (v[i + 1] - v[i - 1]) / (2.0 * dt),
                (false, true) => (v[i + 1] - v[i]) / dt,
                (true, false) => (v[i] - v[i - 1]) / dt,
                (false, false) => 0.0,
            }
        })
        .collect()
}

/// [`convert_within`] under the default bounds ([`Bounds::DEFAULT`]).
pub fn convert(
    ego: &Frame,
    sur: &Frame,
    metadata: &BTreeMap<i64, EventMeta>,
    category: &str,
    stride: i64,
    source: &str,
) -> Result<Converted> {
    convert_within(
        ego,
        sur,
        metadata,
        category,
        stride,
        source,
        &Bounds::DEFAULT,
    )
}

/// The first value of `columns` (of `frame`) outside its bound, as an error naming the row.
fn check_bounds(
    frame: &Frame,
    bounds: &Bounds,
    columns: &[(&str, &[f64], Quantity)],
) -> Result<()> {
    match bounds.first_outside(columns) {
        Some((row, column, message)) => Err(frame.error(Some(row), Some(column), message)),
        None => Ok(()),
    }
}

/// Converts one ego table and its surrounding table (of the folder `category`) to `tracks` rows
/// decimated by `stride`, and one `events` row per event; `source` names the ego file in the
/// events table. Every row's values (the rows the decimation drops included) must keep
/// `bounds` ([`crate::bounds`]; positions within the event's extent).
pub fn convert_within(
    ego: &Frame,
    sur: &Frame,
    metadata: &BTreeMap<i64, EventMeta>,
    category: &str,
    stride: i64,
    source: &str,
    bounds: &Bounds,
) -> Result<Converted> {
    for c in EGO_COLUMNS {
        ego.column(c)?;
    }
    for c in SURROUNDING_COLUMNS {
        sur.column(c)?;
    }
    let scenario = scenario_of(category)
        .ok_or_else(|| Error::input(&ego.file, None, None, unknown_category(category)))?;
    let e_id = ego.i64s("event_id")?;
    let e_ts = ego.i64s("timestamp")?;
    ego.f64s("time")?;
    let e_x = ego.f64s("x_ekf")?;
    let e_y = ego.f64s("y_ekf")?;
    let e_psi = ego.f64s("psi_ekf")?;
    let e_v = ego.f64s("v_ekf")?;
    let e_omega = ego.f64s("omega_ekf")?;
    let e_acc = ego.f64s("acc_ekf")?;
    let e_flag = ego.i64s("event")?;
    check_bounds(
        ego,
        bounds,
        &[
            ("psi_ekf", &e_psi, Quantity::Heading),
            ("v_ekf", &e_v, Quantity::Speed),
            ("omega_ekf", &e_omega, Quantity::YawRate),
            ("acc_ekf", &e_acc, Quantity::Acceleration),
        ],
    )?;
    if let Some(r) = e_flag.iter().position(|&f| f != 0 && f != 1) {
        return Err(ego.error(
            Some(r),
            Some("event"),
            format!("{} is not a 0/1 flag", e_flag[r]),
        ));
    }

    let mut events: BTreeMap<i64, Vec<usize>> = BTreeMap::new();
    for (r, &id) in e_id.iter().enumerate() {
        events.entry(id).or_default().push(r);
    }
    let s_id = sur.i64s("event_id")?;
    let s_target = sur.i64s("target_id")?;
    let s_ts = sur.i64s("timestamp")?;
    sur.f64s("time")?;
    let s_x = sur.f64s("x_ekf")?;
    let s_y = sur.f64s("y_ekf")?;
    let s_v = sur.f64s("v_ekf")?;
    let s_psi = sur.f64s("psi_ekf")?;
    check_bounds(
        sur,
        bounds,
        &[
            ("v_ekf", &s_v, Quantity::Speed),
            ("psi_ekf", &s_psi, Quantity::Heading),
        ],
    )?;
    let mut objects: BTreeMap<i64, BTreeMap<i64, Vec<usize>>> = BTreeMap::new();
    for r in 0..sur.rows {
        let id = s_id[r];
        if !events.contains_key(&id) {
            let message = if metadata.contains_key(&id) {
                format!("event {id} has no ego rows in {}", ego.file.display())
            } else {
                format!(
                    "surrounding rows of unknown event {id} (neither in {} nor in {METADATA_FILE})",
                    ego.file.display()
                )
            };
            return Err(sur.error(Some(r), Some("event_id"), message));
        }
        if s_target[r] <= 0 {
            return Err(sur.error(
                Some(r),
                Some("target_id"),
                format!(
                    "event {id}: target_id {} (must be positive; agent 0 is the ego)",
                    s_target[r]
                ),
            ));
        }
        objects
            .entry(id)
            .or_default()
            .entry(s_target[r])
            .or_default()
            .push(r);
    }

    let mut tracks = TrackRows::with_capacity((ego.rows + sur.rows) / stride.max(1) as usize + 1);
    let mut out = EventRows::default();
    for (&id, rows) in &events {
        let first = rows[0];
        let meta = metadata.get(&id).ok_or_else(|| {
            ego.error(
                Some(first),
                Some("event_id"),
                format!("event {id} is not in {METADATA_FILE}"),
            )
        })?;
        if meta.category != category {
            return Err(ego.error(
                Some(first),
                Some("event_id"),
                format!(
                    "event {id} is a `{}` event in {METADATA_FILE}, but its file is in the `{category}` folder",
                    meta.category
                ),
            ));
        }
        let ts0 = e_ts[first];
        let frames = frames_of(ego, rows, &e_ts, ts0, id, "")?;
        let empty = BTreeMap::new();
        let objs = objects.get(&id).unwrap_or(&empty);
        let object_frames: Vec<Vec<i64>> = objs
            .iter()
            .map(|(&target, orows)| {
                frames_of(sur, orows, &s_ts, ts0, id, &format!(", target {target}"))
            })
            .collect::<Result<_>>()?;
        // Every position of the event, on every row, within its extent: the distance covered
        // at the speed bound over the event's duration, from the ego's start at the origin.
        let last = object_frames
            .iter()
            .flatten()
            .chain(&frames)
            .copied()
            .max()
            .unwrap_or(0);
        let extent = Quantity::Position(Extent::shrp2_event(
            id,
            last as f64 / f64::from(SOURCE_HZ),
            bounds.max_speed_m_s,
        ));
        for (frame, rows, x, y) in std::iter::once((ego, rows, &e_x, &e_y))
            .chain(objs.values().map(|orows| (sur, orows, &s_x, &s_y)))
        {
            for &r in rows {
                for (name, v) in [("x_ekf", x[r]), ("y_ekf", y[r])] {
                    bounds
                        .check(&extent, v)
                        .map_err(|m| frame.error(Some(r), Some(name), m))?;
                }
            }
        }
        let recording = id.to_string();
        let mut flags: HashMap<i64, bool> = HashMap::with_capacity(rows.len());
        let (mut start, mut end) = (None, None);
        for (&r, &f) in rows.iter().zip(&frames) {
            let flag = e_flag[r] == 1;
            flags.insert(f, flag);
            let t = f as f64 / f64::from(SOURCE_HZ);
            if flag {
                start.get_or_insert(t);
                end = Some(t);
            }
            if f % stride != 0 {
                continue;
            }
            let (psi, v, a, w) = (e_psi[r], e_v[r], e_acc[r], e_omega[r]);
            let (s, c) = psi.sin_cos();
            let state = [
                e_x[r],
                e_y[r],
                v * c,
                v * s,
                a * c - v * w * s,
                a * s + v * w * c,
                psi,
            ];
            check_derived(ego, r, &state)?;
            push_row(
                &mut tracks,
                &recording,
                0,
                f,
                state,
                (meta.ego_length, meta.ego_width, false),
                Some(flag),
            );
        }
        for ((&target, orows), of) in objs.iter().zip(object_frames) {
            let known = meta.target_id == Some(target);
            let length = meta.target_length.filter(|_| known);
            let width = meta
                .target_width
                .filter(|_| known)
                .unwrap_or(DEFAULT_OBJECT_WIDTH_M);
            let (len, is_default) = match length {
                Some(l) => (l, false),
                None => (DEFAULT_OBJECT_LENGTH_M, true),
            };
            let vx: Vec<f64> = orows.iter().map(|&r| s_v[r] * s_psi[r].cos()).collect();
            let vy: Vec<f64> = orows.iter().map(|&r| s_v[r] * s_psi[r].sin()).collect();
            let ax = finite_difference(&of, &vx);
            let ay = finite_difference(&of, &vy);
            for (k, (&r, &f)) in orows.iter().zip(&of).enumerate() {
                if f % stride != 0 {
                    continue;
                }
                let (s, c) = s_psi[r].sin_cos();
                let state = [
                    s_x[r] - 0.5 * len * c,
                    s_y[r] - 0.5 * len * s,
                    vx[k],
                    vy[k],
                    ax[k],
                    ay[k],
                    s_psi[r],
                ];
                check_derived(sur, r, &state)?;
                push_row(
                    &mut tracks,
                    &recording,
                    target,
                    f,
                    state,
                    (len, width, is_default),
                    flags.get(&f).copied(),
                );
            }
        }
        out.event_id.push(id);
        out.category.push(category.to_string());
        out.scenario.push(scenario);
        out.source_file.push(source.to_string());
        out.ego_length.push(meta.ego_length);
        out.ego_width.push(meta.ego_width);
        out.num_samples.push(rows.len() as i64);
        out.duration
            .push((frames[frames.len() - 1] - frames[0]) as f64 / f64::from(SOURCE_HZ));
        out.num_objects.push(objs.len() as i64);
        out.event_start.push(start);
        out.event_end.push(end);
        out.impact.push(
            meta.impact_timestamp
                .map(|t| (i128::from(t) - i128::from(ts0)) as f64 / 1000.0),
        );
        out.target_id.push(meta.target_id);
        out.timestamp_start.push(ts0);
    }
    Ok(Converted {
        tracks,
        events: out,
    })
}

/// Appends one row: `state` is x, y, vx, vy, ax, ay, heading; `size` is length, width,
/// length_is_default.
fn push_row(
    rows: &mut TrackRows,
    recording: &str,
    agent: i64,
    frame: i64,
    state: [f64; 7],
    size: (f64, f64, bool),
    in_event: Option<bool>,
) {
    rows.dataset.push(Dataset::Shrp2);
    rows.recording.push(recording.to_string());
    rows.agent_id.push(agent);
    rows.is_ego.push(agent == 0);
    rows.frame.push(frame);
    rows.t.push(frame as f64 / f64::from(SOURCE_HZ));
    rows.road.push(0);
    rows.x.push(state[0]);
    rows.y.push(state[1]);
    rows.vx.push(state[2]);
    rows.vy.push(state[3]);
    rows.ax.push(state[4]);
    rows.ay.push(state[5]);
    rows.heading.push(state[6]);
    rows.length.push(size.0);
    rows.width.push(size.1);
    rows.class.push(AgentClass::Vehicle);
    rows.lane_id.push(None);
    for n in &mut rows.neighbours {
        n.push(None);
    }
    rows.in_event.push(in_event);
    rows.length_is_default.push(size.2);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn categories_map_to_scenarios() {
        assert_eq!(scenario_of("Crash"), Some(Scenario::Crash));
        assert_eq!(scenario_of("SecondaryNearCrash"), Some(Scenario::NearCrash));
        assert_eq!(scenario_of("SafeBaseline"), Some(Scenario::Safe));
        assert_eq!(scenario_of("crash"), None);
        assert!(
            rhp_schemas::enums::SHRP2_CATEGORIES
                .iter()
                .all(|(c, s)| scenario_of(c) == Some(*s))
        );
    }

    #[test]
    fn stride_divides_ten() {
        assert_eq!(stride(5).unwrap(), 2);
        assert_eq!(stride(10).unwrap(), 1);
        assert_eq!(stride(1).unwrap(), 10);
        assert!(
            stride(3)
                .unwrap_err()
                .to_string()
                .contains("does not divide")
        );
        assert!(stride(0).is_err());
    }

    #[test]
    fn finite_differences_respect_runs() {
        // v = 2 t + 1 sampled at frames 0,1,2 then a lone 5, then 7,8.
        let frames = [0, 1, 2, 5, 7, 8];
        let v: Vec<f64> = frames
            .iter()
            .map(|&f| 2.0 * f as f64 / 10.0 + 1.0)
            .collect();
        let a = finite_difference(&frames, &v);
        let want = [2.0, 2.0, 2.0, 0.0, 2.0, 2.0];
        for (x, w) in a.iter().zip(want) {
            assert!((x - w).abs() < 1e-12, "{a:?}");
        }
    }

    #[test]
    fn chunk_names() {
        assert_eq!(
            chunk_of("Ego_birdseye.h5", "Ego_birdseye"),
            Some((None, Format::H5))
        );
        assert_eq!(
            chunk_of("Ego_birdseye_3.csv", "Ego_birdseye"),
            Some((Some("3".into()), Format::Csv))
        );
        assert_eq!(chunk_of("Ego_birdseye_x.h5", "Ego_birdseye"), None);
        assert_eq!(chunk_of("Ego_birdseye.txt", "Ego_birdseye"), None);
    }
}
