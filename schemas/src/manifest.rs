//! The manifest of a stage: for every unit (a recording, an event file) what it was made from
//! and what it wrote, so re-runs redo only what changed.
use crate::atomic::write_bytes_atomic;
use crate::{Error, Result};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::time::UNIX_EPOCH;

/// Version of the manifest file format.
pub const MANIFEST_VERSION: u32 = 1;
/// File name of a stage's manifest, in the stage's folder.
pub const MANIFEST_FILE: &str = "_manifest.json";

/// A file with its size and content hash.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct FileRecord {
    /// Inputs: the path as given; outputs: relative to the store root.
    pub path: String,
    /// Size in bytes.
    pub size: u64,
    /// Modification time in ns since the epoch when hashed (lets re-runs skip re-hashing).
    pub mtime_ns: Option<u128>,
    /// BLAKE3 hash of the content, hex.
    pub blake3: String,
    /// Rows, for Parquet outputs.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rows: Option<u64>,
}

impl FileRecord {
    /// Describes `path` on disk. When `previous` describes the same path with the same size and
    /// modification time, its hash is reused instead of reading the file (as make and git do).
    pub fn of(path: &Path, recorded_as: String, previous: Option<&FileRecord>) -> Result<Self> {
        let meta = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
        let size = meta.len();
        let mtime_ns = meta
            .modified()
            .ok()
            .and_then(|t| t.duration_since(UNIX_EPOCH).ok())
            .map(|d| d.as_nanos());
        if let Some(prev) = previous
            && prev.path == recorded_as
            && prev.size == size
            && mtime_ns.is_some()
            && prev.mtime_ns == mtime_ns
        {
            return Ok(FileRecord {
                rows: None,
                ..prev.clone()
            });
        }
        Ok(FileRecord {
            path: recorded_as,
            size,
            mtime_ns,
            blake3: hash_file(path)?,
            rows: None,
        })
    }

    /// Whether two records describe the same content at the same path.
    pub fn same_content(&self, other: &FileRecord) -> bool {
        self.path == other.path && self.size == other.size && self.blake3 == other.blake3
    }
}

/// BLAKE3 of a file's content, hex.
pub fn hash_file(path: &Path) -> Result<String> {
    let mut file = File::open(path).map_err(|e| Error::io(path, e))?;
    let mut hasher = blake3::Hasher::new();
    let mut buf = vec![0u8; 1 << 20];
    loop {
        let n = file.read(&mut buf).map_err(|e| Error::io(path, e))?;
        if n == 0 {
            break;
        }
        hasher.update(&buf[..n]);
    }
    Ok(hasher.finalize().to_hex().to_string())
}

/// BLAKE3 of a string, hex (configuration hashes).
pub fn hash_str(s: &str) -> String {
    blake3::hash(s.as_bytes()).to_hex().to_string()
}

/// What one unit was made from and what it wrote.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct UnitRecord {
    /// The stage's name and code version that made it (`rhp-ingest 0.1.0 tracks/1`).
    pub code_version: String,
    /// Hash of the stage configuration that affects outputs.
    pub config_hash: String,
    /// The input files.
    pub inputs: Vec<FileRecord>,
    /// The output files (paths relative to the store).
    pub outputs: Vec<FileRecord>,
}

/// A stage's manifest: `store/<stage>/_manifest.json`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Manifest {
    /// Manifest format version.
    pub version: u32,
    /// Stage folder name (`tracks`, `risk`, ...).
    pub stage: String,
    /// Units by name (`highD/01`, `SHRP2/Crash`).
    pub units: BTreeMap<String, UnitRecord>,
}

impl Manifest {
    /// An empty manifest of `stage`.
    pub fn new(stage: &str) -> Self {
        Manifest {
            version: MANIFEST_VERSION,
            stage: stage.to_string(),
            units: BTreeMap::new(),
        }
    }

    /// The manifest path of `stage` in `store`.
    pub fn path(store: &Path, stage: &str) -> PathBuf {
        store.join(stage).join(MANIFEST_FILE)
    }

    /// Loads `path`, or an empty manifest of `stage` when there is none yet.
    pub fn load(path: &Path, stage: &str) -> Result<Self> {
        let text = match std::fs::read_to_string(path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Manifest::new(stage)),
            Err(e) => return Err(Error::io(path, e)),
        };
        let manifest: Manifest = serde_json::from_str(&text).map_err(|e| Error::Manifest {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        if manifest.version != MANIFEST_VERSION || manifest.stage != stage {
            return Err(Error::Manifest {
                path: path.to_path_buf(),
                message: format!(
                    "is version {} of stage `{}`, expected version {MANIFEST_VERSION} of `{stage}`",
                    manifest.version, manifest.stage
                ),
            });
        }
        Ok(manifest)
    }

    /// Writes the manifest atomically.
    pub fn save(&self, path: &Path) -> Result<()> {
        let mut text = serde_json::to_string_pretty(self).map_err(|e| Error::Manifest {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        text.push('\n');
        write_bytes_atomic(path, text.as_bytes())
    }

    /// A hash of the units whose names start with `prefix` (inputs, configuration and outputs):
    /// what a downstream stage records as its input version.
    pub fn hash_of(&self, prefix: &str) -> String {
        let selected: BTreeMap<_, _> = self
            .units
            .iter()
            .filter(|(k, _)| k.starts_with(prefix))
            .map(|(k, u)| {
                (
                    k,
                    (
                        &u.config_hash,
                        &u.code_version,
                        u.outputs.iter().map(|o| &o.blake3).collect::<Vec<_>>(),
                    ),
                )
            })
            .collect();
        hash_str(&serde_json::to_string(&selected).unwrap_or_default())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reuses_hash_only_for_unchanged_size_and_mtime() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("in.csv");
        std::fs::write(&p, b"abc").unwrap();
        let first = FileRecord::of(&p, "in.csv".into(), None).unwrap();
        assert_eq!(first.blake3, hash_str("abc"));
        let fake = FileRecord {
            blake3: "cached".into(),
            ..first.clone()
        };
        assert_eq!(
            FileRecord::of(&p, "in.csv".into(), Some(&fake))
                .unwrap()
                .blake3,
            "cached"
        );
        std::fs::write(&p, b"abcd").unwrap();
        let changed = FileRecord::of(&p, "in.csv".into(), Some(&fake)).unwrap();
        assert_eq!(changed.blake3, hash_str("abcd"));
    }

    #[test]
    fn load_save_round_trip_and_stage_check() {
        let dir = tempfile::tempdir().unwrap();
        let path = Manifest::path(dir.path(), "tracks");
        assert!(Manifest::load(&path, "tracks").unwrap().units.is_empty());
        let mut m = Manifest::new("tracks");
        m.units.insert(
            "highD/01".into(),
            UnitRecord {
                code_version: "v".into(),
                config_hash: "c".into(),
                inputs: vec![],
                outputs: vec![],
            },
        );
        m.save(&path).unwrap();
        assert_eq!(Manifest::load(&path, "tracks").unwrap(), m);
        assert!(Manifest::load(&path, "risk").is_err());
        std::fs::write(&path, b"{not json").unwrap();
        let err = Manifest::load(&path, "tracks").unwrap_err().to_string();
        assert!(err.contains("_manifest.json: manifest:"), "{err}");
    }
}
