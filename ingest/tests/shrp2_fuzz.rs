//! Hostile input for the SHRP2 reader, in each of its formats: seeded corruptions of the Crash
//! tables as pandas fixed-format `.h5` stores, `.csv` exports and `.parquet` exports, and of the
//! metadata CSV (truncations, random bytes, huge numbers, NaN and inf, wrong delimiters, UTF-16,
//! a header only, swapped lines, inserted bytes, and for the binary formats valid files holding
//! hostile values). The whole ingest (`rhp-ingest shrp2`) runs on each: it must never panic;
//! it either fails with an error naming the corrupted file and writes nothing, or succeeds
//! (the corruption was harmless, e.g. a changed digit) with finite values.
mod fuzz_common;
mod shrp2_common;
use fuzz_common::corrupt;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rhp_ingest::shrp2::h5::{Data, write_frame};
use rhp_ingest::shrp2::table::{Frame, Values};
use shrp2_common::*;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::Path;

const TABLES: [&str; 2] = ["Ego_birdseye", "Surrounding_birdseye"];
const FORMATS: [&str; 3] = ["h5", "csv", "parquet"];

/// The pristine bytes of the metadata and of both Crash tables in every format.
struct Pristine {
    metadata: Vec<u8>,
    /// [format][table] bytes.
    tables: Vec<Vec<Vec<u8>>>,
    /// The tables as read (for hostile values written as valid files).
    frames: Vec<Frame>,
}

fn pristine(dir: &Path) -> Pristine {
    let metadata = std::fs::read(fixtures().join("release/metadata_birdseye.csv")).unwrap();
    let frames: Vec<Frame> = TABLES
        .iter()
        .map(|t| Frame::read(&fixtures().join(format!("release/Crash/{t}.h5"))).unwrap())
        .collect();
    let mut tables = Vec::new();
    for format in FORMATS {
        let mut per = Vec::new();
        for (t, frame) in TABLES.iter().zip(&frames) {
            let bytes = match format {
                "h5" => std::fs::read(fixtures().join(format!("release/Crash/{t}.h5"))).unwrap(),
                "csv" => std::fs::read(fixtures().join(format!("Crash_csv/{t}.csv"))).unwrap(),
                _ => {
                    let p = dir.join(format!("{t}.parquet"));
                    write_parquet_export(frame, &p);
                    std::fs::read(&p).unwrap()
                }
            };
            per.push(bytes);
        }
        tables.push(per);
    }
    Pristine {
        metadata,
        tables,
        frames,
    }
}

/// A binary-minded corruption: the generic ones plus zeroed or flipped blocks, the file's
/// magic alone, an empty file and garbage appended.
fn corrupt_binary(rng: &mut ChaCha8Rng, bytes: &[u8]) -> Vec<u8> {
    let mut b = bytes.to_vec();
    match rng.random_range(0..12) {
        0 => {
            let at = rng.random_range(0..b.len());
            let len = rng.random_range(1..256).min(b.len() - at);
            b[at..at + len].fill(0);
        }
        1 => {
            let at = rng.random_range(0..b.len());
            b[at] ^= 1 << rng.random_range(0..8);
        }
        2 => b.truncate(if b.starts_with(b"PAR1") { 4 } else { 8 }),
        3 => b.clear(),
        4 => b.extend((0..rng.random_range(1..512)).map(|_| rng.random::<u8>())),
        _ => b = corrupt(rng, &b),
    }
    b
}

/// A table holding a hostile value at a random row of a random column: NaN, inf, -inf,
/// 1e308, f64::MAX in a float column; i64::MAX, i64::MIN, -1 in an integer one.
fn hostile_values(rng: &mut ChaCha8Rng, frame: &Frame) -> (Vec<(String, Values)>, String) {
    let mut cols: Vec<(String, Values)> = frame
        .columns
        .iter()
        .map(|c| (c.name.clone(), c.values.clone()))
        .collect();
    let k = rng.random_range(0..cols.len());
    let row = rng.random_range(0..frame.rows);
    let what = match &mut cols[k].1 {
        Values::F64(v) => {
            let x = [
                f64::NAN,
                f64::INFINITY,
                f64::NEG_INFINITY,
                1e308,
                f64::MAX,
                -1e300,
            ][rng.random_range(0..6)];
            v[row] = x;
            format!("{x}")
        }
        Values::I64(v) => {
            let x = [i64::MAX, i64::MIN, -1, 1 << 62][rng.random_range(0..4)];
            v[row] = x;
            format!("{x}")
        }
        other => panic!("unexpected fixture column {other:?}"),
    };
    let what = format!("`{}` row {row} = {what}", cols[k].0);
    (cols, what)
}

fn write_values(format: &str, cols: &[(String, Values)], path: &Path) {
    match format {
        "h5" => {
            let data: Vec<Data<'_>> = cols
                .iter()
                .map(|(n, v)| match v {
                    Values::F64(x) => Data::F64(n, x),
                    Values::I64(x) => Data::I64(n, x),
                    other => panic!("{other:?}"),
                })
                .collect();
            write_frame(path, &data).unwrap();
        }
        "csv" => {
            let rows = cols[0].1.len();
            let mut text = cols
                .iter()
                .map(|(n, _)| n.as_str())
                .collect::<Vec<_>>()
                .join(",");
            text.push('\n');
            for r in 0..rows {
                let fields: Vec<String> = cols
                    .iter()
                    .map(|(_, v)| match v {
                        Values::F64(x) => format!("{}", x[r]),
                        Values::I64(x) => format!("{}", x[r]),
                        other => panic!("{other:?}"),
                    })
                    .collect();
                text.push_str(&fields.join(","));
                text.push('\n');
            }
            std::fs::write(path, text).unwrap();
        }
        _ => {
            let columns = cols
                .iter()
                .map(|(n, v)| rhp_ingest::shrp2::table::Column {
                    name: n.clone(),
                    dtype: String::new(),
                    values: v.clone(),
                    first_null: None,
                })
                .collect();
            let frame = Frame {
                file: path.to_path_buf(),
                format: rhp_ingest::shrp2::table::Format::Parquet,
                columns,
                rows: cols[0].1.len(),
            };
            write_parquet_export(&frame, path);
        }
    }
}

/// Every float of every `tracks` file written under `store` is finite.
fn outputs_finite(store: &Path) -> Result<(), String> {
    let path = store.join("tracks/SHRP2/Crash.parquet");
    let batches =
        rhp_schemas::parquet_io::read_checked(&path, &rhp_schemas::tracks::tracks()).unwrap();
    for b in &batches {
        for (field, col) in b.schema().fields().iter().zip(b.columns()) {
            if let Some(a) = col.as_any().downcast_ref::<arrow::array::Float64Array>()
                && let Some(x) = a.iter().flatten().find(|x| !x.is_finite())
            {
                return Err(format!("column `{}` holds {x}", field.name()));
            }
        }
    }
    Ok(())
}

#[test]
fn corrupted_shrp2_inputs_give_errors_naming_the_file_never_panics() {
    let dir = tempfile::tempdir().unwrap();
    let p = pristine(dir.path());
    let raw = dir.path().join("raw");
    let mut rng = ChaCha8Rng::seed_from_u64(2026);
    let per_format = 110;
    let (mut cases, mut errors, mut harmless) = (0, 0, 0);
    let mut by_format = [0usize; 3];
    for case in 0..per_format * FORMATS.len() {
        let f = case % FORMATS.len();
        let format = FORMATS[f];
        // Which file: the ego table, the surrounding table, or (one case in six) the metadata.
        let target = match rng.random_range(0..6) {
            0 => None,
            k => Some(k % 2),
        };
        // One case in five writes a valid file holding a hostile value.
        let hostile = target.is_some() && rng.random_range(0..5) == 0;
        let _ = std::fs::remove_dir_all(&raw);
        std::fs::create_dir_all(raw.join("Crash")).unwrap();
        let meta_path = raw.join("metadata_birdseye.csv");
        let table_path = |t: usize| raw.join(format!("Crash/{}.{format}", TABLES[t]));
        let mut what = String::from("corrupted bytes");
        std::fs::write(
            &meta_path,
            if target.is_none() {
                corrupt(&mut rng, &p.metadata)
            } else {
                p.metadata.clone()
            },
        )
        .unwrap();
        for t in 0..TABLES.len() {
            if target == Some(t) && hostile {
                let (cols, w) = hostile_values(&mut rng, &p.frames[t]);
                what = w;
                write_values(format, &cols, &table_path(t));
            } else if target == Some(t) {
                let bytes = if format == "csv" {
                    corrupt(&mut rng, &p.tables[f][t])
                } else {
                    corrupt_binary(&mut rng, &p.tables[f][t])
                };
                std::fs::write(table_path(t), bytes).unwrap();
            } else {
                std::fs::write(table_path(t), &p.tables[f][t]).unwrap();
            }
        }
        let victim = match target {
            None => meta_path.clone(),
            Some(t) => table_path(t),
        };
        let store = dir.path().join(format!("store-{case}"));
        let result = catch_unwind(AssertUnwindSafe(|| {
            rhp_ingest::shrp2::run(&args(&raw, &store, 5))
        }));
        let result = result.unwrap_or_else(|_| {
            panic!(
                "case {case}: the SHRP2 ingest panicked on {} ({what})",
                victim.display()
            )
        });
        let failure = match result {
            Err(e) => Some(e.to_string()),
            Ok(s) if !s.failed.is_empty() => Some(s.failed[0].error.clone()),
            Ok(s) => {
                assert_eq!(s.done, 1, "case {case}: {s:?}");
                None
            }
        };
        cases += 1;
        by_format[f] += 1;
        match failure {
            Some(message) => {
                errors += 1;
                // The error names the file it concerns: the corrupted one, or for a
                // metadata / table disagreement the table that disagrees with it.
                let named = [&victim, &meta_path, &table_path(0), &table_path(1)]
                    .iter()
                    .any(|p| message.contains(&p.display().to_string()));
                assert!(
                    named,
                    "case {case} ({format}, {}: {what}): error names no input file: {message}",
                    victim.display()
                );
                assert!(
                    !store.join("tracks/SHRP2/Crash.parquet").exists()
                        && !store.join("tracks/SHRP2/events/Crash.parquet").exists(),
                    "case {case}: a failed unit left outputs"
                );
            }
            None => {
                harmless += 1;
                if let Err(e) = outputs_finite(&store) {
                    panic!(
                        "case {case} ({format}, {}: {what}) was accepted but the output {e}",
                        victim.display()
                    );
                }
            }
        }
        let _ = std::fs::remove_dir_all(&store);
    }
    eprintln!(
        "SHRP2 fuzz: {cases} cases (h5 {}, csv {}, parquet {}): {errors} rejected with an error \
         naming the file, {harmless} harmless (ingested, finite values)",
        by_format[0], by_format[1], by_format[2]
    );
    assert_eq!(cases, 330);
    // Most corruptions must be caught (a few, like a changed digit, are valid data).
    assert!(
        errors > cases / 2,
        "only {errors} of {cases} corruptions were rejected"
    );
}
