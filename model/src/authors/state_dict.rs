//! The authors' `state_dict` files: `torch.save(module.state_dict(), path)`, i.e. PyTorch's
//! zip container (`<stem>/data.pkl` + `<stem>/data/<i>` storages; storages tagged `cuda:0`
//! where the model was saved on a GPU), read with Burn's own reader (`pytorch-reader`, no
//! PyTorch needed). Every key is taken with its expected shape; a missing key, a wrong shape
//! or dtype, a key left over, or a truncated or corrupt file is an input error naming the
//! file and the key.
use crate::error::{Error, Result};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The float32 tensors of one state-dict file, taken out one key at a time.
#[derive(Debug)]
pub struct StateDict {
    path: PathBuf,
    tensors: BTreeMap<String, (Vec<usize>, Vec<f32>)>,
}

impl StateDict {
    /// Reads every tensor of `path` (all bytes: the files are a few MB).
    pub fn read(path: &Path) -> Result<Self> {
        let bad = |m: String| Error::Input(format!("{}: {m}", path.display()));
        if !path.is_file() {
            return Err(bad("no such state-dict file".into()));
        }
        // The reader is hardened against malformed files; a panic in it is still an input
        // error here, never a crash of the import.
        let opened =
            rhp_schemas::runtime::guard::catch_panic(|| pytorch_reader::PytorchReader::new(path))
                .map_err(|m| {
                bad(format!(
                    "not a readable PyTorch file (the reader failed: {m})"
                ))
            })?;
        let reader = opened.map_err(|e| bad(format!("not a readable PyTorch state dict: {e}")))?;
        let mut tensors = BTreeMap::new();
        for (name, t) in reader.tensors() {
            let key_err = |m: String| bad(format!("key `{name}`: {m}"));
            if t.dtype() != pytorch_reader::DType::F32 {
                return Err(key_err(format!("dtype {:?}, expected float32", t.dtype())));
            }
            let bytes = t
                .read()
                .map_err(|e| key_err(format!("unreadable storage: {e}")))?;
            if bytes.len() != t.num_elements() * 4 {
                return Err(key_err(format!(
                    "{} bytes for {} elements",
                    bytes.len(),
                    t.num_elements()
                )));
            }
            let values = bytes
                .chunks_exact(4)
                .map(|c| f32::from_ne_bytes([c[0], c[1], c[2], c[3]]))
                .collect();
            tensors.insert(name.clone(), (t.shape().to_vec(), values));
        }
        Ok(Self {
            path: path.to_path_buf(),
            tensors,
        })
    }

    /// The file read.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The keys not taken yet.
    pub fn keys(&self) -> impl Iterator<Item = &str> {
        self.tensors.keys().map(String::as_str)
    }

    /// Takes `key`, which must have exactly `shape`; its values row-major.
    pub fn take(&mut self, key: &str, shape: &[usize]) -> Result<Vec<f32>> {
        let (found, values) = self.tensors.remove(key).ok_or_else(|| {
            Error::Input(format!(
                "{}: missing key `{key}` (expected shape {shape:?})",
                self.path.display()
            ))
        })?;
        if found != shape {
            return Err(Error::Input(format!(
                "{}: key `{key}` has shape {found:?}, expected {shape:?}",
                self.path.display()
            )));
        }
        Ok(values)
    }

    /// Succeeds when every key was taken (PyTorch's strict `load_state_dict` refuses extra
    /// keys too: they mean another configuration).
    pub fn finish(self) -> Result<()> {
        match self.tensors.keys().next() {
            None => Ok(()),
            Some(k) => Err(Error::Input(format!(
                "{}: unexpected key `{k}` ({} left over: another configuration of the network?)",
                self.path.display(),
                self.tensors.len()
            ))),
        }
    }

    /// A state dict made in memory (tests).
    pub fn from_tensors(path: &Path, tensors: BTreeMap<String, (Vec<usize>, Vec<f32>)>) -> Self {
        Self {
            path: path.to_path_buf(),
            tensors,
        }
    }
}

/// The three files of one released checkpoint, `<dir>/epoch<N>_{gda,f,g}.tar`.
#[derive(Debug, Clone)]
pub struct CheckpointFiles {
    /// The encoder (`GDEncoder_all`).
    pub encoder: PathBuf,
    /// The coarse endpoint predictor (`FoePredict_*_time`).
    pub predictor: PathBuf,
    /// The risk profiler and decoder (`Risk_Decoder_auto_time`).
    pub decoder: PathBuf,
}

impl CheckpointFiles {
    /// The files of epoch `epoch` in `dir`.
    pub fn in_dir(dir: &Path, epoch: usize) -> Self {
        let f = |s: &str| dir.join(format!("epoch{epoch}_{s}.tar"));
        Self {
            encoder: f("gda"),
            predictor: f("f"),
            decoder: f("g"),
        }
    }

    /// The three paths, encoder first.
    pub fn all(&self) -> [&Path; 3] {
        [&self.encoder, &self.predictor, &self.decoder]
    }
}
