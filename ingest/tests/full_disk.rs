//! A full disk: the store on a small tmpfs (where this process may mount one, as root in CI;
//! skipped with a printed reason elsewhere). The run fails with an error naming the file and
//! the cause, leaves no half-written file and keeps the manifest as it was.
use std::fs;
use std::path::Path;
use std::process::Command;

struct Mount(std::path::PathBuf);

impl Drop for Mount {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).status();
    }
}

fn ingest(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_rhp-ingest"))
        .args(args)
        .output()
        .unwrap()
}

fn walk(dir: &Path, out: &mut Vec<String>) {
    for e in fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            walk(&p, out);
        } else {
            out.push(p.display().to_string());
        }
    }
}

#[test]
fn full_disk_fails_cleanly() {
    let dir = tempfile::tempdir().unwrap();
    let (raw, store) = (dir.path().join("raw"), dir.path().join("store"));
    fs::create_dir_all(&store).unwrap();
    let mounted = Command::new("mount")
        .args([
            "-t",
            "tmpfs",
            "-o",
            "size=2m",
            "tmpfs",
            store.to_str().unwrap(),
        ])
        .output();
    if !mounted.as_ref().is_ok_and(|o| o.status.success()) {
        eprintln!("skipped: cannot mount a tmpfs here (needs root): {mounted:?}");
        return;
    }
    let _mount = Mount(store.clone());
    let out = ingest(&[
        "synth",
        "highd",
        "--out",
        raw.to_str().unwrap(),
        "--recordings",
        "2",
        "--minutes",
        "1",
        "--seed",
        "6",
    ]);
    assert!(out.status.success());
    let (raw_s, store_s) = (raw.to_str().unwrap(), store.to_str().unwrap());
    let first = ingest(&[
        "highd",
        "--raw",
        raw_s,
        "--store",
        store_s,
        "--recordings",
        "01",
    ]);
    assert!(
        first.status.success(),
        "{}",
        String::from_utf8_lossy(&first.stderr)
    );
    let manifest = fs::read(store.join("tracks/_manifest.json")).unwrap();
    // Fill the disk up to a few KiB, too little for recording 02's output.
    let filler = fs::File::create(store.join("filler")).unwrap();
    use std::io::Write;
    let mut w = std::io::BufWriter::new(filler);
    let block = vec![0u8; 4096];
    while w.write_all(&block).and_then(|_| w.flush()).is_ok() {}
    drop(w);
    let _ = fs::OpenOptions::new()
        .write(true)
        .open(store.join("filler"))
        .and_then(|f| {
            let len = f.metadata()?.len();
            f.set_len(len.saturating_sub(8192))
        });
    let second = ingest(&["highd", "--raw", raw_s, "--store", store_s]);
    let err = String::from_utf8_lossy(&second.stderr);
    assert_eq!(second.status.code(), Some(1), "{err}");
    assert!(err.contains("No space left on device"), "{err}");
    assert!(
        err.contains(&store.join("tracks").display().to_string()),
        "{err}"
    );
    assert_eq!(
        fs::read(store.join("tracks/_manifest.json")).unwrap(),
        manifest
    );
    let mut all = Vec::new();
    walk(&store, &mut all);
    assert!(all.iter().all(|p| !p.contains(".rhp-tmp-")), "{all:?}");
    assert!(!store.join("tracks/highD/02.parquet").exists());
}
