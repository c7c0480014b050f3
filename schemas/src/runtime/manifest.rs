//! The manifest of a stage: for every unit (a recording, an event file) what it was made from
//! and what it wrote, so re-runs redo only what changed.
use crate::runtime::atomic::write_bytes_atomic;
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

    /// Whether two records describe the same content under the same file name: the name, the
    /// size and the BLAKE3 hash, not the folder. A raw folder that was moved or copied elsewhere
    /// with the same files is the same input (its units are skipped, not redone), while a
    /// renamed file is not (readers take the recording id and the format from the name).
    pub fn same_content(&self, other: &FileRecord) -> bool {
        self.file_name() == other.file_name()
            && self.size == other.size
            && self.blake3 == other.blake3
    }

    /// The last component of the recorded path (`01_tracks.csv`).
    pub fn file_name(&self) -> &str {
        self.path
            .rsplit(['/', std::path::MAIN_SEPARATOR])
            .next()
            .unwrap_or(&self.path)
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

/// Where a file of a store comes from: the manifest of the stage folder holding it and the
/// output record that stage wrote for it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Provenance {
    /// The manifest (`<store>/<stage>/_manifest.json`).
    pub manifest: PathBuf,
    /// The stage folder's name (`tracks`, `windows`, ...).
    pub stage: String,
    /// The output record of the file.
    pub record: FileRecord,
}

/// The record of `path` in the manifest of the stage that wrote it: the nearest folder above
/// `path` holding a `_manifest.json` is taken as the stage folder and its parent as the store.
/// `None` when no folder above holds a manifest or the manifest does not list the file (a file
/// put there by hand, or one a killed run wrote before recording it).
pub fn provenance(path: &Path) -> Result<Option<Provenance>> {
    for dir in path.ancestors().skip(1) {
        if dir.as_os_str().is_empty() {
            break;
        }
        let manifest_path = dir.join(MANIFEST_FILE);
        if !manifest_path.is_file() {
            continue;
        }
        let (Some(stage), Some(store)) = (dir.file_name(), dir.parent()) else {
            return Ok(None);
        };
        let stage = stage.to_string_lossy().into_owned();
        let Ok(relative) = path.strip_prefix(store) else {
            return Ok(None);
        };
        let relative = relative.to_string_lossy();
        let manifest = Manifest::load(&manifest_path, &stage)?;
        let record = manifest
            .units
            .values()
            .flat_map(|u| &u.outputs)
            .find(|o| o.path == relative)
            .cloned();
        return Ok(record.map(|record| Provenance {
            manifest: manifest_path,
            stage,
            record,
        }));
    }
    Ok(None)
}

/// The outcome of [`verify_recorded`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verification {
    /// The file has the size and hash its stage recorded.
    Verified,
    /// No manifest records the file: nothing to verify against.
    Unrecorded,
}

/// Files verified by this process, with the size and change stamp they had then, so a
/// file read several times (by the stage runner, then by the reader) is hashed once.
type VerifiedFiles = std::collections::HashMap<PathBuf, (u64, u128, String)>;

/// A file's change stamp: its status-change time where the platform has one (any write moves
/// it, and unlike the modification time it cannot be set back), else its modification time.
fn change_stamp(meta: &std::fs::Metadata) -> Option<u128> {
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt;
        let (s, ns) = (meta.ctime(), meta.ctime_nsec());
        u128::try_from(s)
            .ok()
            .map(|s| s * 1_000_000_000 + ns.max(0) as u128)
    }
    #[cfg(not(unix))]
    {
        meta.modified()
            .ok()
            .and_then(|t| t.duration_since(UNIX_EPOCH).ok())
            .map(|d| d.as_nanos())
    }
}
static VERIFIED: std::sync::OnceLock<std::sync::Mutex<VerifiedFiles>> = std::sync::OnceLock::new();

/// Checks a file of a store against the record of the stage that wrote it ([`provenance`]):
/// a flipped byte, a truncation or an edit is an error naming the file (bad input, exit code 2).
/// `fresh`, when given, is a record of the file whose hash was just computed (saves hashing it
/// again).
pub fn verify_recorded(path: &Path, fresh: Option<&FileRecord>) -> Result<Verification> {
    let Some(p) = provenance(path)? else {
        return Ok(Verification::Unrecorded);
    };
    let meta = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
    let stamp = change_stamp(&meta);
    let cache = VERIFIED.get_or_init(Default::default);
    if let Some(mtime) = stamp {
        let seen = cache.lock().unwrap_or_else(|e| e.into_inner());
        if seen.get(path) == Some(&(meta.len(), mtime, p.record.blake3.clone())) {
            return Ok(Verification::Verified);
        }
    }
    let mismatch = |what: String| Error::Schema {
        path: path.to_path_buf(),
        message: format!(
            "content differs from its record in {} ({what}): the file was corrupted or changed \
             after `{}` wrote it; delete it and re-run that stage",
            p.manifest.display(),
            p.stage
        ),
    };
    if meta.len() != p.record.size {
        return Err(mismatch(format!(
            "{} bytes, recorded {}",
            meta.len(),
            p.record.size
        )));
    }
    let hash = match fresh {
        Some(f) if f.size == meta.len() => f.blake3.clone(),
        _ => hash_file(path)?,
    };
    if hash != p.record.blake3 {
        return Err(mismatch(format!(
            "BLAKE3 {}, recorded {}",
            &hash[..16.min(hash.len())],
            &p.record.blake3[..16.min(p.record.blake3.len())]
        )));
    }
    if let Some(mtime) = stamp {
        cache
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .insert(path.to_path_buf(), (meta.len(), mtime, hash));
    }
    Ok(Verification::Verified)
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
        crate::store::Store::new(store)
            .stage_dir(stage)
            .join(MANIFEST_FILE)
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
    /// what a downstream stage records as its input version. The inputs count as well as the
    /// outputs: a `windows_keys` file can stay byte for byte the same while the `risk` file its
    /// tensors are assembled from changes, and its readers must see that change.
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
                        u.inputs.iter().map(|i| &i.blake3).collect::<Vec<_>>(),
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
    fn inputs_match_on_file_name_size_and_hash_not_folder() {
        let rec = |path: &str, size, hash: &str| FileRecord {
            path: path.into(),
            size,
            mtime_ns: Some(1),
            blake3: hash.into(),
            rows: None,
        };
        let a = rec("/data/raw/01_tracks.csv", 10, "h");
        assert!(a.same_content(&rec("/mnt/moved/raw/01_tracks.csv", 10, "h")));
        assert!(a.same_content(&rec("01_tracks.csv", 10, "h")));
        assert!(!a.same_content(&rec("/data/raw/02_tracks.csv", 10, "h")));
        assert!(!a.same_content(&rec("/data/raw/01_tracks.csv", 11, "h")));
        assert!(!a.same_content(&rec("/data/raw/01_tracks.csv", 10, "g")));
        assert_eq!(a.file_name(), "01_tracks.csv");
        assert_eq!(
            rec("tracks/highD/01.parquet", 1, "").file_name(),
            "01.parquet"
        );
    }

    #[test]
    fn recorded_outputs_are_verified_and_a_flipped_byte_names_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let store = dir.path();
        let out = store.join("tracks/highD/01.parquet");
        std::fs::create_dir_all(out.parent().unwrap()).unwrap();
        std::fs::write(&out, b"0123456789").unwrap();
        let loose = store.join("tracks/highD/02.parquet");
        std::fs::write(&loose, b"abc").unwrap();
        let mut m = Manifest::new("tracks");
        m.units.insert(
            "highD/01".into(),
            UnitRecord {
                code_version: "v".into(),
                config_hash: "c".into(),
                inputs: vec![],
                outputs: vec![FileRecord {
                    path: "tracks/highD/01.parquet".into(),
                    size: 10,
                    mtime_ns: None,
                    blake3: hash_str("0123456789"),
                    rows: Some(1),
                }],
            },
        );
        m.save(&Manifest::path(store, "tracks")).unwrap();
        let p = provenance(&out).unwrap().unwrap();
        assert_eq!(p.stage, "tracks");
        assert_eq!(p.manifest, Manifest::path(store, "tracks"));
        assert_eq!(verify_recorded(&out, None).unwrap(), Verification::Verified);
        assert_eq!(
            verify_recorded(&loose, None).unwrap(),
            Verification::Unrecorded
        );
        assert_eq!(
            verify_recorded(&store.join("elsewhere.parquet"), None).unwrap(),
            Verification::Unrecorded
        );
        // Same size, one byte changed (the verified-files cache must not hide it; file times
        // tick by the kernel's clock, so wait one tick for the rewrite to get a new mtime).
        std::thread::sleep(std::time::Duration::from_millis(20));
        std::fs::write(
            &out,
            b"0123456789".map(|b| if b == b'5' { b'X' } else { b }),
        )
        .unwrap();
        let err = verify_recorded(&out, None).unwrap_err().to_string();
        assert!(err.starts_with(&out.display().to_string()), "{err}");
        assert!(err.contains("content differs from its record"), "{err}");
        assert!(err.contains("BLAKE3"), "{err}");
        std::fs::write(&out, b"012345678").unwrap();
        let err = verify_recorded(&out, None).unwrap_err().to_string();
        assert!(err.contains("9 bytes, recorded 10"), "{err}");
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
