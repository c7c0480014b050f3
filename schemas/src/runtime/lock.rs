//! An advisory lock per stage (and shard), so two runs never write the same files at once.
use crate::{Error, Result};
use std::fs::{self, File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

/// A held lock; released when dropped (or when the process dies, since the OS holds it).
#[derive(Debug)]
pub struct StageLock {
    _file: File,
    path: PathBuf,
}

impl StageLock {
    /// Takes the lock file `path`. If another process holds it, prints a line to stderr naming
    /// the holder and waits, unless `wait` is false, in which case it returns an error.
    pub fn acquire(path: &Path, wait: bool) -> Result<StageLock> {
        if let Some(parent) = path.parent() {
            fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
        }
        let mut file = OpenOptions::new()
            .create(true)
            .truncate(false)
            .read(true)
            .write(true)
            .open(path)
            .map_err(|e| Error::io(path, e))?;
        match file.try_lock() {
            Ok(()) => {}
            Err(fs::TryLockError::WouldBlock) => {
                let holder = fs::read_to_string(path).unwrap_or_default();
                let holder = holder.trim();
                if !wait {
                    return Err(Error::Usage(format!(
                        "{}: another run of this stage holds the lock ({holder}); \
                         wait for it to finish",
                        path.display()
                    )));
                }
                eprintln!("waiting for {} (held by {holder})", path.display());
                file.lock().map_err(|e| Error::io(path, e))?;
            }
            Err(fs::TryLockError::Error(e)) => return Err(Error::io(path, e)),
        }
        file.set_len(0).map_err(|e| Error::io(path, e))?;
        writeln!(file, "pid {}", std::process::id()).map_err(|e| Error::io(path, e))?;
        Ok(StageLock {
            _file: file,
            path: path.to_path_buf(),
        })
    }

    /// The lock file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn second_holder_is_refused_without_wait() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(".lock");
        let first = StageLock::acquire(&path, false).unwrap();
        let err = StageLock::acquire(&path, false).unwrap_err().to_string();
        assert!(err.contains("holds the lock"), "{err}");
        assert!(
            err.contains(&format!("pid {}", std::process::id())),
            "{err}"
        );
        drop(first);
        StageLock::acquire(&path, false).unwrap();
    }
}
