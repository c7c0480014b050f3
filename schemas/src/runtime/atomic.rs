//! Crash-safe file writes: a temporary file in the destination folder, fsync, rename, and an
//! fsync of the folder, so a reader sees either the old file or the new one, never a part.
//!
//! A writer holds an exclusive lock (`flock`) on its temporary file from its creation until it
//! is renamed into place. The kernel releases the lock when the writer's process dies, at once,
//! whether or not its parent has reaped it yet (a zombie holds no files), so the cleanup of the
//! next run ([`remove_stale_temps`]) tells a live writer's temporary file (locked: kept) from a
//! killed one's (unlocked: removed) by the lock alone, never by whether the PID in the name is
//! still (or again) in use. On a filesystem without `flock`, the writer goes on unlocked and the
//! cleanup falls back to the PID in the name.
use crate::{Error, Result};
use std::fs::{self, File, OpenOptions, TryLockError};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// Marker in the names of temporary files, used to find and remove leftovers of killed runs.
pub const TEMP_MARKER: &str = ".rhp-tmp-";

static COUNTER: AtomicU64 = AtomicU64::new(0);

/// The temporary path a write of `path` uses: hidden, in the same folder, unique per process
/// and call (the PID in the name is for uniqueness and for people; liveness is the lock's).
pub fn temp_path_for(path: &Path) -> PathBuf {
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    let name = path
        .file_name()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    path.with_file_name(format!(".{name}{TEMP_MARKER}{}-{n}", std::process::id()))
}

/// Writes `path` atomically: `write` fills a buffered temporary file in the same folder, which
/// is synced and renamed over `path`. On any error the temporary file is removed and `path` is
/// untouched. Parent folders are created.
pub fn write_atomic<T>(
    path: &Path,
    write: impl FnOnce(&mut BufWriter<File>) -> Result<T>,
) -> Result<T> {
    let parent = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
    let (file, temp) = create_locked_temp(path)?;
    let result = (|| {
        let mut writer = BufWriter::with_capacity(1 << 20, file);
        let value = write(&mut writer)?;
        let file = writer
            .into_inner()
            .map_err(|e| Error::io(&temp, e.into_error()))?;
        file.sync_all().map_err(|e| Error::io(&temp, e))?;
        // Renamed while still open, so the lock is held until the file is in place.
        fs::rename(&temp, path).map_err(|e| Error::io(path, e))?;
        drop(file);
        sync_dir(parent)?;
        Ok(value)
    })();
    if result.is_err() {
        let _ = fs::remove_file(&temp);
    }
    result
}

/// Creates a fresh temporary file for a write of `path` and takes its lock: the open file, locked
/// (where the filesystem supports locks), and its path. A cleanup may open a file this created
/// and remove it before the lock is taken; the file at the path is then not the one locked, and
/// another name is tried.
fn create_locked_temp(path: &Path) -> Result<(File, PathBuf)> {
    let mut tries = 0;
    loop {
        let temp = temp_path_for(path);
        let file = OpenOptions::new()
            .read(true)
            .write(true)
            .create_new(true)
            .open(&temp)
            .map_err(|e| Error::io(&temp, e))?;
        let locked = match file.try_lock() {
            Ok(()) => is_at(&file, &temp),
            // A cleanup holds it (and is removing it): try another name.
            Err(TryLockError::WouldBlock) => false,
            // No locks on this filesystem: go on unlocked (the cleanup uses the PID).
            Err(TryLockError::Error(_)) => return Ok((file, temp)),
        };
        if locked {
            return Ok((file, temp));
        }
        tries += 1;
        if tries >= 100 {
            return Err(Error::io(
                &temp,
                std::io::Error::other("cannot lock a temporary file: it was removed 100 times"),
            ));
        }
    }
}

/// Whether `path` still names the open `file` (same device and inode).
fn is_at(file: &File, path: &Path) -> bool {
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt;
        match (file.metadata(), fs::metadata(path)) {
            (Ok(a), Ok(b)) => a.dev() == b.dev() && a.ino() == b.ino(),
            _ => false,
        }
    }
    #[cfg(not(unix))]
    {
        let _ = file;
        path.exists()
    }
}

/// Writes bytes to `path` atomically.
pub fn write_bytes_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic(path, |w| w.write_all(bytes).map_err(|e| Error::io(path, e)))
}

/// Removes `path` (if present) and syncs its folder.
pub fn remove_file(path: &Path) -> Result<()> {
    match fs::remove_file(path) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(Error::io(path, e)),
    }
    if let Some(parent) = path.parent() {
        sync_dir(parent)?;
    }
    Ok(())
}

/// Removes temporary files left by killed runs anywhere below `dir`: those whose writer no
/// longer holds its lock (a live writer's file, such as another shard's or another thread's, is
/// locked and kept). A killed writer's lock is gone as soon as it dies, reaped or not.
/// Returns how many were removed.
pub fn remove_stale_temps(dir: &Path) -> Result<usize> {
    let mut removed = 0;
    let entries = match fs::read_dir(dir) {
        Ok(entries) => entries,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(0),
        Err(e) => return Err(Error::io(dir, e)),
    };
    for entry in entries {
        let entry = entry.map_err(|e| Error::io(dir, e))?;
        let path = entry.path();
        let kind = entry.file_type().map_err(|e| Error::io(&path, e))?;
        if kind.is_dir() {
            removed += remove_stale_temps(&path)?;
        } else if entry.file_name().to_string_lossy().contains(TEMP_MARKER)
            && remove_if_stale(&path)?
        {
            removed += 1;
        }
    }
    Ok(removed)
}

/// Removes the temporary file `path` if no writer holds its lock; whether it removed it.
fn remove_if_stale(path: &Path) -> Result<bool> {
    let file = match File::open(path) {
        Ok(f) => f,
        // Renamed into place (or removed) since the folder was listed.
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(false),
        Err(e) => return Err(Error::io(path, e)),
    };
    match file.try_lock() {
        // Nobody holds it: its writer is gone. Removed while this holds the lock, and only if
        // the path still names this file (not one renamed over it since).
        Ok(()) => {
            if !is_at(&file, path) {
                return Ok(false);
            }
        }
        Err(TryLockError::WouldBlock) => return Ok(false),
        // No locks on this filesystem: the PID in the name decides.
        Err(TryLockError::Error(_)) => {
            let name = path
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            if !writer_pid_gone(&name) {
                return Ok(false);
            }
        }
    }
    match fs::remove_file(path) {
        Ok(()) => Ok(true),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(false),
        Err(e) => Err(Error::io(path, e)),
    }
}

/// Without locks: whether the process named in a temporary file's name has gone (a PID in use,
/// by the writer or by a zombie, keeps the file).
fn writer_pid_gone(name: &str) -> bool {
    let Some((_, rest)) = name.split_once(TEMP_MARKER) else {
        return false;
    };
    let pid = rest.split('-').next().and_then(|p| p.parse::<u32>().ok());
    match pid {
        Some(pid) if pid == std::process::id() => false,
        Some(pid) => !process_alive(pid),
        None => true,
    }
}

fn process_alive(pid: u32) -> bool {
    if cfg!(target_os = "linux") {
        Path::new(&format!("/proc/{pid}")).exists()
    } else {
        // Without a cheap liveness check, only the lock protects live writers.
        false
    }
}

fn sync_dir(dir: &Path) -> Result<()> {
    // Directory fsync makes the rename durable; not every platform supports opening a folder.
    #[cfg(unix)]
    {
        let d = File::open(dir).map_err(|e| Error::io(dir, e))?;
        d.sync_all().map_err(|e| Error::io(dir, e))?;
    }
    #[cfg(not(unix))]
    let _ = dir;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn failed_write_leaves_old_file_and_no_temp() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.txt");
        write_bytes_atomic(&path, b"old").unwrap();
        let err = write_atomic(&path, |w| {
            w.write_all(b"partial").unwrap();
            Err::<(), _>(Error::Usage("injected".into()))
        });
        assert!(err.is_err());
        assert_eq!(fs::read(&path).unwrap(), b"old");
        let names: Vec<_> = fs::read_dir(dir.path()).unwrap().collect();
        assert_eq!(names.len(), 1);
    }

    #[test]
    fn liveness_is_the_lock_not_the_pid() {
        let dir = tempfile::tempdir().unwrap();
        // A temporary file named after this very (live) process, but unlocked: the leftover of
        // a dead writer whose PID was reused (or of a zombie). Removed.
        let orphan = temp_path_for(&dir.path().join("a.parquet"));
        fs::write(&orphan, b"junk").unwrap();
        // A temporary file whose writer holds the lock (here: another open file of this
        // process, which conflicts as another process's would). Kept, whatever its name says.
        let held = dir.path().join(format!(".b.parquet{TEMP_MARKER}1-0"));
        fs::write(&held, b"in progress").unwrap();
        let writer = File::open(&held).unwrap();
        writer.lock().unwrap();
        assert_eq!(remove_stale_temps(dir.path()).unwrap(), 1);
        assert!(!orphan.exists() && held.exists());
        // The writer dies (its lock goes with its files): the next cleanup removes it. (A
        // process another test spawns meanwhile holds a copy of every open file of this one
        // until it execs, so the lock may outlive the drop by a moment.)
        drop(writer);
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(5);
        while remove_stale_temps(dir.path()).unwrap() == 0 {
            assert!(
                std::time::Instant::now() < deadline,
                "the lock was never released"
            );
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        assert!(!held.exists());
    }

    #[test]
    fn a_write_in_progress_is_locked_and_survives_a_cleanup() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.parquet");
        let value = write_atomic(&path, |w| {
            w.write_all(b"new").unwrap();
            w.flush().unwrap();
            // Mid-write, another run cleans the folder: the locked temporary file stays.
            assert_eq!(remove_stale_temps(dir.path()).unwrap(), 0);
            let temps: Vec<_> = fs::read_dir(dir.path())
                .unwrap()
                .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
                .collect();
            assert_eq!(temps.len(), 1, "{temps:?}");
            assert!(temps[0].contains(TEMP_MARKER));
            let open = File::open(dir.path().join(&temps[0])).unwrap();
            assert!(matches!(open.try_lock(), Err(TryLockError::WouldBlock)));
            Ok(7)
        })
        .unwrap();
        assert_eq!(value, 7);
        assert_eq!(fs::read(&path).unwrap(), b"new");
        assert_eq!(fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[test]
    fn stale_temps_are_found_recursively() {
        let dir = tempfile::tempdir().unwrap();
        let sub = dir.path().join("x");
        fs::create_dir_all(&sub).unwrap();
        // A temp file of a process that has exited, and one of a live (locking) writer.
        let dead = std::process::Command::new("true").spawn().unwrap();
        let dead_pid = dead.id();
        let mut dead = dead;
        dead.wait().unwrap();
        fs::write(
            sub.join(format!(".f.parquet{TEMP_MARKER}{dead_pid}-0")),
            b"junk",
        )
        .unwrap();
        let live = temp_path_for(&sub.join("g.parquet"));
        fs::write(&live, b"live").unwrap();
        let writer = File::open(&live).unwrap();
        writer.lock().unwrap();
        fs::write(sub.join("keep.parquet"), b"data").unwrap();
        assert_eq!(remove_stale_temps(dir.path()).unwrap(), 1);
        assert!(sub.join("keep.parquet").exists() && live.exists());
    }
}
