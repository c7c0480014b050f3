//! The SHRP2-format generator: generator -> ingest round trip against the generator's ground
//! truth; pandas itself reads the generated stores (where Python with pandas + PyTables is
//! installed; skipped with a printed reason otherwise); the label mix.
mod shrp2_common;
use arrow::array::{Array, AsArray};
use arrow::datatypes::{Float64Type, Int64Type};
use rhp_ingest::shrp2::{DEFAULT_OBJECT_LENGTH_M, DEFAULT_OBJECT_WIDTH_M};
use rhp_ingest::synth::shrp2::{self as synth, SynthShrp2Options};
use shrp2_common::*;
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

fn generate(out: &Path, events: usize, seed: u64) -> String {
    synth::run(&SynthShrp2Options {
        out: out.to_path_buf(),
        events,
        seed,
        truth: true,
    })
    .unwrap()
}

/// `ground_truth/agents.csv` by (event, agent, frame) -> the numbers after the keys.
fn truth(out: &Path) -> BTreeMap<(String, i64, i64), Vec<f64>> {
    let text = std::fs::read_to_string(out.join("ground_truth/agents.csv")).unwrap();
    text.lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (
                (
                    f[0].to_string(),
                    f[1].parse().unwrap(),
                    f[2].parse().unwrap(),
                ),
                f[3..].iter().map(|x| x.parse().unwrap()).collect(),
            )
        })
        .collect()
}

/// Every tracks file of a store, merged.
fn all_tracks(store: &Path) -> BTreeMap<(String, i64, i64), Row> {
    let mut out = BTreeMap::new();
    for e in std::fs::read_dir(store.join("tracks/SHRP2")).unwrap() {
        let p = e.unwrap().path();
        if p.extension().is_some_and(|x| x == "parquet") {
            out.extend(read_tracks(&p));
        }
    }
    out
}

#[test]
fn round_trip_matches_the_ground_truth() {
    let raw = tempfile::tempdir().unwrap();
    let line = generate(raw.path(), 30, 3);
    assert!(line.contains("30 events"), "{line}");
    let store = tempfile::tempdir().unwrap();
    let s = ingest(raw.path(), store.path(), 10);
    assert!(s.failed.is_empty(), "{s:?}");
    let tracks = all_tracks(store.path());
    let truth = truth(raw.path());
    assert_eq!(
        tracks.len(),
        truth.len(),
        "one tracks row per generated sample at 10 Hz"
    );

    // Metadata: the target of each event and its size.
    let meta = std::fs::read_to_string(raw.path().join("metadata_birdseye.csv")).unwrap();
    let targets: HashMap<i64, i64> = meta
        .lines()
        .skip(1)
        .filter_map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            Some((f[4].parse().ok()?, 0))
        })
        .collect();
    let mut acc_err = (0.0, 0usize);
    for (key, t) in &truth {
        let r = &tracks[key];
        let (x, y, vx, vy, ax, ay, heading, length, width) =
            (t[0], t[1], t[2], t[3], t[4], t[5], t[6], t[7], t[8]);
        close(r.vx, vx, 1e-9, "vx");
        close(r.vy, vy, 1e-9, "vy");
        close(r.heading, heading, 1e-12, "heading");
        if key.1 == 0 {
            assert!(r.is_ego);
            close(r.x, x, 1e-9, "ego x");
            close(r.y, y, 1e-9, "ego y");
            close(r.ax, ax, 1e-9, "ego ax");
            close(r.ay, ay, 1e-9, "ego ay");
            assert_eq!(
                (r.length, r.width, r.length_is_default),
                (length, width, false)
            );
        } else {
            let measured = targets.contains_key(&key.1);
            assert_eq!(r.length_is_default, !measured, "{key:?}");
            let used = if measured {
                length
            } else {
                DEFAULT_OBJECT_LENGTH_M
            };
            assert_eq!(
                r.width,
                if measured {
                    width
                } else {
                    DEFAULT_OBJECT_WIDTH_M
                }
            );
            // The front bumper (truth centre + true half length) moved back by the used half length.
            let shift = 0.5 * (length - used);
            close(r.x, x + shift * heading.cos(), 1e-9, "object x");
            close(r.y, y + shift * heading.sin(), 1e-9, "object y");
            // Acceleration: central difference of the true velocities where both neighbours exist.
            let prev = truth.get(&(key.0.clone(), key.1, key.2 - 1));
            let next = truth.get(&(key.0.clone(), key.1, key.2 + 1));
            if let (Some(p), Some(n)) = (prev, next) {
                close(r.ax, (n[2] - p[2]) / 0.2, 1e-6, "object ax");
                close(r.ay, (n[3] - p[3]) / 0.2, 1e-6, "object ay");
                acc_err = (acc_err.0 + (r.ax - ax).abs(), acc_err.1 + 1);
            }
        }
    }
    assert!(acc_err.1 > 100);
    let mean = acc_err.0 / acc_err.1 as f64;
    assert!(
        mean < 0.3,
        "finite differences stay near the true acceleration: mean |error| {mean}"
    );

    // Events: label, window and impact as the simulator decided them.
    let text = std::fs::read_to_string(raw.path().join("ground_truth/events.csv")).unwrap();
    let mut events = HashMap::new();
    for e in std::fs::read_dir(store.path().join("tracks/SHRP2/events")).unwrap() {
        for b in read_events(&e.unwrap().path()) {
            let rec = b
                .column_by_name("recording")
                .unwrap()
                .as_string::<i32>()
                .clone();
            let cat = b
                .column_by_name("category")
                .unwrap()
                .as_string::<i32>()
                .clone();
            let start = b
                .column_by_name("event_start")
                .unwrap()
                .as_primitive::<Float64Type>()
                .clone();
            let end = b
                .column_by_name("event_end")
                .unwrap()
                .as_primitive::<Float64Type>()
                .clone();
            let impact = b
                .column_by_name("impact")
                .unwrap()
                .as_primitive::<Float64Type>()
                .clone();
            let n = b
                .column_by_name("num_samples")
                .unwrap()
                .as_primitive::<Int64Type>()
                .clone();
            for r in 0..b.num_rows() {
                let opt = |a: &arrow::array::Float64Array| (!a.is_null(r)).then(|| a.value(r));
                events.insert(
                    rec.value(r).to_string(),
                    (
                        cat.value(r).to_string(),
                        opt(&start),
                        opt(&end),
                        opt(&impact),
                        n.value(r),
                    ),
                );
            }
        }
    }
    assert_eq!(events.len(), 30);
    for l in text.lines().skip(1) {
        let f: Vec<&str> = l.split(',').collect();
        let (cat, start, end, impact, n) = &events[f[0]];
        assert_eq!(cat, f[2]);
        let frame = |s: &str| s.parse::<f64>().ok().map(|k| k / 10.0);
        assert_eq!(*impact, frame(f[5]), "impact of {}", f[0]);
        assert_eq!(
            start.map(|x| (x * 10.0).round()),
            frame(f[6]).map(|x| x * 10.0),
            "window start"
        );
        assert_eq!(
            end.map(|x| (x * 10.0).round()),
            frame(f[7]).map(|x| x * 10.0),
            "window end"
        );
        assert!((200..=300).contains(n));
    }
}

#[test]
fn five_hz_round_trip_keeps_every_other_sample() {
    let raw = tempfile::tempdir().unwrap();
    generate(raw.path(), 6, 11);
    let store = tempfile::tempdir().unwrap();
    ingest(raw.path(), store.path(), 5);
    let tracks = all_tracks(store.path());
    let truth = truth(raw.path());
    let even: Vec<_> = truth.keys().filter(|k| k.2 % 2 == 0).collect();
    assert_eq!(tracks.len(), even.len());
    for k in even {
        close(tracks[k].t, k.2 as f64 / 10.0, 1e-12, "t");
        close(tracks[k].vx, truth[k][2], 1e-9, "vx");
    }
}

#[test]
fn deterministic_for_a_seed_and_the_mix_is_like_the_release() {
    let a = synth::generate(60, 2);
    let b = synth::generate(60, 2);
    assert_eq!(a, b);
    // The files too, to the byte (HDF5 object times are off).
    let (d1, d2) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    generate(d1.path(), 8, 2);
    generate(d2.path(), 8, 2);
    let mut files = 0;
    for dir in ["Crash", "NearCrash", "SafeBaseline", "ground_truth", "."] {
        let Ok(entries) = std::fs::read_dir(d1.path().join(dir)) else {
            continue;
        };
        for e in entries {
            let p = e.unwrap().path();
            if p.is_file() {
                let rel = p.strip_prefix(d1.path()).unwrap();
                assert_eq!(
                    std::fs::read(&p).unwrap(),
                    std::fs::read(d2.path().join(rel)).unwrap(),
                    "{rel:?}"
                );
                files += 1;
            }
        }
    }
    assert!(files >= 7);
    let count = |c: &str| a.iter().filter(|e| e.category == c).count();
    let (safe, near, crash) = (count("SafeBaseline"), count("NearCrash"), count("Crash"));
    assert!(
        safe > near && near > crash && crash > 0,
        "{safe} safe, {near} near-crash, {crash} crash"
    );
    // Every scene kind occurs, objects are only ahead of the ego.
    for scene in synth::Scene::ALL {
        assert!(a.iter().any(|e| e.scene == scene), "{scene:?}");
    }
    for e in &a {
        for o in &e.objects {
            for s in &o.samples {
                let ego = &e.ego[s.frame as usize];
                let along = (s.x - ego.x) * ego.heading.cos() + (s.y - ego.y) * ego.heading.sin();
                assert!(along > 0.0);
            }
        }
    }
}

/// The generated stores read back with pandas: shapes, dtypes and column sums match ours.
#[test]
fn pandas_reads_the_generated_stores() {
    let ok = std::process::Command::new("python3")
        .args(["-c", "import pandas, tables"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !ok {
        println!(
            "SKIPPED pandas_reads_the_generated_stores: python3 with pandas and tables is not installed (pip install pandas tables)"
        );
        return;
    }
    let raw = tempfile::tempdir().unwrap();
    generate(raw.path(), 12, 4);
    let script = r#"
import sys, glob, os, pandas as pd
for p in sorted(glob.glob(os.path.join(sys.argv[1], '*', '*_birdseye*.h5'))):
    df = pd.read_hdf(p, 'data')
    parts = [os.path.relpath(p, sys.argv[1]), str(len(df))]
    for c in df.columns:
        parts.append(f"{c}:{df[c].dtype}:{float(df[c].astype('float64').sum())!r}")
    print('|'.join(parts))
"#;
    let out = std::process::Command::new("python3")
        .args(["-c", script, raw.path().to_str().unwrap()])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    let mut files = 0;
    for line in text.lines() {
        let parts: Vec<&str> = line.split('|').collect();
        let frame = rhp_ingest::shrp2::table::Frame::read(&raw.path().join(parts[0])).unwrap();
        assert_eq!(
            parts[1].parse::<usize>().unwrap(),
            frame.rows,
            "{}",
            parts[0]
        );
        assert_eq!(parts.len() - 2, frame.columns.len());
        for (p, c) in parts[2..].iter().zip(&frame.columns) {
            let f: Vec<&str> = p.split(':').collect();
            assert_eq!(f[0], c.name);
            assert_eq!(f[1], c.dtype, "{}", c.name);
            let ours: f64 = frame.f64s(&c.name).unwrap().iter().sum();
            let theirs: f64 = f[2].parse().unwrap();
            assert!(
                (ours - theirs).abs() <= 1e-9 * ours.abs().max(1.0),
                "{}: {ours} vs {theirs}",
                c.name
            );
        }
        files += 1;
    }
    assert!(files >= 4, "{text}");
}
