//! The authors' intention templates: variable `C2` of their MAT v7 files (level-5 format,
//! zlib-compressed elements), read with the `matfile` crate. `C2` is [J, >= 25, channels] in
//! their loader's order (y, x, vy, vx[, psi]), feet and ft/s; the network keeps the 1..5 s steps
//! and reorders the channels to (x, y, vx, vy[, psi]).
use super::AuthorsDataset;
use crate::error::{Error, Result};
use rhp_schemas::features::{HORIZON_INDEX, HORIZONS};
use std::path::Path;

/// One `C2` array: its dimensions and values in row-major order.
#[derive(Debug, Clone, PartialEq)]
pub struct MatArray {
    /// Dimensions as MATLAB reports them.
    pub dims: Vec<usize>,
    /// Values, row-major (the last index fastest).
    pub values: Vec<f64>,
}

impl MatArray {
    /// Element `[i, j, k]` of a 3-D array.
    fn at3(&self, i: usize, j: usize, k: usize) -> f64 {
        let (d1, d2) = (self.dims[1], self.dims[2]);
        self.values[(i * d1 + j) * d2 + k]
    }
}

/// Reads the real numeric variable `name` of a MAT level-5 file.
pub fn read_mat_variable(path: &Path, name: &str) -> Result<MatArray> {
    let bad = |m: String| Error::Input(format!("{}: {m}", path.display()));
    let bytes = std::fs::read(path).map_err(|e| bad(format!("cannot read: {e}")))?;
    // matfile can panic on some malformed inputs: an input error here, never a crash.
    let parsed = rhp_schemas::guard::catch_panic(|| matfile::MatFile::parse(bytes.as_slice()))
        .map_err(|m| bad(format!("not a readable MAT file (the reader failed: {m})")))?
        .map_err(|e| bad(format!("not a readable MAT v5/v7 file: {e:?}")))?;
    let array = parsed
        .find_by_name(name)
        .ok_or_else(|| bad(format!("no variable `{name}`")))?;
    let dims = array.size().clone();
    let column_major: Vec<f64> = match array.data() {
        matfile::NumericData::Double { real, .. } => real.clone(),
        matfile::NumericData::Single { real, .. } => real.iter().map(|v| *v as f64).collect(),
        other => {
            return Err(bad(format!(
                "variable `{name}` is {}, expected double or single",
                variant_name(other)
            )));
        }
    };
    let n: usize = dims.iter().product();
    if column_major.len() != n {
        return Err(bad(format!(
            "variable `{name}`: {} values for dimensions {dims:?}",
            column_major.len()
        )));
    }
    // MATLAB stores column-major (the first index fastest).
    let mut values = vec![0.0; n];
    let mut strides = vec![1usize; dims.len()];
    for d in 1..dims.len() {
        strides[d] = strides[d - 1] * dims[d - 1];
    }
    let mut index = vec![0usize; dims.len()];
    for v in values.iter_mut() {
        let src: usize = index.iter().zip(&strides).map(|(i, s)| i * s).sum();
        *v = column_major[src];
        for d in (0..dims.len()).rev() {
            index[d] += 1;
            if index[d] < dims[d] {
                break;
            }
            index[d] = 0;
        }
    }
    Ok(MatArray { dims, values })
}

fn variant_name(d: &matfile::NumericData) -> &'static str {
    use matfile::NumericData::*;
    match d {
        Int8 { .. } => "int8",
        UInt8 { .. } => "uint8",
        Int16 { .. } => "int16",
        UInt16 { .. } => "uint16",
        Int32 { .. } => "int32",
        UInt32 { .. } => "uint32",
        Int64 { .. } => "int64",
        UInt64 { .. } => "uint64",
        Single { .. } => "single",
        Double { .. } => "double",
    }
}

/// The network's templates: `[sets, J, 5, channels]` row-major, feet, (x, y, vx, vy[, psi]).
/// highD has two sets (index 0 = `ego_goal_down.mat`, 1 = `ego_goal_up.mat`, chosen per
/// window by the driving direction), SHRP2 one.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Templates {
    /// Template sets (2 highD, 1 SHRP2).
    pub sets: usize,
    /// Intentions per set.
    pub j: usize,
    /// Channels (4 highD, 5 SHRP2).
    pub channels: usize,
    /// Values, row-major `[sets, J, 5, channels]`.
    pub values: Vec<f32>,
}

impl Templates {
    /// Reads the dataset's template files from `dir` (the authors' `data/<dataset>/`).
    pub fn read(dataset: AuthorsDataset, dir: &Path) -> Result<Self> {
        let arrays = dataset
            .template_files()
            .iter()
            .map(|f| {
                let path = dir.join(f);
                read_mat_variable(&path, "C2").map(|a| (path, a))
            })
            .collect::<Result<Vec<_>>>()?;
        Self::from_arrays(dataset, &arrays)
    }

    /// The templates of the `C2` arrays (with the file each came from, for the errors).
    pub fn from_arrays(
        dataset: AuthorsDataset,
        arrays: &[(std::path::PathBuf, MatArray)],
    ) -> Result<Self> {
        let c = dataset.template_channels();
        // Their channel reorder: (y, x, vy, vx[, psi]) -> (x, y, vx, vy[, psi]).
        let order: &[usize] = match dataset {
            AuthorsDataset::HighD => &[1, 0, 3, 2],
            AuthorsDataset::Shrp2 => &[1, 0, 3, 2, 4],
        };
        let mut j_all = None;
        let mut values = Vec::new();
        for (path, a) in arrays {
            let ok = a.dims.len() == 3 && a.dims[1] >= 25 && a.dims[2] >= c && a.dims[0] > 0;
            if !ok {
                return Err(Error::Input(format!(
                    "{}: variable `C2` has dimensions {:?}, expected [J, >= 25, >= {c}]",
                    path.display(),
                    a.dims
                )));
            }
            if j_all.is_some_and(|j| j != a.dims[0]) {
                return Err(Error::Input(format!(
                    "{}: {} templates, the other file has {}",
                    path.display(),
                    a.dims[0],
                    j_all.unwrap_or(0)
                )));
            }
            j_all = Some(a.dims[0]);
            for i in 0..a.dims[0] {
                for s in HORIZON_INDEX {
                    for &ch in order {
                        // Cast to float32 first, then (highD) add 1e-4 in float32, as they do.
                        let v = a.at3(i, s, ch) as f32;
                        values.push(match dataset {
                            AuthorsDataset::HighD => v + 1e-4,
                            AuthorsDataset::Shrp2 => v,
                        });
                    }
                }
            }
        }
        let j = j_all.unwrap_or(0);
        if values.iter().any(|v| !v.is_finite()) {
            return Err(Error::Input("non-finite template values".into()));
        }
        Ok(Self {
            sets: arrays.len(),
            j,
            channels: c,
            values,
        })
    }

    /// Elements of one template set.
    pub fn set_len(&self) -> usize {
        self.j * HORIZONS * self.channels
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The 1..5 s steps and the channel reorder, checked on a hand-made array.
    #[test]
    fn templates_keep_the_horizon_steps_and_reorder_the_channels() {
        let (j, t, c) = (2, 25, 4);
        let dims = vec![j, t, c];
        let values = (0..j * t * c).map(|i| i as f64).collect();
        let a = MatArray { dims, values };
        let arrays = vec![("down".into(), a.clone()), ("up".into(), a)];
        let tp = Templates::from_arrays(AuthorsDataset::HighD, &arrays).unwrap();
        assert_eq!((tp.sets, tp.j, tp.channels), (2, 2, 4));
        // Intention 1, horizon 2 (step 14), channel 0 = source channel 1.
        let src = |i: usize, s: usize, ch: usize| ((i * t + s) * c + ch) as f32 + 1e-4;
        let (intention, horizon) = (1, 2);
        let got = tp.values[(intention * 5 + horizon) * 4];
        assert_eq!(got, src(1, 14, 1));
        assert_eq!(tp.values[tp.set_len() + 3], src(0, 4, 2));
        let short = MatArray {
            dims: vec![2, 20, 4],
            values: vec![0.0; 160],
        };
        let err = Templates::from_arrays(AuthorsDataset::HighD, &[("f.mat".into(), short)]);
        assert!(err.unwrap_err().to_string().contains("f.mat"));
    }
}
