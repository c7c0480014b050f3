//! The SHRP2 reader (`Frame::read`, `read_metadata`, `convert`) in one of
//! the table formats: the Crash tables as pandas fixed-format `.h5` stores, `.csv` exports or
//! `.parquet` exports, and the metadata CSV (the unit the stage runs, without its writes). One file is mutated per case: its bytes or
//! structure (HDF5 superblocks and object headers, Parquet footers, CSV fields, rows, headers
//! and blank lines), or (one table case in five for `.h5`, half the Parquet cases) a valid file
//! holding hostile values. A case is accepted only with finite outputs.
use super::{put, read, tracks_non_finite};
use crate::mutate::{
    hostile_f64, hostile_i64, mutate_csv, mutate_h5_bytes, mutate_parquet, parquet_bytes,
    read_parquet,
};
use crate::{Outcome, Target, Verdict};
use arrow::array::RecordBatch;
use parquet::file::metadata::KeyValue;
use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use rhp_ingest::shrp2::h5::{Data, write_frame};
use rhp_ingest::shrp2::table::{Format, Frame, Values};
use rhp_ingest::shrp2::{convert, read_metadata};
use std::path::{Path, PathBuf};

/// The two Crash tables.
pub const TABLES: [&str; 2] = ["Ego_birdseye", "Surrounding_birdseye"];

/// The extension of a table format.
fn ext(format: Format) -> &'static str {
    Format::ALL
        .iter()
        .find(|(f, _)| *f == format)
        .map_or("", |(_, e)| e)
}

/// The SHRP2 target of one format.
pub struct Shrp2Target {
    format: Format,
    metadata: Vec<u8>,
    /// Per table: its bytes in this format.
    tables: Vec<Vec<u8>>,
    /// Per table: the table as read (for hostile values in valid `.h5` files).
    frames: Vec<Frame>,
    /// Per table: the Parquet export as a batch and its metadata.
    parsed: Vec<(RecordBatch, Option<Vec<KeyValue>>)>,
}

impl Shrp2Target {
    /// Reads the fixtures (`release/metadata_birdseye.csv`, `release/Crash/*.h5`,
    /// `Crash_csv/*.csv`) and makes the Parquet exports.
    pub fn new(fixtures: &Path, _setup: &Path, format: Format) -> Result<Self, String> {
        let metadata = read(&fixtures.join("release/metadata_birdseye.csv"))?;
        let mut frames = Vec::new();
        let mut tables = Vec::new();
        let mut parsed = Vec::new();
        for t in TABLES {
            let h5 = fixtures.join(format!("release/Crash/{t}.h5"));
            let frame = Frame::read(&h5).map_err(|e| e.to_string())?;
            let batch = frame.to_batch().map_err(|e| e.to_string())?;
            let pq = parquet_bytes(&batch, None, 1 << 20)?;
            tables.push(match format {
                Format::H5 => read(&h5)?,
                Format::Csv => read(&fixtures.join(format!("Crash_csv/{t}.csv")))?,
                Format::Parquet => pq.clone(),
            });
            parsed.push(read_parquet(&pq)?);
            frames.push(frame);
        }
        Ok(Shrp2Target {
            format,
            metadata,
            tables,
            frames,
            parsed,
        })
    }
}

/// Writes `frame` at `path` as a pandas fixed-format store with a hostile value at a random row
/// of a random column ([`hostile_f64`], [`hostile_i64`]); returns which.
fn hostile_h5(rng: &mut ChaCha8Rng, frame: &Frame, path: &Path) -> String {
    let mut cols: Vec<(String, Values)> = frame
        .columns
        .iter()
        .map(|c| (c.name.clone(), c.values.clone()))
        .collect();
    let k = rng.random_range(0..cols.len());
    let row = rng.random_range(0..frame.rows.max(1));
    let what = match &mut cols[k].1 {
        Values::F64(v) if row < v.len() => {
            v[row] = hostile_f64(rng);
            format!("{}", v[row])
        }
        Values::I64(v) if row < v.len() => {
            v[row] = hostile_i64(rng);
            format!("{}", v[row])
        }
        _ => "unchanged".into(),
    };
    let data: Vec<Data<'_>> = cols
        .iter()
        .filter_map(|(n, v)| match v {
            Values::F64(x) => Some(Data::F64(n, x)),
            Values::I64(x) => Some(Data::I64(n, x)),
            _ => None,
        })
        .collect();
    write_frame(path, &data).unwrap_or_else(|e| panic!("fuzz scratch: {e}"));
    format!("`{}` row {row} = {what}", cols[k].0)
}

/// The SHRP2 unit as the stage runs it, without the writes: both tables and the metadata
/// read, converted at 5 Hz and turned into `tracks` and
/// `events` batches; the outputs must be finite.
fn ingest(ego: &Path, sur: &Path, meta: &Path) -> Result<Result<(), String>, String> {
    let err = |e: rhp_ingest::Error| e.to_string();
    let metadata = read_metadata(meta).map_err(err)?;
    let ego_frame = Frame::read(ego).map_err(err)?;
    let sur_frame = Frame::read(sur).map_err(err)?;
    let stride = rhp_ingest::shrp2::stride(5).map_err(err)?;
    let c = convert(
        &ego_frame,
        &sur_frame,
        &metadata,
        "Crash",
        stride,
        "Crash/Ego_birdseye",
    )
    .map_err(err)?;
    c.events.to_batch().map_err(err)?;
    let t = &c.tracks;
    if let Some(m) = tracks_non_finite(t) {
        return Ok(Err(m));
    }
    t.to_batch().map_err(|e| e.to_string())?;
    Ok(Ok(()))
}

impl Target for Shrp2Target {
    fn name(&self) -> &'static str {
        match self.format {
            Format::H5 => "shrp2-h5",
            Format::Csv => "shrp2-csv",
            Format::Parquet => "shrp2-parquet",
        }
    }

    fn case(&self, rng: &mut ChaCha8Rng, dir: &Path) -> Outcome {
        let raw = dir.join("raw");
        let meta_path = raw.join("metadata_birdseye.csv");
        let table_path =
            |t: usize| -> PathBuf { raw.join(format!("Crash/{}.{}", TABLES[t], ext(self.format))) };
        // Which file: the ego table, the surrounding table, or (one case in six) the metadata.
        let target = match rng.random_range(0..6) {
            0 => None,
            k => Some(k % 2),
        };
        let mut what = String::from("metadata_birdseye.csv mutated");
        if target.is_none() {
            put(&meta_path, &mutate_csv(rng, &self.metadata));
        } else {
            put(&meta_path, &self.metadata);
        }
        for (t, table) in TABLES.iter().enumerate() {
            let path = table_path(t);
            if target != Some(t) {
                put(&path, &self.tables[t]);
                continue;
            }
            what = format!("{table} mutated");
            match self.format {
                Format::H5 if rng.random_range(0..5) == 0 => {
                    put(&path, b"");
                    what = hostile_h5(rng, &self.frames[t], &path);
                }
                Format::H5 => put(&path, &mutate_h5_bytes(rng, &self.tables[t])),
                Format::Csv => put(&path, &mutate_csv(rng, &self.tables[t])),
                Format::Parquet => {
                    let (bytes, w) = mutate_parquet(rng, &self.tables[t], &self.parsed[t]);
                    what = format!("{table}: {w}");
                    put(&path, &bytes);
                }
            }
        }
        let inputs = vec![meta_path.clone(), table_path(0), table_path(1)];
        let verdict = match ingest(&table_path(0), &table_path(1), &meta_path) {
            Err(message) => Verdict::Rejected(message),
            Ok(Err(invalid)) => Verdict::Invalid(invalid),
            Ok(Ok(())) => Verdict::Accepted,
        };
        Outcome {
            what,
            inputs,
            verdict,
        }
    }
}
