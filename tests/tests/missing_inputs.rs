//! Nothing skipped silently: every cause of a stage having nothing (or the wrong thing) to
//! work on, run through the six binaries as a user types them, exits 2 with one line on stderr
//! (`<program>: <what is missing> (<what exists or the command that makes it>)`) and nothing
//! on stdout. The same cause reads the same in every stage: an unknown dataset name, a store
//! that is a file, a store that does not exist.
//!
//! The binaries are the ones cargo built beside this test (`target/<profile>/`): `cargo test
//! --workspace` builds them; after `cargo test -p rhp-tests` alone, build them first with
//! `cargo build --workspace --bins`.
mod common;

use std::path::Path;

use common::run_binary as run;

/// One cause: a command line and a part of the one line it must print.
struct Cause<'a> {
    what: &'a str,
    program: &'a str,
    args: Vec<String>,
    says: &'a str,
}

/// Checks a cause: exit code 2, nothing on stdout, one line on stderr naming the program and
/// holding `says`. Returns the line without its `<program>: ` prefix.
fn check(cause: &Cause, problems: &mut Vec<String>) -> String {
    let args: Vec<&str> = cause.args.iter().map(String::as_str).collect();
    let (code, out, err) = run(cause.program, &args);
    let line = err.trim_end();
    let context = format!("{} ({} {})", cause.what, cause.program, args.join(" "));
    if code != Some(2) {
        problems.push(format!("{context}: exit code {code:?}, expected 2: {err}"));
    }
    if !out.trim().is_empty() {
        problems.push(format!("{context}: printed on stdout: {out}"));
    }
    if line.lines().count() != 1 {
        problems.push(format!(
            "{context}: {} lines on stderr:\n{err}",
            line.lines().count()
        ));
    }
    let prefix = format!("{}: ", cause.program);
    if !line.starts_with(&prefix) {
        problems.push(format!(
            "{context}: the line does not start with `{prefix}`: {line}"
        ));
    }
    if !line.contains(cause.says) {
        problems.push(format!("{context}: `{line}` does not say `{}`", cause.says));
    }
    line.strip_prefix(&prefix).unwrap_or(line).to_string()
}

fn s(p: &Path) -> String {
    p.to_string_lossy().into_owned()
}

#[test]
fn every_missing_input_exits_2_with_one_line_in_every_stage() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let missing = root.join("no/such/store");
    let file = root.join("a-file");
    std::fs::write(&file, b"not a store").unwrap();
    let empty = root.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    // A folder shaped like SHRP2's release (a category folder), and one like highD's.
    let shrp2_like = root.join("raw-shrp2");
    std::fs::create_dir_all(shrp2_like.join("Crash")).unwrap();
    std::fs::write(shrp2_like.join("Crash/Ego_birdseye_1.csv"), b"").unwrap();
    let highd_like = root.join("raw-highd");
    std::fs::create_dir_all(&highd_like).unwrap();
    for f in ["01_tracks.csv", "01_tracksMeta.csv", "01_recordingMeta.csv"] {
        std::fs::write(highd_like.join(f), b"").unwrap();
    }
    // A tiny real store: tracks, windows and intentions `highD-k5` of one highD recording.
    let raw = root.join("raw");
    let store = root.join("store");
    common::tiny_store_by_binaries(&raw, &store);

    let words = |w: &[&str]| w.iter().map(|x| x.to_string()).collect::<Vec<_>>();
    let on = |store: &Path, program: &str| -> Vec<String> {
        let mut args = match program {
            "rhp-ingest" => words(&["highd", "--raw", &s(&raw)]),
            "rhp-train" => words(&["--run", "r", "--intentions", "highD-k5"]),
            "rhp-eval" => words(&["--run", "r"]),
            _ => Vec::new(),
        };
        args.extend(words(&["--store", &s(store)]));
        args
    };
    let mut causes: Vec<Cause> = Vec::new();
    for program in [
        "rhp-features",
        "rhp-cluster",
        "rhp-train",
        "rhp-eval",
        "rhp-check",
    ] {
        causes.push(Cause {
            what: "no store",
            program,
            args: on(&missing, program),
            says: "no such store (rhp-ingest highd --raw RAW --store",
        });
    }
    for program in [
        "rhp-ingest",
        "rhp-features",
        "rhp-cluster",
        "rhp-train",
        "rhp-eval",
        "rhp-check",
    ] {
        causes.push(Cause {
            what: "a store that is a file",
            program,
            args: on(&file, program),
            says: "the store is a file, not a folder",
        });
    }
    causes.extend([
        Cause {
            what: "an empty store",
            program: "rhp-features",
            args: on(&empty, "rhp-features"),
            says: "no tracks of any dataset (rhp-ingest highd --raw RAW --store",
        },
        Cause {
            what: "an empty store, highD asked for",
            program: "rhp-features",
            args: [on(&empty, "rhp-features"), words(&["--datasets", "highD"])].concat(),
            says: "tracks/highD: no tracks of highD (rhp-ingest highd --raw RAW --store",
        },
        Cause {
            what: "an empty store",
            program: "rhp-cluster",
            args: on(&empty, "rhp-cluster"),
            says: "windows/highD: no windows of highD (rhp-features --store",
        },
        Cause {
            what: "an empty store",
            program: "rhp-train",
            args: on(&empty, "rhp-train"),
            says: "windows/highD: no windows of highD (rhp-features --store",
        },
        Cause {
            what: "an empty store",
            program: "rhp-eval",
            args: on(&empty, "rhp-eval"),
            says: "runs/r: no such run (none exist; rhp-train --store",
        },
        Cause {
            what: "a raw folder without highD recordings",
            program: "rhp-ingest",
            args: words(&["highd", "--raw", &s(&shrp2_like), "--store", &s(&empty)]),
            says: "no highD recordings (NN_tracks.csv",
        },
        Cause {
            what: "a raw folder without SHRP2 events",
            program: "rhp-ingest",
            args: words(&["shrp2", "--raw", &s(&highd_like), "--store", &s(&empty)]),
            says: "no SHRP2 events",
        },
        Cause {
            what: "a raw folder that does not exist",
            program: "rhp-ingest",
            args: words(&["highd", "--raw", &s(&root.join("nope")), "--store", &s(&empty)]),
            says: "no such folder",
        },
        Cause {
            what: "unknown intentions",
            program: "rhp-train",
            args: words(&["--run", "r", "--intentions", "highD-k10", "--store", &s(&store)]),
            says: "intentions/highD-k10.parquet: no such intentions (these exist: highD-k5;",
        },
        Cause {
            what: "an unknown run",
            program: "rhp-eval",
            args: on(&store, "rhp-eval"),
            says: "runs/r: no such run (none exist;",
        },
        Cause {
            what: "unknown runs, listed with spaces",
            program: "rhp-eval",
            args: words(&["compare", "--store", &s(&store), "--runs", "a, b"]),
            says: "runs/a: no such run",
        },
        Cause {
            what: "a device not compiled in",
            program: "rhp-train",
            args: [on(&store, "rhp-train"), words(&["--device", "cuda"])].concat(),
            says: "--device cuda: not compiled in; build with `cargo build --release --features cuda`",
        },
        Cause {
            what: "a device not compiled in",
            program: "rhp-eval",
            args: [on(&store, "rhp-eval"), words(&["--device", "wgpu"])].concat(),
            says: "--device wgpu: not compiled in; build with `cargo build --release --features wgpu`",
        },
        Cause {
            what: "an unknown device",
            program: "rhp-train",
            args: [on(&store, "rhp-train"), words(&["--device", "gpu"])].concat(),
            says: "--device gpu: unknown device (this build has: cpu, flex",
        },
    ]);
    // An unknown dataset name: every stage that takes --datasets refuses it with the same words.
    let mut dataset_lines = Vec::new();
    let mut problems = Vec::new();
    for program in ["rhp-features", "rhp-cluster", "rhp-train", "rhp-eval"] {
        let cause = Cause {
            what: "an unknown dataset",
            program,
            args: [on(&store, program), words(&["--datasets", "highd"])].concat(),
            says: "--datasets: unknown dataset `highd` (expected one of: highD, SHRP2; did you mean highD?)",
        };
        dataset_lines.push(check(&cause, &mut problems));
    }
    dataset_lines.dedup();
    assert_eq!(dataset_lines.len(), 1, "{dataset_lines:?}");
    for cause in &causes {
        check(cause, &mut problems);
    }
    assert!(problems.is_empty(), "{}", problems.join("\n"));

    // `--k 5000`: its message printed once (and exit 2).
    let (code, _, err) = run(
        "rhp-cluster",
        &["--store", &s(&store), "--datasets", "highD", "--k", "5000"],
    );
    assert_eq!(code, Some(2), "{err}");
    assert_eq!(err.matches("k = 5000 is larger").count(), 1, "{err}");

    // Nothing was written into the stores the refusals named.
    assert_eq!(std::fs::read_dir(&empty).unwrap().count(), 0);
    // A shard of an empty store is not a missing input: shards run side by side, and one with
    // no unit may start before another has written tracks (pipelines/cluster/shard.sh).
    for extra in [&[][..], &["--datasets", "highD"][..]] {
        let args = [
            on(&empty, "rhp-features"),
            words(&["--shard", "2/4"]),
            words(extra),
        ]
        .concat();
        let refs: Vec<&str> = args.iter().map(String::as_str).collect();
        let (code, _, err) = run("rhp-features", &refs);
        assert_eq!(code, Some(0), "a shard of an empty store {extra:?}: {err}");
    }
    assert!(!missing.exists());
    assert_eq!(std::fs::read(&file).unwrap(), b"not a store");
}
