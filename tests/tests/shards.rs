//! The scale-out recipes of pipelines/cluster/, tested in miniature: `pipelines/cluster/shard.sh
//! I 4` (the unit of work every recipe schedules: the highD and SHRP2 ingest, then the features
//! stage, each with `--shard I/4`) runs as 4 concurrent background processes on one shared
//! store, with the built `rhp-ingest` and `rhp-features` binaries, as a Slurm array, GNU
//! parallel, a Kubernetes Indexed Job or Ray tasks run it. The store they leave must equal a
//! single-process run's (the same binaries without `--shard`), file for file (BLAKE3 of every
//! file, locks aside) and manifest for manifest (the `tracks` manifest byte for byte; the
//! `risk` and `windows` manifests but for the modification times of their inputs, which each
//! store's own ingest wrote). The shards' units must add up to the single run's and the work
//! must really be split (at least 3 shards doing some). Every recipe must schedule shard.sh and
//! then finish.sh, and the scripts must parse (`bash -n`; the Ray example with Python's `ast`
//! where python3 is installed).
//!
//! The binaries are the ones cargo built beside this test (`target/<profile>/`): `cargo test
//! --workspace` builds them; after `cargo test -p rhp-tests` alone, build them first with
//! `cargo build -p rhp-ingest -p rhp-features`.
mod common;

use common::{Compare, assert_same_store, store_files};
use std::path::Path;
use std::process::{Child, Command, Output, Stdio};

const SHARDS: u32 = 4;

/// Units done by the runs whose summary lines (`tracks: 3 done, ...`) are in `stderr`.
fn units_done(stderr: &str) -> usize {
    stderr
        .lines()
        .filter_map(|l| {
            let (stage, rest) = l.split_once(": ")?;
            if !["tracks", "risk", "windows"].contains(&stage) {
                return None;
            }
            rest.split_once(" done,")?.0.parse::<usize>().ok()
        })
        .sum()
}

fn checked(out: Output, what: &str) -> usize {
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{what}: {:?}\n{stderr}", out.status);
    units_done(&stderr)
}

fn spawn_shard(i: u32, store: &Path, raw: &Path, bin: &Path) -> Child {
    Command::new("bash")
        .arg(common::repo_root().join("pipelines/cluster/shard.sh"))
        .args([i.to_string(), SHARDS.to_string()])
        .env("STORE", store)
        .env("RAW", raw)
        .env("BIN", bin)
        .env("THREADS", "1")
        .env("FEATURES_ARGS", "--stride 5")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// The single-process run: the same steps without `--shard`.
fn single_run(store: &Path, raw: &Path, bin: &Path) -> usize {
    let s = store.display().to_string();
    let mut done = 0;
    for (dataset, sub) in [("highD", "highd"), ("SHRP2", "shrp2")] {
        let raw = raw.join(dataset).display().to_string();
        let out = Command::new(bin.join("rhp-ingest"))
            .args([sub, "--raw", &raw, "--store", &s, "--threads", "1"])
            .output()
            .unwrap();
        done += checked(out, sub);
    }
    let out = Command::new(bin.join("rhp-features"))
        .args(["--store", &s, "--threads", "1", "--stride", "5"])
        .output()
        .unwrap();
    done + checked(out, "features")
}

/// Every file of a store (locks aside) with its BLAKE3 hash.
fn hashes(root: &Path) -> Vec<(String, String)> {
    store_files(root)
        .into_iter()
        .map(|(name, p)| (name, rhp_schemas::runtime::manifest::hash_file(&p).unwrap()))
        .collect()
}

#[test]
fn four_concurrent_shards_leave_the_store_of_one_process() {
    let bin = common::bin_dir(&["rhp-ingest", "rhp-features"]);
    let dir = tempfile::tempdir().unwrap();
    let raw = dir.path().join("raw");
    rhp_ingest::synth::highd::generate(&rhp_ingest::synth::highd::SynthHighdOptions {
        out: raw.join("highD"),
        recordings: 6,
        minutes: 0.25,
        seed: 21,
        first_recording: 1,
        truth: false,
        threads: Some(1),
    })
    .unwrap();
    rhp_ingest::synth::shrp2::run(&rhp_ingest::synth::shrp2::SynthShrp2Options {
        out: raw.join("SHRP2"),
        events: 12,
        seed: 21,
        truth: false,
    })
    .unwrap();

    let single = dir.path().join("single");
    let single_done = single_run(&single, &raw, &bin);

    let sharded = dir.path().join("sharded");
    let children: Vec<Child> = (1..=SHARDS)
        .map(|i| spawn_shard(i, &sharded, &raw, &bin))
        .collect();
    let done: Vec<usize> = children
        .into_iter()
        .enumerate()
        .map(|(i, c)| {
            checked(
                c.wait_with_output().unwrap(),
                &format!("shard.sh {} {SHARDS}", i + 1),
            )
        })
        .collect();
    assert!(single_done >= 12, "single run did {single_done} units");
    assert_eq!(
        done.iter().sum::<usize>(),
        single_done,
        "the shards' units {done:?} do not add up to the single run's"
    );
    assert!(
        done.iter().filter(|&&d| d > 0).count() >= 3,
        "the work was not split: {done:?}"
    );

    let (a, b) = (hashes(&single), hashes(&sharded));
    assert_eq!(
        a.iter().map(|x| &x.0).collect::<Vec<_>>(),
        b.iter().map(|x| &x.0).collect::<Vec<_>>(),
        "the stores hold different files"
    );
    let inputs_stamped =
        |name: &str| name == "risk/_manifest.json" || name == "windows/_manifest.json";
    let differ: Vec<&String> = a
        .iter()
        .zip(&b)
        .filter(|(x, y)| x != y)
        .map(|(x, _)| &x.0)
        .collect();
    assert!(
        differ.iter().all(|n| inputs_stamped(n)),
        "files differing by hash: {differ:?}"
    );
    for prefix in [
        "tracks/highD/",
        "tracks/SHRP2/",
        "windows/highD/",
        "windows/SHRP2/",
    ] {
        assert!(a.iter().any(|(n, _)| n.starts_with(prefix)), "no {prefix}");
    }
    assert_same_store(&single, &sharded, "4 shards", &|name: &str| {
        if inputs_stamped(name) {
            Compare::Manifest
        } else {
            Compare::Bytes
        }
    });
    eprintln!(
        "{SHARDS} shards (units per shard {done:?}) left the store of one process ({single_done} \
         units, {} files)",
        a.len()
    );
}

#[test]
fn every_recipe_schedules_the_shards_then_the_single_process_steps() {
    let dir = common::repo_root().join("pipelines/cluster");
    let recipes = [
        "parallel.sh",
        "slurm.sh",
        "slurm-shard.sbatch",
        "slurm-finish.sbatch",
        "k8s-indexed-job.yaml",
        "k8s-finish-job.yaml",
        "ray_pipeline.py",
    ];
    let text = |f: &str| std::fs::read_to_string(dir.join(f)).unwrap();
    for (f, needs) in [
        ("parallel.sh", &["shard.sh {} \"$SHARDS\"", "finish.sh"][..]),
        ("slurm.sh", &["--array=", "--dependency=\"afterok:"][..]),
        (
            "slurm-shard.sbatch",
            &["shard.sh\" \"$SLURM_ARRAY_TASK_ID\" \"$SLURM_ARRAY_TASK_COUNT\""][..],
        ),
        ("slurm-finish.sbatch", &["finish.sh"][..]),
        (
            "k8s-indexed-job.yaml",
            &[
                "completionMode: Indexed",
                "shard.sh \"$((JOB_COMPLETION_INDEX + 1))\"",
            ][..],
        ),
        ("k8s-finish-job.yaml", &["finish.sh"][..]),
        (
            "ray_pipeline.py",
            &["\"shard.sh\"", "\"finish.sh\"", "ray.remote"][..],
        ),
    ] {
        for n in needs {
            assert!(text(f).contains(n), "{f} lacks `{n}`");
        }
    }
    // The shard count of the Indexed Job is the one its command passes on.
    let job = text("k8s-indexed-job.yaml");
    assert!(job.contains("completions: 16") && job.contains("+ 1))\" 16"));
    for f in std::fs::read_dir(&dir).unwrap() {
        let p = f.unwrap().path();
        let name = p.file_name().unwrap().to_string_lossy().into_owned();
        assert!(
            recipes.contains(&name.as_str()) || ["shard.sh", "finish.sh"].contains(&name.as_str()),
            "{name}: a recipe this test does not know"
        );
        if name.ends_with(".sh") || name.ends_with(".sbatch") {
            let out = Command::new("bash").arg("-n").arg(&p).output().unwrap();
            assert!(
                out.status.success(),
                "{name}: {}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
    }
    if let Ok(out) = Command::new("python3")
        .args(["-c", "import ast,sys; ast.parse(open(sys.argv[1]).read())"])
        .arg(dir.join("ray_pipeline.py"))
        .output()
    {
        assert!(
            out.status.success(),
            "ray_pipeline.py: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
}
