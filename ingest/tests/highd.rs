//! highD ingest end to end: the literal lines of FORMATS.md, a generator round trip against the
//! simulator's own state, every bad input, and the incremental behaviours.
use arrow::array::{Array, AsArray};
use arrow::datatypes::{Float64Type, Int32Type, Int64Type};
use rhp_ingest::highd::{self, HighdOptions};
use rhp_ingest::options::IngestOptions;
use rhp_ingest::synth::highd::{SynthHighdOptions, generate};
use rhp_schemas::runtime::parquet_io::read_checked;
use rhp_schemas::tracks::tracks;
use std::collections::HashMap;
use std::fs;
use std::path::{Path, PathBuf};

fn synth(out: &Path, recordings: u32, first: u32, minutes: f64, seed: u64) {
    generate(&SynthHighdOptions {
        out: out.to_path_buf(),
        recordings,
        minutes,
        seed,
        first_recording: first,
        truth: true,
        threads: None,
    })
    .unwrap();
}

fn args(raw: &Path, store: &Path, hz: u32) -> HighdOptions {
    HighdOptions {
        raw: raw.to_path_buf(),
        recordings: None,
        stage: IngestOptions {
            hz,
            keep_going: true,
            ..IngestOptions::new(store.to_path_buf())
        },
    }
}

/// Rows of a tracks file keyed by (agent, frame): x, y, vx, vy, lane and the 8 neighbours.
type Rows = HashMap<(i64, i64), ([f64; 4], i32, [i64; 8])>;

fn read_tracks(path: &Path) -> Rows {
    let mut rows = HashMap::new();
    for b in read_checked(path, &tracks()).unwrap() {
        let f = |name: &str| {
            b.column_by_name(name)
                .unwrap()
                .as_primitive::<Float64Type>()
                .clone()
        };
        let i = |name: &str| {
            b.column_by_name(name)
                .unwrap()
                .as_primitive::<Int64Type>()
                .clone()
        };
        let (id, frame) = (i("agent_id"), i("frame"));
        let (x, y, vx, vy) = (f("x"), f("y"), f("vx"), f("vy"));
        let lane = b
            .column_by_name("lane_id")
            .unwrap()
            .as_primitive::<Int32Type>()
            .clone();
        let neighbours: Vec<_> = rhp_schemas::tracks::NEIGHBOUR_ID_COLUMNS
            .iter()
            .map(|c| i(c))
            .collect();
        for r in 0..b.num_rows() {
            let n: Vec<i64> = neighbours
                .iter()
                .map(|c| if c.is_null(r) { 0 } else { c.value(r) })
                .collect();
            rows.insert(
                (id.value(r), frame.value(r)),
                (
                    [x.value(r), y.value(r), vx.value(r), vy.value(r)],
                    lane.value(r),
                    n.try_into().unwrap(),
                ),
            );
        }
    }
    rows
}

#[test]
fn generator_round_trip_matches_the_simulator_state() {
    let dir = tempfile::tempdir().unwrap();
    let (raw, store) = (dir.path().join("raw"), dir.path().join("store"));
    synth(&raw, 2, 1, 0.5, 11);
    let summary = highd::run(&args(&raw, &store, 5)).unwrap();
    assert_eq!((summary.done, summary.failed.len()), (2, 0), "{summary:?}");
    for id in ["01", "02"] {
        let rows = read_tracks(&store.join(format!("tracks/highD/{id}.parquet")));
        let truth = fs::read_to_string(raw.join(format!("{id}_truth.csv"))).unwrap();
        let mut expected = 0;
        for line in truth.lines().skip(1) {
            let v: Vec<f64> = line.split(',').map(|f| f.parse().unwrap()).collect();
            let (frame, agent) = (v[0] as i64, v[1] as i64);
            if (frame - 1) % 5 != 0 {
                assert!(
                    !rows.contains_key(&(agent, frame)),
                    "frame {frame} should be decimated away"
                );
                continue;
            }
            expected += 1;
            let (state, lane, neighbours) = rows
                .get(&(agent, frame))
                .unwrap_or_else(|| panic!("missing {agent} at {frame}"));
            // Two decimals on the box corner and on the size: at most 0.005 + 0.0025 m off.
            for (k, tol) in [(0, 0.0076), (1, 0.0076), (2, 0.0051), (3, 0.0051)] {
                assert!(
                    (state[k] - v[2 + k]).abs() <= tol,
                    "{id} agent {agent} frame {frame} field {k}: {} vs {}",
                    state[k],
                    v[2 + k]
                );
            }
            assert_eq!(*lane as f64, v[8]);
            let want: Vec<i64> = v[9..17].iter().map(|n| *n as i64).collect();
            assert_eq!(
                neighbours.to_vec(),
                want,
                "{id} agent {agent} frame {frame}"
            );
        }
        assert_eq!(rows.len(), expected);
        assert!(expected > 100);
    }
}

const RECORDING_META_01: &str = "id,frameRate,locationId,speedLimit,month,weekDay,startTime,duration,totalDrivenDistance,totalDrivenTime,numVehicles,numCars,numTrucks,upperLaneMarkings,lowerLaneMarkings\n1,25,2,-1.00,09.2017,Tue,08:38,9.015600e+02,418549.19,13908.12,1047,863,184,8.51;12.59;16.43,21.00;24.96;28.80\n";
const TRACKS_META_01: &str = "id,width,height,initialFrame,finalFrame,numFrames,class,drivingDirection,traveledDistance,minXVelocity,maxXVelocity,meanXVelocity,minDHW,minTHW,minTTC,numLaneChanges\n1,4.85,2.12,1,33,33,Car,2,52.25,40.85,41.30,41.07,-1.00,-1.00,-1.00,0\n2,4.24,1.92,1,130,130,Car,1,167.44,32.04,32.90,32.48,112.62,3.51,-1.00,0\n6,11.82,2.50,1,185,185,Truck,2,171.48,23.25,23.40,23.33,-1.00,-1.00,-1.00,0\n";
const TRACKS_HEADER: &str = "frame,id,x,y,width,height,xVelocity,yVelocity,xAcceleration,yAcceleration,frontSightDistance,backSightDistance,dhw,thw,ttc,precedingXVelocity,precedingId,followingId,leftPrecedingId,leftAlongsideId,leftFollowingId,rightPrecedingId,rightAlongsideId,rightFollowingId,laneId";

#[test]
fn literal_lines_of_the_real_files_parse() {
    let dir = tempfile::tempdir().unwrap();
    assert_eq!(rhp_ingest::highd::format::TRACKS.header(), TRACKS_HEADER);
    // The real recordingMeta row of recording 01.
    let rec = dir.path().join("01_recordingMeta.csv");
    fs::write(&rec, RECORDING_META_01).unwrap();
    let (meta, stride) =
        highd::read_recording_meta(&rec, "01", 5, &rhp_ingest::bounds::Bounds::DEFAULT).unwrap();
    assert_eq!(stride, 5);
    assert_eq!(
        (meta.source_hz, meta.location_id, meta.speed_limit),
        (25.0, 2, None)
    );
    assert_eq!(
        (
            meta.month,
            meta.year,
            meta.weekday.as_str(),
            meta.start_time.as_str()
        ),
        (9, 2017, "Tue", "08:38")
    );
    assert_eq!(meta.duration, 901.56);
    assert_eq!(
        (meta.num_vehicles, meta.num_cars, meta.num_trucks),
        (1047, 863, 184)
    );
    // Direction 1 keeps image y, listed from the driver's left; direction 2 negates it.
    assert_eq!(meta.markings_road1_y, vec![16.43, 12.59, 8.51]);
    assert_eq!(meta.markings_road2_y, vec![-21.0, -24.96, -28.8]);

    // A recording made of the real tracksMeta rows and the real first tracks row (the other
    // rows continue it, within the recorded 420 m section), with the recording totals set to
    // these three vehicles.
    let raw = dir.path().join("raw");
    fs::create_dir_all(&raw).unwrap();
    let rec_row = RECORDING_META_01.replace(",1047,863,184,", ",3,2,1,");
    fs::write(raw.join("01_recordingMeta.csv"), rec_row).unwrap();
    fs::write(raw.join("01_tracksMeta.csv"), TRACKS_META_01).unwrap();
    let mut csv = format!("{TRACKS_HEADER}\n");
    for (id, frames, w, h) in [
        (1, 33, 4.85, 2.12),
        (2, 130, 4.24, 1.92),
        (6, 185, 11.82, 2.50),
    ] {
        for frame in 1..=frames {
            if id == 1 && frame == 1 {
                csv.push_str("1,1,362.26,21.68,4.85,2.12,40.85,0.00,0.30,0.00,50.00,300.00,0.00,0.00,0.00,0.00,0,0,0,0,0,0,0,0,5\n");
            } else {
                let x0 = if id == 1 { 362.26 } else { 20.0 };
                let x = x0 + 1.64 * f64::from(frame - 1);
                csv.push_str(&format!("{frame},{id},{x:.2},21.68,{w:.2},{h:.2},40.85,0.00,0.30,0.00,50.00,300.00,0.00,0.00,0.00,0.00,0,0,0,0,0,0,0,0,5\n"));
            }
        }
    }
    fs::write(raw.join("01_tracks.csv"), csv).unwrap();
    let recording = highd::read_recording(&raw, "01", 5).unwrap();
    let t = &recording.tracks;
    assert_eq!(t.len(), 7 + 26 + 37);
    let first = (0..t.len())
        .find(|&i| t.agent_id[i] == 1 && t.frame[i] == 1)
        .unwrap();
    // Centre of the box, direction 2: x kept, y negated.
    assert!((t.x[first] - (362.26 + 4.85 / 2.0)).abs() < 1e-9);
    assert!((t.y[first] + (21.68 + 2.12 / 2.0)).abs() < 1e-9);
    assert_eq!((t.vx[first], t.vy[first], t.ax[first]), (40.85, 0.0, 0.30));
    assert_eq!(
        (t.length[first], t.width[first], t.road[first]),
        (4.85, 2.12, 2)
    );
    let truck = (0..t.len()).find(|&i| t.agent_id[i] == 2).unwrap();
    // Direction 1: x negated, y kept.
    assert!(t.x[truck] < 0.0 && t.y[truck] > 0.0 && t.vx[truck] < 0.0);
}

/// A fresh copy of two small generated recordings, with `edit` applied to recording 01.
fn corrupted(edit: impl FnOnce(&Path)) -> (tempfile::TempDir, PathBuf, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let raw = dir.path().join("raw");
    synth(&raw, 2, 1, 0.2, 5);
    edit(&raw);
    let store = dir.path().join("store");
    (dir, raw, store)
}

fn edit_file(path: &Path, f: impl FnOnce(String) -> String) {
    let text = fs::read_to_string(path).unwrap();
    fs::write(path, f(text)).unwrap();
}

fn replace_line(path: &Path, line_no: usize, f: impl FnOnce(&str) -> String) {
    edit_file(path, |text| {
        let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
        lines[line_no - 1] = f(&lines[line_no - 1]);
        lines.join("\n") + "\n"
    });
}

fn set_field(line: &str, index: usize, value: &str) -> String {
    let mut fields: Vec<&str> = line.split(',').collect();
    fields[index] = value;
    fields.join(",")
}

/// Runs with --keep-going and checks: recording 01 fails with a message containing each of
/// `expect`, writes nothing, and recording 02 is done.
fn assert_fails(raw: &Path, store: &Path, expect: &[&str]) {
    let summary = highd::run(&args(raw, store, 5)).unwrap();
    assert_eq!(summary.done, 1, "{summary:?}");
    assert_eq!(summary.failed.len(), 1, "{summary:?}");
    assert_eq!(summary.exit_code(), 2);
    let failure = &summary.failed[0];
    assert_eq!(failure.unit, "highD/01");
    for e in expect {
        assert!(failure.error.contains(e), "`{}` lacks `{e}`", failure.error);
    }
    assert!(!store.join("tracks/highD/01.parquet").exists());
    assert!(!store.join("tracks/highD/recordings/01.parquet").exists());
    assert!(store.join("tracks/highD/02.parquet").exists());
}

#[test]
fn missing_file() {
    let (_d, raw, store) = corrupted(|raw| fs::remove_file(raw.join("01_tracksMeta.csv")).unwrap());
    assert_fails(&raw, &store, &["01_tracksMeta.csv", "file is missing"]);
}

#[test]
fn wrong_and_reordered_headers() {
    let (_d, raw, store) = corrupted(|raw| {
        replace_line(&raw.join("01_tracks.csv"), 1, |l| {
            l.replace("xVelocity", "xVel")
        })
    });
    assert_fails(
        &raw,
        &store,
        &["01_tracks.csv:1", "column `xVelocity`", "`xVel`"],
    );
    let (_d, raw, store) =
        corrupted(|raw| replace_line(&raw.join("01_tracks.csv"), 1, |l| l.replace("x,y,", "y,x,")));
    assert_fails(&raw, &store, &["01_tracks.csv:1", "column `x`", "is `y`"]);
}

#[test]
fn non_numeric_field_names_line_and_column() {
    let (_d, raw, store) =
        corrupted(|raw| replace_line(&raw.join("01_tracks.csv"), 40, |l| set_field(l, 6, "fast")));
    assert_fails(
        &raw,
        &store,
        &[
            "01_tracks.csv:40",
            "column `xVelocity`",
            "`fast` is not a finite number",
        ],
    );
    let (_d, raw, store) =
        corrupted(|raw| replace_line(&raw.join("01_tracks.csv"), 7, |l| set_field(l, 2, "NaN")));
    assert_fails(&raw, &store, &["01_tracks.csv:7", "column `x`"]);
}

#[test]
fn empty_file() {
    let (_d, raw, store) =
        corrupted(|raw| fs::write(raw.join("01_recordingMeta.csv"), "").unwrap());
    assert_fails(&raw, &store, &["01_recordingMeta.csv", "empty"]);
}

#[test]
fn vehicle_missing_from_tracks_meta() {
    let (_d, raw, store) = corrupted(|raw| {
        // Drop vehicle 3 from tracksMeta (and the totals, so only the tracks disagree).
        edit_file(&raw.join("01_tracksMeta.csv"), |t| {
            t.lines()
                .filter(|l| !l.starts_with("3,"))
                .map(|l| format!("{l}\n"))
                .collect()
        });
        let meta = fs::read_to_string(raw.join("01_tracksMeta.csv")).unwrap();
        let (n, trucks) = (meta.lines().count() - 1, meta.matches(",Truck,").count());
        replace_line(&raw.join("01_recordingMeta.csv"), 2, |l| {
            let l = set_field(l, 10, &n.to_string());
            let l = set_field(&l, 11, &(n - trucks).to_string());
            set_field(&l, 12, &trucks.to_string())
        });
    });
    assert_fails(
        &raw,
        &store,
        &["01_tracks.csv:", "column `id`", "vehicle 3 is not in"],
    );
}

#[test]
fn num_frames_disagreeing_with_rows() {
    let (_d, raw, store) = corrupted(|raw| {
        replace_line(&raw.join("01_tracksMeta.csv"), 2, |l| {
            let f: Vec<&str> = l.split(',').collect();
            let (last, n): (i64, i64) = (f[4].parse().unwrap(), f[5].parse().unwrap());
            set_field(
                &set_field(l, 4, &(last + 1).to_string()),
                5,
                &(n + 1).to_string(),
            )
        })
    });
    assert_fails(
        &raw,
        &store,
        &["01_tracksMeta.csv:2", "column `numFrames`", "vehicle 1"],
    );
}

#[test]
fn duplicate_and_gap() {
    let (_d, raw, store) = corrupted(|raw| {
        edit_file(&raw.join("01_tracks.csv"), |t| {
            let mut lines: Vec<&str> = t.lines().collect();
            let dup = lines[20];
            lines.insert(21, dup);
            lines.join("\n") + "\n"
        })
    });
    assert_fails(
        &raw,
        &store,
        &["01_tracks.csv:22", "column `frame`", "duplicate"],
    );
    let (_d, raw, store) = corrupted(|raw| {
        edit_file(&raw.join("01_tracks.csv"), |t| {
            let mut lines: Vec<&str> = t.lines().collect();
            // Lines 2.. are vehicle 1 (the longest first vehicle has well over 10 frames here).
            let vehicle_of = |l: &str| l.split(',').nth(1).unwrap().to_string();
            let first = vehicle_of(lines[1]);
            let len = lines[1..]
                .iter()
                .take_while(|l| vehicle_of(l) == first)
                .count();
            assert!(len >= 3, "vehicle 1 too short for this test");
            lines.remove(2);
            lines.join("\n") + "\n"
        })
    });
    assert_fails(&raw, &store, &["01_tracks.csv:3", "column `frame`", "gap"]);
}

#[test]
fn negative_width() {
    let (_d, raw, store) = corrupted(|raw| {
        replace_line(&raw.join("01_tracksMeta.csv"), 3, |l| {
            set_field(l, 1, "-4.50")
        })
    });
    assert_fails(
        &raw,
        &store,
        &["01_tracksMeta.csv:3", "column `width`", "-4.5"],
    );
}

#[test]
fn rate_that_does_not_divide_is_a_usage_error() {
    let (_d, raw, store) = corrupted(|_| {});
    let summary = highd::run(&args(&raw, &store, 7)).unwrap();
    assert_eq!(summary.failed.len(), 2);
    assert!(
        summary.failed[0]
            .error
            .contains("--hz 7 does not divide the source rate 25")
    );
    assert_eq!(summary.exit_code(), 2);
}

#[test]
fn incremental_runs_redo_only_what_changed() {
    let dir = tempfile::tempdir().unwrap();
    let (raw, store) = (dir.path().join("raw"), dir.path().join("store"));
    synth(&raw, 2, 1, 0.2, 3);
    let run = |hz| highd::run(&args(&raw, &store, hz)).unwrap();
    let counts =
        |s: &rhp_schemas::runtime::stage::Summary| (s.done, s.skipped, s.removed, s.failed.len());
    assert_eq!(counts(&run(5)), (2, 0, 0, 0));
    let first_bytes = fs::read(store.join("tracks/highD/01.parquet")).unwrap();
    assert_eq!(counts(&run(5)), (0, 2, 0, 0));
    // Same content rewritten (new mtime): still skipped, by hash.
    let t = fs::read(raw.join("02_tracks.csv")).unwrap();
    fs::write(raw.join("02_tracks.csv"), &t).unwrap();
    assert_eq!(counts(&run(5)), (0, 2, 0, 0));
    // A changed input is redone.
    replace_line(&raw.join("02_tracks.csv"), 2, |l| set_field(l, 2, "123.45"));
    assert_eq!(counts(&run(5)), (1, 1, 0, 0));
    // A new recording is added.
    synth(&raw, 1, 3, 0.2, 3);
    assert_eq!(counts(&run(5)), (1, 2, 0, 0));
    // A removed one has its outputs removed.
    for f in ["02_recordingMeta.csv", "02_tracksMeta.csv", "02_tracks.csv"] {
        fs::remove_file(raw.join(f)).unwrap();
    }
    assert_eq!(counts(&run(5)), (0, 2, 1, 0));
    assert!(!store.join("tracks/highD/02.parquet").exists());
    assert!(!store.join("tracks/highD/recordings/02.parquet").exists());
    let manifest = fs::read_to_string(store.join("tracks/_manifest.json")).unwrap();
    assert!(!manifest.contains("highD/02") && manifest.contains("highD/03"));
    // Changing --hz redoes everything; the files are deterministic for a configuration.
    assert_eq!(counts(&run(25)), (2, 0, 0, 0));
    assert_eq!(counts(&run(5)), (2, 0, 0, 0));
    assert_eq!(
        fs::read(store.join("tracks/highD/01.parquet")).unwrap(),
        first_bytes
    );
    // No temporary file is left behind.
    let leftovers: Vec<_> = walk(&store)
        .into_iter()
        .filter(|p| p.to_string_lossy().contains(".rhp-tmp-"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
}

#[test]
fn generator_is_deterministic_for_a_seed() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b, c) = (
        dir.path().join("a"),
        dir.path().join("b"),
        dir.path().join("c"),
    );
    synth(&a, 1, 1, 0.2, 9);
    synth(&b, 1, 1, 0.2, 9);
    synth(&c, 1, 1, 0.2, 10);
    for f in ["01_tracks.csv", "01_tracksMeta.csv", "01_recordingMeta.csv"] {
        assert_eq!(
            fs::read(a.join(f)).unwrap(),
            fs::read(b.join(f)).unwrap(),
            "{f}"
        );
    }
    assert_ne!(
        fs::read(a.join("01_tracks.csv")).unwrap(),
        fs::read(c.join("01_tracks.csv")).unwrap()
    );
}

#[test]
fn generated_metadata_is_consistent_with_the_tracks() {
    let dir = tempfile::tempdir().unwrap();
    synth(dir.path(), 1, 1, 0.5, 21);
    let meta = fs::read_to_string(dir.path().join("01_tracksMeta.csv")).unwrap();
    let tracks = fs::read_to_string(dir.path().join("01_tracks.csv")).unwrap();
    let mut frames: HashMap<i64, Vec<(i64, f64, i64)>> = HashMap::new();
    for l in tracks.lines().skip(1) {
        let f: Vec<&str> = l.split(',').collect();
        frames.entry(f[1].parse().unwrap()).or_default().push((
            f[0].parse().unwrap(),
            f[6].parse::<f64>().unwrap().abs(),
            f[24].parse().unwrap(),
        ));
    }
    let mut total_frames = 0;
    for l in meta.lines().skip(1) {
        let f: Vec<&str> = l.split(',').collect();
        let id: i64 = f[0].parse().unwrap();
        let rows = &frames[&id];
        total_frames += rows.len();
        assert_eq!(f[5].parse::<usize>().unwrap(), rows.len());
        assert_eq!(f[3].parse::<i64>().unwrap(), rows[0].0);
        let max_v = rows.iter().map(|r| r.1).fold(0.0, f64::max);
        assert!(
            (f[10].parse::<f64>().unwrap() - max_v).abs() <= 0.011,
            "{l}"
        );
        let changes = rows.windows(2).filter(|w| w[0].2 != w[1].2).count();
        assert_eq!(f[15].parse::<usize>().unwrap(), changes, "{l}");
    }
    let rec = fs::read_to_string(dir.path().join("01_recordingMeta.csv")).unwrap();
    let r: Vec<&str> = rec.lines().nth(1).unwrap().split(',').collect();
    assert_eq!(r[10].parse::<usize>().unwrap(), meta.lines().count() - 1);
    assert!((r[9].parse::<f64>().unwrap() - total_frames as f64 / 25.0).abs() < 0.01);
    assert_eq!(r[7], "3.000000e+01");
}

fn walk(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for e in fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            out.extend(walk(&p));
        } else {
            out.push(p);
        }
    }
    out
}

#[test]
fn tracks_read_back_with_the_documented_types() {
    let dir = tempfile::tempdir().unwrap();
    let (raw, store) = (dir.path().join("raw"), dir.path().join("store"));
    synth(&raw, 1, 1, 0.2, 2);
    highd::run(&args(&raw, &store, 5)).unwrap();
    let path = store.join("tracks/highD/01.parquet");
    let batches = read_checked(&path, &tracks()).unwrap();
    let f = batches[0]
        .column_by_name("t")
        .unwrap()
        .as_primitive::<Float64Type>();
    // 5 Hz: times are multiples of 0.2 s from the first frame.
    assert!(
        f.values()
            .iter()
            .all(|t| ((t / 0.2) - (t / 0.2).round()).abs() < 1e-9)
    );
    assert!(batches[0].column_by_name("in_event").unwrap().null_count() == batches[0].num_rows());
}
