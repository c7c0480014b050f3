//! The authors' intention templates: variable `C2` of their MAT v7 files (level-5 format,
//! zlib-compressed elements), read with the `matfile` crate. `C2` is [J, >= 25, channels] in
//! their loader's order (y, x, vy, vx[, psi]), feet and ft/s; the network keeps the 1..5 s steps
//! and reorders the channels to (x, y, vx, vy[, psi]).
use super::{AuthorsDataset, FT};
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
    let parsed =
        rhp_schemas::runtime::guard::catch_panic(|| matfile::MatFile::parse(bytes.as_slice()))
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

impl Templates {
    /// Their templates from this store's intention endpoints `[J, 5, 4]` (m, m/s, agent frame
    /// (x, y, vx, vy)): in feet, in their raw axes. highD has two sets, indexed by their
    /// direction flag: 0 (raw x decreasing: raw `(x, y) = (-X, Y)`) and 1 (raw `(X, -Y)`),
    /// each with their loading's `+1e-4`; SHRP2 one set, our event frame as theirs, psi 0.
    pub fn from_intentions(dataset: AuthorsDataset, intentions: &[f32]) -> Result<Self> {
        let per = HORIZONS * 4;
        if intentions.is_empty() || !intentions.len().is_multiple_of(per) {
            return Err(Error::Input(format!(
                "{} intention values: not J x 5 x 4",
                intentions.len()
            )));
        }
        let j = intentions.len() / per;
        let ft = |v: f32| (f64::from(v) / FT) as f32;
        let mut values = Vec::new();
        let signs: &[(f32, f32)] = match dataset {
            AuthorsDataset::HighD => &[(-1.0, 1.0), (1.0, -1.0)],
            AuthorsDataset::Shrp2 => &[(1.0, 1.0)],
        };
        for (sx, sy) in signs {
            for e in intentions.chunks_exact(4) {
                let v = [sx * e[0], sy * e[1], sx * e[2], sy * e[3]].map(ft);
                match dataset {
                    AuthorsDataset::HighD => values.extend(v.map(|x| x + 1e-4)),
                    AuthorsDataset::Shrp2 => {
                        values.extend(v);
                        values.push(0.0);
                    }
                }
            }
        }
        Ok(Self {
            sets: signs.len(),
            j,
            channels: dataset.template_channels(),
            values,
        })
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

    /// An intention 30 m ahead and 2 m to the left at 1 s, in their units and raw axes: highD's
    /// "down" set (raw x decreasing) flips x, the "up" set flips y; SHRP2 keeps both, psi 0.
    #[test]
    fn templates_from_intentions_are_their_units_and_axes() {
        let mut e = vec![0f32; HORIZONS * 4];
        e[..4].copy_from_slice(&[30.0, 2.0, 30.0, 0.5]);
        let ft = |m: f32| (f64::from(m) / FT) as f32;
        let h = Templates::from_intentions(AuthorsDataset::HighD, &e).unwrap();
        assert_eq!((h.sets, h.j, h.channels), (2, 1, 4));
        let down = &h.values[..4];
        let up = &h.values[HORIZONS * 4..HORIZONS * 4 + 4];
        let want_down = [-ft(30.0), ft(2.0), -ft(30.0), ft(0.5)].map(|v| v + 1e-4);
        let want_up = [ft(30.0), -ft(2.0), ft(30.0), -ft(0.5)].map(|v| v + 1e-4);
        assert_eq!(down, want_down);
        assert_eq!(up, want_up);
        let s = Templates::from_intentions(AuthorsDataset::Shrp2, &e).unwrap();
        assert_eq!((s.sets, s.j, s.channels), (1, 1, 5));
        assert_eq!(&s.values[..5], &[ft(30.0), ft(2.0), ft(30.0), ft(0.5), 0.0]);
        assert!(Templates::from_intentions(AuthorsDataset::HighD, &e[..7]).is_err());
        assert!(Templates::from_intentions(AuthorsDataset::HighD, &[]).is_err());
    }
}
