//! Streams the ego futures of the windows files of either layout (row group by row group, two
//! columns only; a keys file's futures assembled from its risk file) and
//! keeps a seeded uniform sample of at most `max` of them (reservoir sampling, Algorithm R), so
//! memory is bounded by the sample whatever the split's size.
use crate::{Error, Result};
use arrow::array::{Array, AsArray, FixedSizeListArray};
use arrow::datatypes::{DataType, Float32Type};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rhp_schemas::enums::Split;
use rhp_schemas::features::{FUTURE_STEPS, HORIZON_STEPS};
use rhp_windows::assemble::WindowsFile;
use std::path::{Path, PathBuf};

/// Values clustered per window: the 25 future positions (x0, y0, x1, y1, ...), m.
pub const POSITIONS: usize = FUTURE_STEPS * 2;
/// Values kept per window: [`POSITIONS`], then (vx, vy) at the 5 horizon ends, m/s.
pub const ROW: usize = POSITIONS + HORIZON_STEPS.len() * 2;

/// A uniform sample of windows.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// [`ROW`] values per sampled window, row-major.
    pub rows: Vec<f32>,
    /// Windows of the split that were streamed (the population).
    pub seen: u64,
}

impl Sample {
    /// Number of sampled windows.
    pub fn len(&self) -> usize {
        self.rows.len() / ROW
    }

    /// Whether the sample is empty.
    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }

    /// The clustered vectors: [`POSITIONS`] values per window, row-major.
    pub fn positions(&self) -> Vec<f32> {
        self.rows
            .chunks_exact(ROW)
            .flat_map(|r| r[..POSITIONS].iter().copied())
            .collect()
    }
}

/// Reservoir sampling (Algorithm R) of fixed-length rows with a seeded generator.
#[derive(Debug, Clone)]
pub struct Reservoir {
    capacity: usize,
    width: usize,
    rows: Vec<f32>,
    seen: u64,
    rng: ChaCha8Rng,
}

impl Reservoir {
    /// An empty reservoir of at most `capacity` rows of `width` values.
    pub fn new(capacity: usize, width: usize, seed: u64) -> Self {
        Reservoir {
            capacity,
            width,
            rows: Vec::new(),
            seen: 0,
            rng: ChaCha8Rng::seed_from_u64(crate::kmeans::splitmix(seed ^ 0x5A4D_504C_4521)),
        }
    }

    /// Offers one row: the i-th row offered (0-based) is kept with probability capacity / (i+1),
    /// replacing a uniformly chosen kept row.
    pub fn offer(&mut self, row: &[f32]) {
        debug_assert_eq!(row.len(), self.width);
        if self.rows.len() < self.capacity * self.width {
            self.rows.extend_from_slice(row);
        } else {
            let j = self.rng.random_range(0..=self.seen);
            if j < self.capacity as u64 {
                let j = j as usize;
                self.rows[j * self.width..(j + 1) * self.width].copy_from_slice(row);
            }
        }
        self.seen += 1;
    }

    /// Rows offered so far.
    pub fn seen(&self) -> u64 {
        self.seen
    }

    /// The kept rows, row-major, in reservoir order.
    pub fn into_rows(self) -> Vec<f32> {
        self.rows
    }
}

/// Streams `files` (in the given order) and samples at most `max` windows of `split`.
pub fn sample_windows(files: &[PathBuf], split: Split, max: usize, seed: u64) -> Result<Sample> {
    let mut reservoir = Reservoir::new(max, ROW, seed);
    let mut row = vec![0.0f32; ROW];
    for path in files {
        // A panic of the Parquet decoder on corrupt pages is an error naming the file.
        rhp_schemas::runtime::parquet_io::guard_decode(path, || {
            sample_file(path, split, &mut reservoir, &mut row)
        })?;
    }
    let seen = reservoir.seen();
    Ok(Sample {
        rows: reservoir.into_rows(),
        seen,
    })
}

/// Offers every window of `split` in `path` to `reservoir`; `row` is the scratch row.
fn sample_file(
    path: &Path,
    split: Split,
    reservoir: &mut Reservoir,
    row: &mut [f32],
) -> Result<()> {
    // Either layout: a keys file's futures are assembled from its risk file, for this split's
    // rows only.
    let reader = WindowsFile::open(path)?
        .read(&["split", "ego_future"], None, 8192, None)?
        .only_split(split.as_str());
    let mut file_row = 0u64;
    for batch in reader {
        let batch = batch?;
        let splits = arrow::compute::cast(
            batch
                .column_by_name("split")
                .ok_or_else(|| bad(path, file_row, "no `split` column in the batch"))?,
            &DataType::Utf8,
        )
        .map_err(|source| Error::arrow(path.display().to_string(), source))?;
        let splits = splits.as_string::<i32>();
        let fut: &FixedSizeListArray = batch
            .column_by_name("ego_future")
            .and_then(|c| c.as_fixed_size_list_opt())
            .ok_or_else(|| bad(path, file_row, "`ego_future` is not a fixed-size list"))?;
        let width = fut.value_length() as usize;
        if width != FUTURE_STEPS * 4 {
            return Err(bad(
                path,
                file_row,
                &format!(
                    "`ego_future` has {width} values, expected {}",
                    FUTURE_STEPS * 4
                ),
            ));
        }
        let values = fut
            .values()
            .as_primitive_opt::<Float32Type>()
            .ok_or_else(|| bad(path, file_row, "`ego_future` is not f32"))?
            .values();
        let base = fut.offset() * width;
        for r in 0..batch.num_rows() {
            let this_row = file_row + r as u64;
            if splits.is_null(r) || splits.value(r) != split.as_str() {
                continue;
            }
            let v = &values[base + r * width..base + (r + 1) * width];
            for s in 0..FUTURE_STEPS {
                row[2 * s] = v[4 * s];
                row[2 * s + 1] = v[4 * s + 1];
            }
            for (h, &step) in HORIZON_STEPS.iter().enumerate() {
                row[POSITIONS + 2 * h] = v[4 * (step - 1) + 2];
                row[POSITIONS + 2 * h + 1] = v[4 * (step - 1) + 3];
            }
            if let Some(bad_v) = row.iter().find(|x| !x.is_finite()) {
                return Err(bad(path, this_row, &format!("`ego_future` holds {bad_v}")));
            }
            reservoir.offer(row);
        }
        file_row += batch.num_rows() as u64;
    }
    Ok(())
}

fn bad(path: &Path, row: u64, message: &str) -> Error {
    Error::BadRow {
        path: path.to_path_buf(),
        row,
        message: message.to_string(),
    }
}

/// Writes `rows` of `width` f32 values as a NumPy `.npy` file (version 1.0, little-endian,
/// C order), atomically.
pub fn write_npy(path: &Path, rows: &[f32], width: usize) -> Result<()> {
    let n = rows.len() / width.max(1);
    let mut header =
        format!("{{'descr': '<f4', 'fortran_order': False, 'shape': ({n}, {width}), }}");
    // Magic (6) + version (2) + header length (2) + header, padded with spaces to a multiple of
    // 64 bytes and ended by a newline.
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut bytes = Vec::with_capacity(10 + header.len() + rows.len() * 4);
    bytes.extend_from_slice(b"\x93NUMPY\x01\x00");
    bytes.extend_from_slice(&(header.len() as u16).to_le_bytes());
    bytes.extend_from_slice(header.as_bytes());
    for v in rows {
        bytes.extend_from_slice(&v.to_le_bytes());
    }
    rhp_schemas::runtime::atomic::write_bytes_atomic(path, &bytes)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reservoir_keeps_everything_below_capacity_and_is_uniform() {
        let mut r = Reservoir::new(10, 1, 3);
        for i in 0..7 {
            r.offer(&[i as f32]);
        }
        assert_eq!(r.seen(), 7);
        assert_eq!(r.into_rows(), (0..7).map(|i| i as f32).collect::<Vec<_>>());
        // 100 of 1000, over 300 seeds: each item is kept with probability 0.1, so its count is
        // Binomial(300, 0.1) (mean 30, sd 5.2); every item within 30 +- 25 and the extremes
        // of the first and last items' means close to 30.
        let mut hits = vec![0u32; 1000];
        for seed in 0..300 {
            let mut r = Reservoir::new(100, 1, seed);
            for i in 0..1000 {
                r.offer(&[i as f32]);
            }
            let rows = r.into_rows();
            assert_eq!(rows.len(), 100);
            for v in rows {
                hits[v as usize] += 1;
            }
        }
        assert!(hits.iter().all(|&h| (5..=55).contains(&h)), "{hits:?}");
        let first: f64 = hits[..100].iter().map(|&h| h as f64).sum::<f64>() / 100.0;
        let last: f64 = hits[900..].iter().map(|&h| h as f64).sum::<f64>() / 100.0;
        assert!(
            (first - 30.0).abs() < 3.0 && (last - 30.0).abs() < 3.0,
            "{first} {last}"
        );
    }

    #[test]
    fn same_seed_same_sample() {
        let run = |seed| {
            let mut r = Reservoir::new(5, 2, seed);
            for i in 0..100 {
                r.offer(&[i as f32, -(i as f32)]);
            }
            r.into_rows()
        };
        assert_eq!(run(1), run(1));
        assert_ne!(run(1), run(2));
    }

    #[test]
    fn npy_header_is_aligned() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.npy");
        write_npy(&p, &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0], 3).unwrap();
        let b = std::fs::read(&p).unwrap();
        let hlen = u16::from_le_bytes([b[8], b[9]]) as usize;
        assert_eq!((10 + hlen) % 64, 0);
        let header = std::str::from_utf8(&b[10..10 + hlen]).unwrap();
        assert!(header.contains("'shape': (2, 3)"), "{header}");
        assert_eq!(&b[10 + hlen..10 + hlen + 4], &1.0f32.to_le_bytes());
        assert_eq!(b.len(), 10 + hlen + 24);
    }
}
