//! The recipes of pipelines/cluster/ on their real engines (issue 27), each on the same
//! generated raw data (3 highD recordings of 1 minute, 8 SHRP2 events) with 4 shards, then
//! compared with the store of a single process (the same binaries without `--shard`, then
//! finish.sh): tracks, risk, windows and intentions file for file (BLAKE3 and rows; manifests but
//! for their inputs' modification times), the training run as kill_stages compares a resumed one
//! (Burn's training is not bit for bit reproducible), no temporary file left, and rhp-check clean.
//!
//! - GNU parallel: `pipelines/cluster/parallel.sh` as written (2 jobs at a time).
//! - Ray: a local cluster (`ray start --head --block` on 127.0.0.1, stopped by SIGTERM at the
//!   end), `ray_pipeline.py --address` submitting the tasks; one shard's worker process and
//!   everything below it is SIGKILLed while its shard runs, as a node failure would, and the
//!   recipe must still finish (Ray retries the task) with an equal store.
//! - Slurm: a single-node cluster (tests/cluster/slurm-local.sh: munged, slurmctld and slurmd on
//!   127.0.0.1 with their own configuration), `pipelines/cluster/slurm.sh` submitting the array
//!   job and its dependent finish job with sbatch; one running array task is requeued with
//!   `scontrol requeue`, must run again (Restarts=1), and the finish job must start only after
//!   every array task ended.
//! - Kubernetes: the manifests validated against the API's JSON schemas by kubernetes-validate
//!   (PyPI; the schemas ship inside it, so it runs offline), strictly (an unknown field fails),
//!   for the oldest version where the Indexed Job's per-index retries are on by default and for
//!   the newest it knows; a manifest with a misspelt field must fail.
//!
//! An engine that is not installed or cannot start skips its test with a `SKIPPED:` line on
//! stderr (pipelines/setup-cluster.sh installs them all); with `RHP_CLUSTER_ENGINES=require`
//! (set by .ci/run after running that script) a skip fails instead. The engine tests run one at
//! a time: on 2 cores they would only slow each other down.
//!
//! The binaries are the ones cargo built beside this test (`target/<profile>/`), as in
//! shards.rs: `cargo test --workspace` builds them.
mod common;

use common::{Compare, assert_same_store, temps};
use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::{Mutex, MutexGuard, OnceLock};
use std::time::{Duration, Instant};

const SHARDS: u32 = 4;
/// The k-means and training settings of finish.sh for every run here: a tiny model, 1 epoch.
const K: &str = "8";
const TRAIN_ARGS: &str = "--epochs 1 --d-model 16 --modes 3 --batch 32 --threads 1";
const FEATURES_ARGS: &str = "--stride 5";
/// The run finish.sh names after its dataset (`rhp-<dataset>`).
const RUN: &str = "rhp-highd";

/// One engine at a time (a failed test's poisoned lock must not fail the others).
fn one_at_a_time() -> MutexGuard<'static, ()> {
    static ENGINES: Mutex<()> = Mutex::new(());
    ENGINES.lock().unwrap_or_else(|e| e.into_inner())
}

/// Says why an engine's test does not run; fails instead under `RHP_CLUSTER_ENGINES=require`.
fn skip(engine: &str, why: &str) {
    if std::env::var("RHP_CLUSTER_ENGINES").as_deref() == Ok("require") {
        panic!(
            "{engine}: cannot run ({why}), and RHP_CLUSTER_ENGINES=require: run \
             pipelines/setup-cluster.sh"
        );
    }
    // Straight to the process's stderr, not through eprintln!, which the test harness captures
    // and shows only for a failed test: a skip must be seen in a plain `cargo test`.
    use std::io::Write;
    let _ = writeln!(
        std::io::stderr(),
        "SKIPPED: the {engine} recipe's test: {why} (pipelines/setup-cluster.sh installs it)"
    );
}

/// Whether `program` is on the PATH or in the system folders (Debian puts munged and the Slurm
/// daemons in /usr/sbin, which a user's PATH may lack; tests/cluster/slurm-local.sh looks there
/// too).
fn have(program: &str) -> bool {
    Command::new("sh")
        .args([
            "-c",
            &format!("PATH=$PATH:/usr/sbin:/sbin command -v {program}"),
        ])
        .stdout(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

fn is_root() -> bool {
    Command::new("id")
        .arg("-u")
        .output()
        .is_ok_and(|o| String::from_utf8_lossy(&o.stdout).trim() == "0")
}

/// The generated raw folder and the single process's store, made once for the tests of this
/// binary, below cargo's scratch folder for integration tests (left there to look at).
struct Reference {
    raw: PathBuf,
    single: PathBuf,
}

fn reference() -> &'static Reference {
    static REFERENCE: OnceLock<Reference> = OnceLock::new();
    REFERENCE.get_or_init(|| {
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("cluster-engines");
        let _ = fs::remove_dir_all(&dir);
        let raw = dir.join("raw");
        rhp_ingest::synth::highd::generate(&rhp_ingest::synth::highd::SynthHighdOptions {
            out: raw.join("highD"),
            recordings: 3,
            minutes: 1.0,
            seed: 27,
            first_recording: 1,
            truth: false,
            threads: Some(1),
        })
        .unwrap();
        rhp_ingest::synth::shrp2::run(&rhp_ingest::synth::shrp2::SynthShrp2Options {
            out: raw.join("SHRP2"),
            events: 8,
            seed: 27,
            truth: false,
        })
        .unwrap();
        let single = dir.join("single");
        let t = Instant::now();
        single_process(&single, &raw);
        eprintln!(
            "single process (ingest, features, finish.sh): {:.1} s",
            t.elapsed().as_secs_f64()
        );
        Reference { raw, single }
    })
}

/// The single-process run: ingest and features without `--shard`, then finish.sh.
fn single_process(store: &Path, raw: &Path) {
    let bin = common::bin_dir(&["rhp-ingest", "rhp-features", "rhp-cluster", "rhp-train"]);
    let s = store.display().to_string();
    for (dataset, sub) in [("highD", "highd"), ("SHRP2", "shrp2")] {
        let r = raw.join(dataset).display().to_string();
        let mut c = Command::new(bin.join("rhp-ingest"));
        c.args([sub, "--raw", &r, "--store", &s, "--threads", "1"]);
        ok(&mut c, sub);
    }
    let mut c = Command::new(bin.join("rhp-features"));
    c.args(["--store", &s, "--threads", "1", "--stride", "5"]);
    ok(&mut c, "features");
    let mut c = Command::new(common::repo_root().join("pipelines/cluster/finish.sh"));
    recipe_env(&mut c, store, raw);
    ok(&mut c, "finish.sh");
}

/// The environment every recipe's scripts read (shard.sh, finish.sh).
fn recipe_env(c: &mut Command, store: &Path, raw: &Path) {
    c.env("STORE", store)
        .env("RAW", raw)
        .env(
            "BIN",
            common::bin_dir(&["rhp-ingest", "rhp-features", "rhp-cluster", "rhp-train"]),
        )
        .env("SHARDS", SHARDS.to_string())
        .env("K", K)
        .env("FEATURES_ARGS", FEATURES_ARGS)
        .env("TRAIN_ARGS", TRAIN_ARGS);
}

fn ok(c: &mut Command, what: &str) -> Output {
    let out = c.stdin(Stdio::null()).output().unwrap();
    assert!(
        out.status.success(),
        "{what}: {:?}\n{}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Runs `c` to its end or for at most `limit` (then kills it and fails), its output in files
/// of `dir` named after `what` (so that nothing waits on a full pipe while we poll).
fn run_for(c: &mut Command, limit: Duration, dir: &Path, what: &str) -> Output {
    let (o, e) = (
        dir.join(format!("{what}.out")),
        dir.join(format!("{what}.err")),
    );
    let mut child = c
        .stdin(Stdio::null())
        .stdout(fs::File::create(&o).unwrap())
        .stderr(fs::File::create(&e).unwrap())
        .spawn()
        .unwrap();
    let until = Instant::now() + limit;
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if Instant::now() > until {
            let _ = child.kill();
            let _ = child.wait();
            panic!(
                "{what}: still running after {limit:?}\n{}",
                fs::read_to_string(&e).unwrap_or_default()
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    Output {
        status,
        stdout: fs::read(&o).unwrap(),
        stderr: fs::read(&e).unwrap(),
    }
}

fn success(out: &Output, what: &str) {
    assert!(
        out.status.success(),
        "{what}: {:?}\n{}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// How an engine's store compares with the single process's, by file: the manifests of risk,
/// windows and intentions but for their inputs' modification times (each store's own earlier
/// stage wrote those inputs); the training run as kill_stages.rs compares a resumed run with an
/// uninterrupted one (the same files, the log's steps, epochs and rates, the configuration;
/// not the weights, which Burn does not reproduce bit for bit); everything else byte for byte.
fn how(name: &str) -> Compare {
    if name.ends_with("train_log.parquet") {
        Compare::ParquetWithout(&[
            "samples_per_s",
            "loss",
            "loss_coarse",
            "loss_nll",
            "loss_vel",
            "loss_ce",
            "min_ade_m",
            "min_fde_m",
        ])
    } else if name.starts_with("runs/") && (name.ends_with(".bpk") || name.ends_with("state.json"))
    {
        Compare::Exists
    } else if name.ends_with(rhp_schemas::runtime::manifest::MANIFEST_FILE)
        && !name.starts_with("tracks/")
    {
        Compare::Manifest
    } else {
        Compare::Bytes
    }
}

fn assert_equal_store(engine: &str, store: &Path) {
    let r = reference();
    assert_eq!(
        temps(store),
        Vec::<String>::new(),
        "{engine}: temporary files left"
    );
    assert_same_store(&r.single, store, engine, &how);
    let files = common::store_files(store);
    for needed in [
        "tracks/highD/01.parquet",
        "tracks/SHRP2/events",
        "risk/highD/03.parquet",
        "windows/highD/02.parquet",
        "windows/SHRP2/",
        "intentions/highD-k8.parquet",
        &format!("runs/{RUN}/best/model.bpk"),
    ] {
        assert!(
            files.keys().any(|k| k.starts_with(needed)),
            "{engine}: no {needed} in the store"
        );
    }
    let report = rhp_check::check_store(store).unwrap();
    assert!(report.is_clean(), "{engine}: {}", report.text());
}

#[test]
fn gnu_parallel_runs_the_recipe_as_written() {
    let version = Command::new("parallel").arg("--version").output();
    // moreutils ships a different `parallel`, without --version's banner or the recipe's options.
    if !version.is_ok_and(|o| String::from_utf8_lossy(&o.stdout).contains("GNU parallel")) {
        return skip(
            "GNU parallel",
            "`parallel` is not GNU parallel or is not installed",
        );
    }
    let _one = one_at_a_time();
    let r = reference();
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    let t = Instant::now();
    let mut c = Command::new(common::repo_root().join("pipelines/cluster/parallel.sh"));
    recipe_env(&mut c, &store, &r.raw);
    c.env("JOBS", "2");
    let out = run_for(&mut c, Duration::from_secs(300), dir.path(), "parallel");
    success(&out, "parallel.sh");
    let took = t.elapsed();
    assert_equal_store("GNU parallel", &store);
    eprintln!(
        "GNU parallel: parallel.sh ({SHARDS} shards, 2 jobs, then finish.sh) {:.1} s; the store \
         equals the single process's",
        took.as_secs_f64()
    );
}

/// A free TCP port on 127.0.0.1 whose successor is free too (slurmctld takes the port, slurmd
/// the next).
fn free_port_pair() -> u16 {
    for _ in 0..100 {
        let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let p = l.local_addr().unwrap().port();
        if p < u16::MAX && std::net::TcpListener::bind(("127.0.0.1", p + 1)).is_ok() {
            return p;
        }
    }
    panic!("no two consecutive free ports on 127.0.0.1");
}

/// The processes below `pid` (children, grandchildren, ...), from /proc.
fn descendants(pid: u32) -> Vec<u32> {
    let mut parent_of = BTreeMap::new();
    for e in fs::read_dir("/proc").unwrap().flatten() {
        let Ok(p) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        if let Some(pp) = fs::read_to_string(format!("/proc/{p}/stat"))
            .ok()
            .and_then(|s| {
                s.rsplit_once(") ")?
                    .1
                    .split(' ')
                    .nth(1)?
                    .parse::<u32>()
                    .ok()
            })
        {
            parent_of.insert(p, pp);
        }
    }
    let mut out = vec![];
    let mut frontier = vec![pid];
    while let Some(p) = frontier.pop() {
        for (&c, &pp) in &parent_of {
            if pp == p {
                out.push(c);
                frontier.push(c);
            }
        }
    }
    out
}

fn cmdline(pid: u32) -> String {
    fs::read(format!("/proc/{pid}/cmdline"))
        .map(|b| String::from_utf8_lossy(&b).replace('\0', " "))
        .unwrap_or_default()
}

fn parent(pid: u32) -> Option<u32> {
    let stat = fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    stat.rsplit_once(") ")?.1.split(' ').nth(1)?.parse().ok()
}

/// Finds the Ray worker (`ray::run_script`) running the shard.sh of `shard` and SIGKILLs it
/// and everything below it (bash, the stage binary mid-write); returns the worker's pid.
fn kill_a_shard_worker(shard_sh: &Path, shard: u32, until: Instant) -> Option<u32> {
    let needle = format!("{} {shard} {SHARDS}", shard_sh.display());
    while Instant::now() < until {
        for e in fs::read_dir("/proc").unwrap().flatten() {
            let Ok(p) = e.file_name().to_string_lossy().parse::<u32>() else {
                continue;
            };
            if !cmdline(p).contains(&needle) {
                continue;
            }
            let Some(worker) = parent(p).filter(|&w| cmdline(w).starts_with("ray::")) else {
                continue;
            };
            // The worker first: killed below it first, bash's failure would reach Ray as the
            // task's own error, which Ray does not retry; a dead worker is a system failure.
            let mut pids = vec![worker];
            pids.extend(descendants(worker));
            let _ = Command::new("kill")
                .arg("-KILL")
                .args(pids.iter().map(u32::to_string))
                .status();
            return Some(worker);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    None
}

/// A process stopped with SIGTERM when dropped (the Ray head, which then stops its cluster).
struct Terminate(Child);

impl Drop for Terminate {
    fn drop(&mut self) {
        let _ = Command::new("kill")
            .args(["-TERM", &self.0.id().to_string()])
            .status();
        let until = Instant::now() + Duration::from_secs(60);
        while Instant::now() < until {
            if let Ok(Some(_)) = self.0.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// 32 random bytes in hex (the Ray cluster's token).
fn random_hex() -> String {
    use std::io::Read;
    let mut bytes = [0u8; 32];
    fs::File::open("/dev/urandom")
        .unwrap()
        .read_exact(&mut bytes)
        .unwrap();
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

#[test]
fn ray_runs_the_recipe_and_retries_a_killed_worker() {
    let imports = Command::new("python3")
        .args(["-c", "import ray"])
        .stderr(Stdio::null())
        .status();
    if !imports.is_ok_and(|s| s.success()) || !have("ray") {
        return skip(
            "Ray",
            "python3 cannot import ray or the `ray` command is missing",
        );
    }
    let _one = one_at_a_time();
    let r = reference();
    let dir = tempfile::tempdir().unwrap();
    let port = free_port_pair();
    // Loopback only: Ray would otherwise advertise the machine's own network address (this
    // switch makes it use 127.0.0.1, as it does on macOS); the token is the one a Ray cluster
    // requires, made up for this cluster and passed by environment to the head and the driver.
    let env = [
        ("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0".to_string()),
        ("RAY_USAGE_STATS_ENABLED", "0".to_string()),
        ("RAY_AUTH_TOKEN", random_hex()),
    ];
    let log = dir.path().join("ray-head.log");
    let t = Instant::now();
    let head = Command::new("ray")
        .args([
            "start",
            "--head",
            "--block",
            "--node-ip-address",
            "127.0.0.1",
        ])
        .args(["--port", &port.to_string(), "--num-cpus", "4"])
        .args(["--include-dashboard=false", "--disable-usage-stats"])
        .arg("--temp-dir")
        .arg(dir.path().join("ray"))
        .envs(env.iter().map(|(k, v)| (k, v)))
        .stdin(Stdio::null())
        .stdout(fs::File::create(&log).unwrap())
        .stderr(fs::File::create(dir.path().join("ray-head.err")).unwrap())
        .spawn()
        .unwrap();
    let mut head = Terminate(head);
    let started = loop {
        let text = fs::read_to_string(&log).unwrap_or_default()
            + &fs::read_to_string(dir.path().join("ray-head.err")).unwrap_or_default();
        if text.contains("Ray runtime started") {
            break Ok(());
        }
        if let Ok(Some(s)) = head.0.try_wait() {
            break Err(format!("`ray start --head` exited ({s}): {text}"));
        }
        if t.elapsed() > Duration::from_secs(120) {
            break Err(format!("`ray start --head` not up after 120 s: {text}"));
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    if let Err(why) = started {
        return skip("Ray", &why);
    }
    let up = t.elapsed();

    let store = dir.path().join("store");
    let script = common::repo_root().join("pipelines/cluster/ray_pipeline.py");
    let shard_sh = common::repo_root().join("pipelines/cluster/shard.sh");
    let mut c = Command::new("python3");
    c.arg(&script)
        .arg("--store")
        .arg(&store)
        .arg("--raw")
        .arg(&r.raw)
        .arg("--bin")
        .arg(common::bin_dir(&[
            "rhp-ingest",
            "rhp-features",
            "rhp-cluster",
            "rhp-train",
        ]))
        .args(["--shards", &SHARDS.to_string()])
        .args(["--address", &format!("127.0.0.1:{port}")])
        .args(["--train-args", TRAIN_ARGS])
        .envs(env.iter().map(|(k, v)| (k, v)))
        .env("K", K)
        .env("FEATURES_ARGS", FEATURES_ARGS);
    let t = Instant::now();
    let killer = std::thread::spawn(move || {
        kill_a_shard_worker(&shard_sh, 2, Instant::now() + Duration::from_secs(120))
    });
    let out = run_for(&mut c, Duration::from_secs(300), dir.path(), "ray_pipeline");
    let killed = killer.join().unwrap();
    success(&out, "ray_pipeline.py");
    let took = t.elapsed();
    let worker = killed.expect("shard 2's Ray worker was never seen running");
    assert!(
        !Path::new(&format!("/proc/{worker}/cmdline")).exists() || cmdline(worker).is_empty(),
        "the killed worker {worker} still runs"
    );
    drop(head);
    assert_equal_store("Ray", &store);
    eprintln!(
        "Ray: head up in {:.1} s; ray_pipeline.py ({SHARDS} shard tasks, shard 2's worker \
         {worker} killed and the task retried, then the finish task) {:.1} s; the store equals \
         the single process's",
        up.as_secs_f64(),
        took.as_secs_f64()
    );
}

/// The single-node Slurm of tests/cluster/slurm-local.sh, stopped when dropped.
struct Slurm(PathBuf);

impl Drop for Slurm {
    fn drop(&mut self) {
        let _ = Command::new(common::repo_root().join("tests/cluster/slurm-local.sh"))
            .arg("stop")
            .arg(&self.0)
            .status();
    }
}

/// Every job slurmctld still knows, as `Key=Value` maps (`scontrol show job -o`).
fn slurm_jobs(conf: &Path) -> Vec<BTreeMap<String, String>> {
    let out = Command::new("scontrol")
        .args(["show", "job", "-o"])
        .env("SLURM_CONF", conf)
        .output()
        .unwrap();
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter(|l| l.starts_with("JobId="))
        .map(|l| {
            l.split_whitespace()
                .filter_map(|kv| kv.split_once('='))
                .map(|(k, v)| (k.to_string(), v.to_string()))
                .collect()
        })
        .collect()
}

fn squeue(conf: &Path, args: &[&str]) -> String {
    let out = Command::new("squeue")
        .arg("-h")
        .args(args)
        .env("SLURM_CONF", conf)
        .output()
        .unwrap();
    String::from_utf8_lossy(&out.stdout).into_owned()
}

#[test]
fn slurm_runs_the_array_and_its_dependent_finish_job_with_a_requeue() {
    let missing: Vec<&str> = [
        "munged",
        "mungekey",
        "slurmctld",
        "slurmd",
        "sbatch",
        "squeue",
        "scontrol",
        "sinfo",
    ]
    .into_iter()
    .filter(|p| !have(p))
    .collect();
    if !missing.is_empty() {
        return skip("Slurm", &format!("not installed: {}", missing.join(", ")));
    }
    if !is_root() {
        return skip("Slurm", "slurmd must run as root to start jobs");
    }
    let _one = one_at_a_time();
    let r = reference();
    let dir = tempfile::tempdir().unwrap();
    // munged requires that every user may enter the folder of its socket.
    use std::os::unix::fs::PermissionsExt;
    fs::set_permissions(dir.path(), fs::Permissions::from_mode(0o755)).unwrap();
    // A copy of the recipes to submit from: the jobs' logs land in the submission folder (the
    // repository root, where slurm.sh changes to), which must not be this checkout.
    let submit = dir.path().join("repo");
    common::copy_tree(
        &common::repo_root().join("pipelines/cluster"),
        &submit.join("pipelines/cluster"),
    );
    let state = dir.path().join("slurm");
    let t = Instant::now();
    let up = Command::new(common::repo_root().join("tests/cluster/slurm-local.sh"))
        .arg("start")
        .arg(&state)
        .arg(free_port_pair().to_string())
        .stdin(Stdio::null())
        .output()
        .unwrap();
    let slurm = Slurm(state.clone());
    if !up.status.success() {
        return skip(
            "Slurm",
            &format!(
                "the single-node Slurm did not start: {}",
                String::from_utf8_lossy(&up.stderr)
            ),
        );
    }
    let up = t.elapsed();
    let conf = state.join("slurm.conf");

    let store = dir.path().join("store");
    let t = Instant::now();
    let mut c = Command::new(submit.join("pipelines/cluster/slurm.sh"));
    recipe_env(&mut c, &store, &r.raw);
    c.env("SLURM_CONF", &conf);
    let out = ok(&mut c, "slurm.sh");
    let finish_id = String::from_utf8_lossy(&out.stdout)
        .trim()
        .rsplit(' ')
        .next()
        .unwrap()
        .to_string();

    // Requeue the first array task seen running (a pre-empted shard).
    let until = Instant::now() + Duration::from_secs(120);
    let requeued = loop {
        let running = squeue(&conf, &["-n", "rhp-shard", "-t", "R", "-o", "%i"]);
        if let Some(id) = running.lines().next() {
            break id.trim().to_string();
        }
        assert!(
            Instant::now() < until,
            "no array task ran within 120 s: {}",
            squeue(&conf, &[])
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    let rq = Command::new("scontrol")
        .args(["requeue", &requeued])
        .env("SLURM_CONF", &conf)
        .output()
        .unwrap();
    assert!(
        rq.status.success(),
        "scontrol requeue {requeued}: {}",
        String::from_utf8_lossy(&rq.stderr)
    );
    let until = Instant::now() + Duration::from_secs(300);
    while !squeue(&conf, &[]).trim().is_empty() {
        assert!(
            Instant::now() < until,
            "jobs still queued after 300 s: {}",
            squeue(&conf, &[])
        );
        std::thread::sleep(Duration::from_millis(200));
    }
    let took = t.elapsed();

    let jobs = slurm_jobs(&conf);
    let field = |j: &BTreeMap<String, String>, k: &str| j.get(k).cloned().unwrap_or_default();
    let tasks: Vec<_> = jobs
        .iter()
        .filter(|j| field(j, "JobName") == "rhp-shard")
        .collect();
    let finish: Vec<_> = jobs
        .iter()
        .filter(|j| field(j, "JobName") == "rhp-finish")
        .collect();
    assert_eq!(tasks.len(), SHARDS as usize, "array tasks: {jobs:?}");
    assert_eq!(finish.len(), 1, "finish jobs: {jobs:?}");
    assert_eq!(field(finish[0], "JobId"), finish_id);
    let mut ids: Vec<String> = tasks.iter().map(|j| field(j, "ArrayTaskId")).collect();
    ids.sort();
    assert_eq!(ids, ["1", "2", "3", "4"]);
    for j in tasks.iter().chain(&finish) {
        assert_eq!(field(j, "JobState"), "COMPLETED", "{j:?}");
        assert_eq!(field(j, "ExitCode"), "0:0", "{j:?}");
        let name = format!("{}_{}", field(j, "ArrayJobId"), field(j, "ArrayTaskId"));
        let restarts = if name == requeued { "1" } else { "0" };
        assert_eq!(field(j, "Restarts"), restarts, "{name}: {j:?}");
        // The finish job waited for every array task (afterok): times are whole seconds in
        // one format, so they compare as text.
        if field(j, "JobName") == "rhp-shard" {
            assert!(
                field(finish[0], "StartTime") >= field(j, "EndTime"),
                "the finish job started before {name} ended: {:?} {j:?}",
                finish[0]
            );
        }
    }
    drop(slurm);
    assert_equal_store("Slurm", &store);
    eprintln!(
        "Slurm: single node up in {:.1} s; slurm.sh ({SHARDS} array tasks, {requeued} requeued \
         while running, then the afterok finish job) {:.1} s to an empty queue; the store equals \
         the single process's",
        up.as_secs_f64(),
        took.as_secs_f64()
    );
}

/// Runs kubernetes-validate (strict: an unknown field is an error) on `files` for `version`.
fn k8s_validate(version: &str, files: &[PathBuf]) -> Output {
    Command::new("python3")
        .args(["-m", "kubernetes_validate", "--strict", "-k", version])
        .args(files)
        .output()
        .unwrap()
}

#[test]
fn kubernetes_manifests_validate_against_the_api_schema() {
    let imports = Command::new("python3")
        .args(["-c", "import kubernetes_validate"])
        .stderr(Stdio::null())
        .status();
    if !imports.is_ok_and(|s| s.success()) {
        return skip("Kubernetes", "python3 cannot import kubernetes_validate");
    }
    let dir = common::repo_root().join("pipelines/cluster");
    let files = [
        dir.join("k8s-indexed-job.yaml"),
        dir.join("k8s-finish-job.yaml"),
    ];
    // 1.29: the Indexed Job's backoffLimitPerIndex is beta and on by default from there on
    // (alpha, behind a feature gate, in 1.28); and the newest schema the validator ships.
    let newest = Command::new("python3")
        .args(["-m", "kubernetes_validate", "--version"])
        .output()
        .unwrap();
    let newest = String::from_utf8_lossy(&newest.stdout).trim().to_string();
    assert!(
        newest.split('.').count() == 3,
        "kubernetes-validate --version: {newest}"
    );
    for version in ["1.29.0", newest.as_str()] {
        let out = k8s_validate(version, &files);
        let text = String::from_utf8_lossy(&out.stdout).into_owned()
            + &String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "Kubernetes {version}: {text}");
        for f in &files {
            assert!(
                text.contains(&format!("{} passed", f.display())),
                "Kubernetes {version}: {} not reported as passed: {text}",
                f.display()
            );
        }
    }
    // The validator checks: before 1.28 the Job API had no backoffLimitPerIndex, and a
    // misspelt field fails in every version.
    let out = k8s_validate("1.27.0", &files[..1]);
    assert!(
        !out.status.success(),
        "the Indexed Job validated against Kubernetes 1.27, which lacks backoffLimitPerIndex"
    );
    let tmp = tempfile::tempdir().unwrap();
    for (f, field) in [(&files[0], "completionMode:"), (&files[1], "backoffLimit:")] {
        let text = fs::read_to_string(f).unwrap();
        assert!(text.contains(field));
        let bad = tmp.path().join(f.file_name().unwrap());
        fs::write(&bad, text.replace(field, &field.replace(':', "s:"))).unwrap();
        let out = k8s_validate(&newest, std::slice::from_ref(&bad));
        let err = String::from_utf8_lossy(&out.stdout).into_owned()
            + &String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && err.contains("was unexpected"),
            "{}: a misspelt `{field}` validated: {err}",
            f.display()
        );
    }
    eprintln!(
        "Kubernetes: {} and {} validate against the API schemas of {} and 1.29",
        files[0].display(),
        files[1].display(),
        newest
    );
}
