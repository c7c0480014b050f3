//! highD recordings -> `tracks` (road frame, decimated) and `recordings` (one row each).
//!
//! A recording `NN` is a unit of the incremental runner; its inputs are the three CSV files.
//! Conversion to the road frame (FORMATS.md): the box's upper-left corner becomes the centre;
//! direction 2 keeps x and flips y, direction 1 flips x and keeps y, for positions, velocities
//! and accelerations alike.
pub mod format;

use crate::bounds::{Bounds, Extent, Quantity};
use crate::csv::{Csv, floats, ints, read_csv, texts};
use crate::options::IngestOptions;
use crate::{Error, Result};
use arrow::array::{
    ArrayRef, Float64Array, Float64Builder, Int32Array, Int64Array, ListBuilder, RecordBatch,
    StringArray,
};
use format::{NEIGHBOUR_COLUMNS, RECORDING_META, TRACKS, TRACKS_META, file_names};
use rhp_schemas::enums::{AgentClass, Dataset};
use rhp_schemas::runtime::cli::init_threads;
use rhp_schemas::runtime::parquet_io::{WriteOptions, write_batches};
use rhp_schemas::runtime::stage::{Output, StageOptions, Summary, Unit, run_units};
use rhp_schemas::tracks::TrackRows;
use rhp_schemas::tracks::recordings_schema;
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Options of `rhp-ingest highd`.
#[derive(Debug, Clone)]
pub struct HighdOptions {
    /// Folder with `NN_recordingMeta.csv`, `NN_tracksMeta.csv`, `NN_tracks.csv`.
    pub raw: PathBuf,
    /// Only these recordings (comma-separated ids, e.g. `01,07`); outputs of others are kept.
    pub recordings: Option<Vec<String>>,
    /// Store and run options.
    pub stage: IngestOptions,
}

impl HighdOptions {
    /// Every recording of `raw` into `store`, the other options at their defaults
    /// ([`IngestOptions::new`]).
    pub fn new(raw: impl Into<PathBuf>, store: impl Into<PathBuf>) -> Self {
        HighdOptions {
            raw: raw.into(),
            recordings: None,
            stage: IngestOptions::new(store),
        }
    }
}

/// The configuration of a highD ingest that affects its outputs.
#[derive(Debug, Clone, serde::Serialize)]
pub struct HighdConfig {
    /// Output rate in Hz.
    pub hz: u32,
}

/// Runs `rhp-ingest highd`: every recording of `args.raw` that is new or changed is converted.
pub fn run(args: &HighdOptions) -> Result<Summary> {
    init_threads(args.stage.threads)?;
    let config = HighdConfig { hz: args.stage.hz };
    if config.hz == 0 {
        return Err(Error::usage("--hz must be positive".into()));
    }
    let bounds = args.stage.bounds;
    bounds.validate().map_err(Error::usage)?;
    rhp_schemas::store::Store::new(&args.stage.store).require_not_file()?;
    let mut units = discover(&args.raw)?;
    // Nothing skipped silently: a folder without highD recordings (another dataset's, a typo
    // one level up) is an error, not a run that ingests nothing and succeeds.
    if units.is_empty() {
        return Err(Error::usage(format!(
            "--raw {}: no highD recordings (NN_tracks.csv, NN_tracksMeta.csv, NN_recordingMeta.csv); rhp-ingest synth highd --out {} makes some",
            args.raw.display(),
            args.raw.display()
        )));
    }
    if let Some(wanted) = &args.recordings {
        let wanted: Vec<String> = wanted.iter().map(|w| normalise_id(w)).collect();
        for w in &wanted {
            if !units.contains_key(w) {
                return Err(Error::usage(format!(
                    "--recordings: no files of recording `{w}` in {} (recordings are named by \
                     their two-digit id: `{w}_tracks.csv`, `{w}_tracksMeta.csv`, \
                     `{w}_recordingMeta.csv`)",
                    args.raw.display()
                )));
            }
        }
        units.retain(|id, _| wanted.contains(id));
    }
    let config_json = serde_json::to_string(&config).unwrap_or_default();
    let options = StageOptions {
        store: args.stage.store.clone(),
        stage: "tracks".into(),
        scope: "highD/".into(),
        code_version: crate::code_version(),
        config_json: config_json.clone(),
        shard: args.stage.shard,
        remove_missing: args.recordings.is_none(),
        keep_going: args.stage.keep_going,
        wait_for_lock: !args.stage.no_wait,
    };
    let raw = args.raw.clone();
    let unit_list: Vec<Unit> = units
        .keys()
        .map(|id| Unit {
            name: format!("highD/{id}"),
            inputs: file_names(id)
                .into_iter()
                .filter(|n| raw.join(n).exists())
                .map(|n| (raw.join(&n), raw.join(&n).display().to_string()))
                .collect(),
        })
        .collect();
    let store = rhp_schemas::store::Store::new(&args.stage.store);
    Ok(run_units(&options, unit_list, |unit| {
        let id = unit.name.trim_start_matches("highD/");
        let recording = read_recording_within(&raw, id, config.hz, &bounds)?;
        let tracks_path = store.tracks(Dataset::HighD.as_str(), id);
        let meta_path = store.recordings(id);
        let rows = recording.tracks.len() as u64;
        let meta_batch = recording.meta.to_batch(rows)?;
        let options = WriteOptions {
            config_json: config_json.clone(),
            ..WriteOptions::default()
        };
        recording.tracks.write(&tracks_path, &config_json)?;
        write_batches(&meta_path, &recordings_schema(), &[meta_batch], &options)?;
        Ok::<_, Error>(vec![
            Output {
                path: tracks_path,
                rows,
            },
            Output {
                path: meta_path,
                rows: 1,
            },
        ])
    })?)
}

fn normalise_id(id: &str) -> String {
    match id.trim().parse::<u32>() {
        Ok(n) => format!("{n:02}"),
        Err(_) => id.trim().to_string(),
    }
}

/// The recordings in `raw`: ids with at least one of the three files (a recording missing one
/// of them fails as bad input when processed).
pub fn discover(raw: &Path) -> Result<BTreeMap<String, ()>> {
    let entries = std::fs::read_dir(raw).map_err(|e| match e.kind() {
        std::io::ErrorKind::NotFound => {
            Error::usage(format!("--raw {}: no such folder", raw.display()))
        }
        _ => Error::io(raw, e),
    })?;
    let mut ids = BTreeMap::new();
    for entry in entries {
        let entry = entry.map_err(|e| Error::io(raw, e))?;
        let name = entry.file_name().to_string_lossy().into_owned();
        for suffix in ["_recordingMeta.csv", "_tracksMeta.csv", "_tracks.csv"] {
            if let Some(id) = name.strip_suffix(suffix)
                && !id.is_empty()
                && id.bytes().all(|b| b.is_ascii_digit())
            {
                ids.insert(id.to_string(), ());
            }
        }
    }
    Ok(ids)
}

/// One recording's metadata, converted (the `recordings` row).
#[derive(Debug, Clone, PartialEq)]
pub struct RecordingMeta {
    /// Recording id (`01`).
    pub id: String,
    /// Source frame rate, Hz.
    pub source_hz: f64,
    /// Output rate, Hz.
    pub hz: f64,
    /// highD location id.
    pub location_id: i32,
    /// Speed limit in m/s; `None` for no limit.
    pub speed_limit: Option<f64>,
    /// Year.
    pub year: i32,
    /// Month 1..12.
    pub month: i32,
    /// Weekday as written.
    pub weekday: String,
    /// Start time `HH:MM`.
    pub start_time: String,
    /// Duration, s.
    pub duration: f64,
    /// Total driven distance, m.
    pub total_driven_distance: f64,
    /// Total driven time, s.
    pub total_driven_time: f64,
    /// Vehicles, cars, trucks.
    pub num_vehicles: i64,
    /// Cars.
    pub num_cars: i64,
    /// Trucks.
    pub num_trucks: i64,
    /// Lane markings of direction 1 as road-frame y, left to right of the driver (m).
    pub markings_road1_y: Vec<f64>,
    /// Lane markings of direction 2 as road-frame y, left to right of the driver (m).
    pub markings_road2_y: Vec<f64>,
}

impl RecordingMeta {
    fn to_batch(&self, num_rows: u64) -> Result<RecordBatch> {
        let list = |values: &[f64]| {
            let mut b = ListBuilder::new(Float64Builder::new()).with_field(Arc::new(
                arrow::datatypes::Field::new("item", arrow::datatypes::DataType::Float64, false),
            ));
            b.values().append_slice(values);
            b.append(true);
            Arc::new(b.finish()) as ArrayRef
        };
        let columns: Vec<ArrayRef> = vec![
            Arc::new(StringArray::from(vec![Dataset::HighD.as_str()])),
            Arc::new(StringArray::from(vec![self.id.clone()])),
            Arc::new(Float64Array::from(vec![self.source_hz])),
            Arc::new(Float64Array::from(vec![self.hz])),
            Arc::new(Int32Array::from(vec![self.location_id])),
            Arc::new(Float64Array::from(vec![self.speed_limit])),
            Arc::new(Int32Array::from(vec![self.year])),
            Arc::new(Int32Array::from(vec![self.month])),
            Arc::new(StringArray::from(vec![self.weekday.clone()])),
            Arc::new(StringArray::from(vec![self.start_time.clone()])),
            Arc::new(Float64Array::from(vec![self.duration])),
            Arc::new(Float64Array::from(vec![self.total_driven_distance])),
            Arc::new(Float64Array::from(vec![self.total_driven_time])),
            Arc::new(Int64Array::from(vec![self.num_vehicles])),
            Arc::new(Int64Array::from(vec![self.num_cars])),
            Arc::new(Int64Array::from(vec![self.num_trucks])),
            list(&self.markings_road1_y),
            list(&self.markings_road2_y),
            Arc::new(Int64Array::from(vec![num_rows as i64])),
        ];
        RecordBatch::try_new(recordings_schema(), columns)
            .map_err(|source| Error::arrow(format!("recording {} metadata", self.id), source))
    }
}

/// A converted recording.
#[derive(Debug)]
pub struct Recording {
    /// The `recordings` row.
    pub meta: RecordingMeta,
    /// The `tracks` rows (decimated, road frame).
    pub tracks: TrackRows,
}

/// Reads, validates and converts recording `id` of folder `raw` at `hz`, under the default
/// bounds ([`Bounds::DEFAULT`]; [`read_recording_within`] takes others).
pub fn read_recording(raw: &Path, id: &str, hz: u32) -> Result<Recording> {
    read_recording_within(raw, id, hz, &Bounds::DEFAULT)
}

/// The naming rule of highD files: `NN_recordingMeta.csv`, `NN_tracksMeta.csv` and
/// `NN_tracks.csv`, where `NN` is the recording's id in two digits (`01`..`60`).
pub const NAMING_RULE: &str = "highD files are named by the recording's two-digit id: \
     `01_recordingMeta.csv`, `01_tracksMeta.csv`, `01_tracks.csv` for recording 1";

/// Reads, validates and converts recording `id` of folder `raw` at `hz`; every raw value of
/// every row must keep `bounds` ([`crate::bounds`]).
pub fn read_recording_within(raw: &Path, id: &str, hz: u32, bounds: &Bounds) -> Result<Recording> {
    let [rec_name, meta_name, tracks_name] = file_names(id);
    if id.len() != 2 || !id.bytes().all(|b| b.is_ascii_digit()) {
        // The first of the recording's files that is there (discovery found at least one).
        let present = [&rec_name, &meta_name, &tracks_name]
            .into_iter()
            .map(|n| raw.join(n))
            .find(|p| p.exists())
            .unwrap_or_else(|| raw.join(&tracks_name));
        let two = normalise_id(id);
        let hint = if two.len() == 2 && two.bytes().all(|b| b.is_ascii_digit()) {
            format!(" (rename it to `{two}_...`)")
        } else {
            String::new()
        };
        return Err(Error::input(
            present,
            None,
            None,
            format!("`{id}` is not a two-digit recording id: {NAMING_RULE}{hint}"),
        ));
    }
    let (rec_path, meta_path, tracks_path) = (
        raw.join(rec_name),
        raw.join(meta_name),
        raw.join(tracks_name),
    );
    for p in [&rec_path, &meta_path, &tracks_path] {
        if !p.exists() {
            return Err(Error::input(
                p,
                None,
                None,
                format!("file is missing (recording {id} needs all three CSV files)"),
            ));
        }
    }
    let (meta, stride, meta_line) = parse_recording_meta(&rec_path, id, hz, bounds)?;
    let vehicles = read_tracks_meta(&meta_path, bounds)?;
    check_vehicle_totals(&rec_path, meta_line, &meta, &vehicles)?;
    let tracks = read_tracks(
        &tracks_path,
        &meta_path,
        id,
        &meta,
        &vehicles,
        stride,
        bounds,
    )?;
    Ok(Recording { meta, tracks })
}

/// Parses `NN_recordingMeta.csv` of recording `id`; returns the metadata and the decimation
/// stride (source frames per output step) for `hz`. Its values must keep `bounds`.
pub fn read_recording_meta(
    path: &Path,
    id: &str,
    hz: u32,
    bounds: &Bounds,
) -> Result<(RecordingMeta, i64)> {
    parse_recording_meta(path, id, hz, bounds).map(|(meta, stride, _)| (meta, stride))
}

/// [`read_recording_meta`], and the file line of the metadata row.
fn parse_recording_meta(
    path: &Path,
    id: &str,
    hz: u32,
    bounds: &Bounds,
) -> Result<(RecordingMeta, i64, u64)> {
    let csv = read_csv(path, &RECORDING_META)?;
    let df = &csv.frame;
    if df.height() != 1 {
        return Err(Error::input(
            path,
            None,
            None,
            format!("{} data rows, expected exactly 1", df.height()),
        ));
    }
    let line = csv.line(0);
    let text = |name: &str| -> Result<String> { Ok(texts(df, name, path)?.remove(0)) };
    let float = |name: &str| -> Result<f64> { Ok(floats(df, name, path)?[0]) };
    let int = |name: &str| -> Result<i64> { Ok(ints(df, name, path)?[0]) };
    let bad = |column: &str, message: String| Error::input(path, Some(line), Some(column), message);

    let source_hz = float("frameRate")?;
    let rounded = source_hz.round();
    if source_hz <= 0.0 || (source_hz - rounded).abs() > 1e-9 {
        return Err(bad(
            "frameRate",
            format!("{source_hz} is not a positive whole number of frames per second"),
        ));
    }
    let source = rounded as i64;
    if i64::from(hz) > source || source % i64::from(hz) != 0 {
        return Err(Error::usage(format!(
            "--hz {hz} does not divide the source rate {source} Hz of {}",
            path.display()
        )));
    }
    let month_text = text("month")?;
    let (month, year) = month_text
        .split_once('.')
        .and_then(|(m, y)| Some((m.parse::<i32>().ok()?, y.parse::<i32>().ok()?)))
        .filter(|(m, _)| (1..=12).contains(m))
        .ok_or_else(|| bad("month", format!("`{month_text}` is not MM.YYYY")))?;
    let start_time = text("startTime")?;
    let valid_time = start_time
        .split_once(':')
        .and_then(|(h, m)| Some((h.parse::<u32>().ok()?, m.parse::<u32>().ok()?)))
        .is_some_and(|(h, m)| h < 24 && m < 60 && start_time.len() == 5);
    if !valid_time {
        return Err(bad("startTime", format!("`{start_time}` is not HH:MM")));
    }
    let markings = |name: &str| -> Result<Vec<f64>> {
        let t = text(name)?;
        let values: Option<Vec<f64>> = t
            .split(';')
            .map(|v| v.trim().parse::<f64>().ok().filter(|v| v.is_finite()))
            .collect();
        let values = values
            .filter(|v| v.len() >= 2 && v.windows(2).all(|w| w[0] < w[1]))
            .ok_or_else(|| {
                bad(
                    name,
                    format!(
                        "`{t}` is not an increasing `;`-separated list of at least two y positions"
                    ),
                )
            })?;
        let position = Quantity::Position(Extent::highd_markings());
        if let Some((_, _, m)) = bounds.first_outside(&[(name, &values[..], position)]) {
            return Err(bad(name, format!("in `{t}`: {m}")));
        }
        Ok(values)
    };
    let speed_limit = float("speedLimit")?;
    if speed_limit >= 0.0
        && let Err(m) = bounds.check(&Quantity::Speed, speed_limit)
    {
        return Err(bad("speedLimit", format!("{m} (-1 means no limit)")));
    }
    let file_id = int("id")?;
    if normalise_id(&file_id.to_string()) != id {
        let file = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        return Err(bad(
            "id",
            format!(
                "recording id {file_id} does not match the file name `{file}`, which names \
                 recording `{id}` ({NAMING_RULE}; recording {file_id} belongs in `{}_...`)",
                normalise_id(&file_id.to_string())
            ),
        ));
    }
    // Direction 1 keeps image y (its driver's left is image-down); direction 2 flips it.
    let mut road1: Vec<f64> = markings("upperLaneMarkings")?;
    road1.reverse();
    let road2: Vec<f64> = markings("lowerLaneMarkings")?
        .into_iter()
        .map(|y| -y)
        .collect();
    let meta = RecordingMeta {
        id: id.to_string(),
        source_hz,
        hz: f64::from(hz),
        location_id: int("locationId")? as i32,
        speed_limit: (speed_limit >= 0.0).then_some(speed_limit),
        year,
        month,
        weekday: text("weekDay")?,
        start_time,
        duration: float("duration")?,
        total_driven_distance: float("totalDrivenDistance")?,
        total_driven_time: float("totalDrivenTime")?,
        num_vehicles: int("numVehicles")?,
        num_cars: int("numCars")?,
        num_trucks: int("numTrucks")?,
        markings_road1_y: road1,
        markings_road2_y: road2,
    };
    Ok((meta, source / i64::from(hz), line))
}

/// One row of `tracksMeta`.
#[derive(Debug, Clone)]
struct Vehicle {
    line: u64,
    initial_frame: i64,
    final_frame: i64,
    num_frames: i64,
    class: AgentClass,
    direction: i32,
}

fn read_tracks_meta(path: &Path, bounds: &Bounds) -> Result<HashMap<i64, Vehicle>> {
    let csv = read_csv(path, &TRACKS_META)?;
    let df = &csv.frame;
    let id = ints(df, "id", path)?;
    let width = floats(df, "width", path)?;
    let height = floats(df, "height", path)?;
    let initial = ints(df, "initialFrame", path)?;
    let fin = ints(df, "finalFrame", path)?;
    let num = ints(df, "numFrames", path)?;
    let class = texts(df, "class", path)?;
    let direction = ints(df, "drivingDirection", path)?;
    // Every field is finite (read_csv refuses NaN and inf); these must keep their bounds too
    // (highD's `width` is the vehicle's length, `height` its width).
    let min_v = floats(df, "minXVelocity", path)?;
    let max_v = floats(df, "maxXVelocity", path)?;
    let mean_v = floats(df, "meanXVelocity", path)?;
    check_bounds(
        path,
        &csv,
        bounds,
        &[
            ("width", &width, Quantity::Length),
            ("height", &height, Quantity::Width),
            ("minXVelocity", &min_v, Quantity::Speed),
            ("maxXVelocity", &max_v, Quantity::Speed),
            ("meanXVelocity", &mean_v, Quantity::Speed),
        ],
    )?;
    let mut vehicles = HashMap::with_capacity(id.len());
    for i in 0..id.len() {
        let line = csv.line(i);
        let bad =
            |column: &str, message: String| Error::input(path, Some(line), Some(column), message);
        if fin[i] < initial[i] || num[i] != fin[i] - initial[i] + 1 {
            return Err(bad(
                "numFrames",
                format!(
                    "{} disagrees with initialFrame {} and finalFrame {}",
                    num[i], initial[i], fin[i]
                ),
            ));
        }
        let class = match class[i].as_str() {
            "Car" => AgentClass::Car,
            "Truck" | "Bus" => AgentClass::Truck,
            other => return Err(bad("class", format!("`{other}` is not Car or Truck"))),
        };
        if direction[i] != 1 && direction[i] != 2 {
            return Err(bad(
                "drivingDirection",
                format!("{} is not 1 or 2", direction[i]),
            ));
        }
        let vehicle = Vehicle {
            line,
            initial_frame: initial[i],
            final_frame: fin[i],
            num_frames: num[i],
            class,
            direction: direction[i] as i32,
        };
        if vehicles.insert(id[i], vehicle).is_some() {
            return Err(bad("id", format!("vehicle {} appears twice", id[i])));
        }
    }
    Ok(vehicles)
}

/// The first value of `columns` outside its bound, as an error naming the file line.
fn check_bounds(
    path: &Path,
    csv: &Csv,
    bounds: &Bounds,
    columns: &[(&str, &[f64], Quantity)],
) -> Result<()> {
    match bounds.first_outside(columns) {
        Some((row, column, message)) => Err(Error::input(
            path,
            Some(csv.line(row)),
            Some(column),
            message,
        )),
        None => Ok(()),
    }
}

fn check_vehicle_totals(
    path: &Path,
    line: u64,
    meta: &RecordingMeta,
    vehicles: &HashMap<i64, Vehicle>,
) -> Result<()> {
    let cars = vehicles
        .values()
        .filter(|v| v.class == AgentClass::Car)
        .count() as i64;
    let trucks = vehicles.len() as i64 - cars;
    for (column, stated, found) in [
        ("numVehicles", meta.num_vehicles, vehicles.len() as i64),
        ("numCars", meta.num_cars, cars),
        ("numTrucks", meta.num_trucks, trucks),
    ] {
        if stated != found {
            return Err(Error::input(
                path,
                Some(line),
                Some(column),
                format!("{stated} disagrees with the {found} found in tracksMeta"),
            ));
        }
    }
    Ok(())
}

fn read_tracks(
    path: &Path,
    meta_path: &Path,
    id: &str,
    meta: &RecordingMeta,
    vehicles: &HashMap<i64, Vehicle>,
    stride: i64,
    bounds: &Bounds,
) -> Result<TrackRows> {
    let csv = read_csv(path, &TRACKS)?;
    let df = &csv.frame;
    let frame = ints(df, "frame", path)?;
    let vid = ints(df, "id", path)?;
    let n = frame.len();
    let x = floats(df, "x", path)?;
    let y = floats(df, "y", path)?;
    let w = floats(df, "width", path)?;
    let h = floats(df, "height", path)?;
    let xv = floats(df, "xVelocity", path)?;
    let yv = floats(df, "yVelocity", path)?;
    let xa = floats(df, "xAcceleration", path)?;
    let ya = floats(df, "yAcceleration", path)?;
    let pv = floats(df, "precedingXVelocity", path)?;
    // Every row's values within their bounds, the rows the decimation drops included.
    let mut markings = meta.markings_road1_y.clone();
    markings.extend(meta.markings_road2_y.iter().map(|y| -y));
    check_bounds(
        path,
        &csv,
        bounds,
        &[
            ("x", &x, Quantity::Position(Extent::highd_x())),
            ("y", &y, Quantity::Position(Extent::highd_y(&markings))),
            ("width", &w, Quantity::Length),
            ("height", &h, Quantity::Width),
            ("xVelocity", &xv, Quantity::Speed),
            ("yVelocity", &yv, Quantity::Speed),
            ("xAcceleration", &xa, Quantity::Acceleration),
            ("yAcceleration", &ya, Quantity::Acceleration),
            ("precedingXVelocity", &pv, Quantity::Speed),
        ],
    )?;
    // Rows are grouped by vehicle and ordered by frame in the real files; sort otherwise,
    // keeping each row's line number for errors.
    let sorted = (1..n).all(|i| (vid[i - 1], frame[i - 1]) <= (vid[i], frame[i]));
    let order: Vec<usize> = if sorted {
        (0..n).collect()
    } else {
        let mut o: Vec<usize> = (0..n).collect();
        o.sort_by_key(|&i| (vid[i], frame[i]));
        o
    };
    let line = |row: usize| csv.line(row);

    // Per-vehicle checks on the full-rate rows.
    let mut start = 0;
    let mut seen = 0usize;
    while start < n {
        let v = vid[order[start]];
        let mut end = start + 1;
        while end < n && vid[order[end]] == v {
            end += 1;
        }
        let Some(vehicle) = vehicles.get(&v) else {
            return Err(Error::input(
                path,
                Some(line(order[start])),
                Some("id"),
                format!("vehicle {v} is not in {}", meta_path.display()),
            ));
        };
        seen += 1;
        for k in start + 1..end {
            let (prev, cur) = (frame[order[k - 1]], frame[order[k]]);
            if cur == prev {
                return Err(Error::input(
                    path,
                    Some(line(order[k])),
                    Some("frame"),
                    format!("duplicate row for vehicle {v} at frame {cur}"),
                ));
            }
            if cur != prev + 1 {
                return Err(Error::input(
                    path,
                    Some(line(order[k])),
                    Some("frame"),
                    format!("vehicle {v} jumps from frame {prev} to {cur} (a gap)"),
                ));
            }
        }
        let (first, last, count) = (
            frame[order[start]],
            frame[order[end - 1]],
            (end - start) as i64,
        );
        if count != vehicle.num_frames
            || first != vehicle.initial_frame
            || last != vehicle.final_frame
        {
            return Err(Error::input(
                meta_path,
                Some(vehicle.line),
                Some("numFrames"),
                format!(
                    "vehicle {v}: {} frames {}..{} disagree with the {count} rows (frames {first}..{last}) in {}",
                    vehicle.num_frames,
                    vehicle.initial_frame,
                    vehicle.final_frame,
                    path.display()
                ),
            ));
        }
        start = end;
    }
    if seen != vehicles.len() {
        let mut missing: Vec<_> = vehicles.iter().filter(|(v, _)| !vid.contains(v)).collect();
        missing.sort_by_key(|(v, _)| **v);
        if let Some((v, vehicle)) = missing.first() {
            return Err(Error::input(
                meta_path,
                Some(vehicle.line),
                Some("numFrames"),
                format!("vehicle {v} has no rows in {}", path.display()),
            ));
        }
    }

    let lane = ints(df, "laneId", path)?;
    let neighbours: Vec<Vec<i64>> = NEIGHBOUR_COLUMNS
        .iter()
        .map(|c| ints(df, c, path))
        .collect::<Result<_>>()?;

    let keep: Vec<usize> = order
        .iter()
        .copied()
        .filter(|&r| (frame[r] - 1) % stride == 0)
        .collect();
    let mut rows = TrackRows::with_capacity(keep.len());
    let dt = 1.0 / meta.source_hz;
    for &r in &keep {
        let vehicle = &vehicles[&vid[r]];
        let (xc, yc) = (x[r] + w[r] / 2.0, y[r] + h[r] / 2.0);
        let (sx, sy) = if vehicle.direction == 2 {
            (1.0, -1.0)
        } else {
            (-1.0, 1.0)
        };
        let (vx, vy) = (sx * xv[r], sy * yv[r]);
        rows.dataset.push(Dataset::HighD);
        rows.recording.push(id.to_string());
        rows.agent_id.push(vid[r]);
        rows.is_ego.push(false);
        rows.frame.push(frame[r]);
        rows.t.push((frame[r] - 1) as f64 * dt);
        rows.road.push(vehicle.direction);
        rows.x.push(sx * xc);
        rows.y.push(sy * yc);
        rows.vx.push(vx);
        rows.vy.push(vy);
        rows.ax.push(sx * xa[r]);
        rows.ay.push(sy * ya[r]);
        rows.heading.push(if vx.hypot(vy) > 0.1 {
            vy.atan2(vx)
        } else {
            0.0
        });
        rows.length.push(w[r]);
        rows.width.push(h[r]);
        rows.class.push(vehicle.class);
        rows.lane_id.push(Some(lane[r] as i32));
        for (k, col) in neighbours.iter().enumerate() {
            rows.neighbours[k].push((col[r] != 0).then_some(col[r]));
        }
        rows.in_event.push(None);
        rows.length_is_default.push(false);
    }
    Ok(rows)
}
