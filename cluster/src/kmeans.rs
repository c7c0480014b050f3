//! k-means with k-means++ initialisation, several initialisations, the best inertia kept, a
//! tolerance and an iteration cap, by one of two engines:
//!
//! - [`Engine::Linfa`]: `linfa-clustering`'s `KMeans` (k-means++ init, its modified Lloyd
//!   update that counts the old centroid as one more member), on `f64` data;
//! - [`Engine::Fast`] (the default): the same algorithm family written for this shape of data
//!   (1e6 rows of 50 values, k = 100): sklearn's greedy k-means++ (2 + ln k candidates per new
//!   centre, the one lowering the potential most is kept), then exact Lloyd iterations
//!   accelerated by Hamerly's bounds (a point whose bounds prove its centre unchanged is not
//!   compared with the other centres), `f32` distances, `f64` sums, rayon across points.
//!   linfa's k-means++ recomputes the distance of every point to every chosen centre at each
//!   step (O(n k^2 d)) and its assignment compares every point with every centre at every
//!   iteration, which is far from the benchmark target (see `bench/cluster`).
//!
//! Both engines share the convergence rule of scikit-learn: stop when the squared Frobenius
//! norm of the centre shift falls to `tolerance * mean per-feature variance of the data`, or when
//! no point changes its centre, or after `max_iterations`. The result is always finished the same
//! way: every point assigned to its nearest final centre (f64), the inertia is the sum of the
//! squared distances (m^2 for positions in m), counted exactly in f64.
use crate::{Error, Result};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::str::FromStr;

/// Which k-means implementation runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Engine {
    /// Greedy k-means++ and Hamerly-accelerated exact Lloyd iterations (this crate).
    #[serde(rename = "fast")]
    Fast,
    /// linfa-clustering's `KMeans` with `KMeansInit::KMeansPlusPlus`.
    #[serde(rename = "linfa")]
    Linfa,
}

impl Engine {
    /// The spelling on the command line and in metadata.
    pub fn as_str(self) -> &'static str {
        match self {
            Engine::Fast => "fast",
            Engine::Linfa => "linfa",
        }
    }
}

impl FromStr for Engine {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "fast" => Ok(Engine::Fast),
            "linfa" => Ok(Engine::Linfa),
            other => Err(format!("unknown engine `{other}` (expected fast or linfa)")),
        }
    }
}

/// k-means settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KMeansConfig {
    /// Number of clusters, >= 1.
    pub k: usize,
    /// Number of k-means++ initialisations; the one with the lowest inertia is kept.
    pub inits: usize,
    /// Relative tolerance (scikit-learn's `tol`): convergence when the squared centre shift is
    /// at most `tolerance` times the mean per-feature variance of the data.
    pub tolerance: f64,
    /// Lloyd iteration cap per initialisation.
    pub max_iterations: usize,
    /// Seed; initialisation r uses a generator derived from (seed, r), so the first of several
    /// initialisations is the single initialisation of the same seed.
    pub seed: u64,
    /// Implementation.
    pub engine: Engine,
}

impl Default for KMeansConfig {
    fn default() -> Self {
        KMeansConfig {
            k: 100,
            inits: 4,
            tolerance: 1e-4,
            max_iterations: 300,
            seed: 0,
            engine: Engine::Fast,
        }
    }
}

/// A k-means result.
#[derive(Debug, Clone, PartialEq)]
pub struct Clustering {
    /// Centres [k, d], row-major.
    pub centroids: Vec<f64>,
    /// Nearest final centre of every point.
    pub labels: Vec<u32>,
    /// Points per centre.
    pub counts: Vec<u64>,
    /// Sum over points of the squared distance to the nearest final centre.
    pub inertia: f64,
    /// Lloyd iterations of the kept initialisation (0 where the engine does not report it).
    pub iterations: usize,
    /// 0-based index of the kept initialisation (0 where the engine does not report it).
    pub best_init: usize,
}

/// Clusters `n = data.len() / d` points of `d` values (row-major).
pub fn kmeans(data: &[f32], d: usize, config: &KMeansConfig) -> Result<Clustering> {
    if d == 0 || !data.len().is_multiple_of(d) {
        return Err(Error::Input(format!(
            "data of {} values is not a whole number of rows of {d}",
            data.len()
        )));
    }
    let n = data.len() / d;
    check_config(config, n)?;
    let tol = config.tolerance * mean_variance(data, d);
    let (centroids, labels, iterations, best_init) = match config.engine {
        Engine::Fast => {
            let mut best: Option<(Run, usize)> = None;
            for r in 0..config.inits {
                let mut rng = init_rng(config.seed, r);
                let init = kmeans_plusplus(data, d, config.k, &mut rng);
                let run = lloyd_hamerly(data, d, init, tol, config.max_iterations);
                if best.as_ref().is_none_or(|b| run.inertia < b.0.inertia) {
                    best = Some((run, r));
                }
            }
            let (run, r) = best.ok_or_else(|| Error::Input("no initialisation ran".into()))?;
            (run.centroids, run.labels, run.iterations, r)
        }
        Engine::Linfa => {
            let centroids = linfa_kmeans(data, d, config, tol)?;
            let (labels, _) = assign_exact(data, d, &centroids);
            (centroids, labels, 0, 0)
        }
    };
    let mut counts = vec![0u64; config.k];
    for &l in &labels {
        counts[l as usize] += 1;
    }
    let inertia = inertia_of(data, d, &centroids, &labels);
    Ok(Clustering {
        centroids,
        labels,
        counts,
        inertia,
        iterations,
        best_init,
    })
}

/// Sum over points of the squared distance (f64) to the centre of its label.
pub fn inertia_of(data: &[f32], d: usize, centroids: &[f64], labels: &[u32]) -> f64 {
    data.par_chunks(CHUNK * d)
        .zip(labels.par_chunks(CHUNK))
        .map(|(rows, ls)| {
            let mut s = 0.0f64;
            for (x, &l) in rows.chunks_exact(d).zip(ls) {
                let c = &centroids[l as usize * d..(l as usize + 1) * d];
                s += x
                    .iter()
                    .zip(c)
                    .map(|(&a, &b)| (a as f64 - b).powi(2))
                    .sum::<f64>();
            }
            s
        })
        .sum()
}

fn check_config(config: &KMeansConfig, n: usize) -> Result<()> {
    if config.k == 0 {
        return Err(Error::usage("--k must be at least 1".into()));
    }
    if config.inits == 0 {
        return Err(Error::usage("--inits must be at least 1".into()));
    }
    if !(config.tolerance > 0.0 && config.tolerance.is_finite()) {
        return Err(Error::usage(format!(
            "--tolerance {} must be > 0",
            config.tolerance
        )));
    }
    if config.max_iterations == 0 {
        return Err(Error::usage("--max-iterations must be at least 1".into()));
    }
    if n == 0 {
        return Err(Error::Input("no points to cluster".into()));
    }
    if config.k > n {
        return Err(Error::Input(format!(
            "k = {} is larger than the number of windows ({n})",
            config.k
        )));
    }
    Ok(())
}

/// The generator of initialisation `r` of `seed` (a SplitMix64 mix of the two).
pub fn init_rng(seed: u64, r: usize) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(splitmix(seed ^ splitmix(r as u64 + 1)))
}

/// SplitMix64 finaliser.
pub(crate) fn splitmix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Mean over the d features of their variance (f64, two passes).
pub fn mean_variance(data: &[f32], d: usize) -> f64 {
    let n = data.len() / d;
    if n == 0 {
        return 0.0;
    }
    let sums = par_column_sums(data, d, |x, _| x);
    let means: Vec<f64> = sums.iter().map(|s| s / n as f64).collect();
    let sq = par_column_sums(data, d, |x, j| (x - means[j]) * (x - means[j]));
    sq.iter().sum::<f64>() / (n as f64 * d as f64)
}

fn par_column_sums(data: &[f32], d: usize, f: impl Fn(f64, usize) -> f64 + Sync) -> Vec<f64> {
    data.par_chunks(CHUNK * d)
        .fold(
            || vec![0.0f64; d],
            |mut acc, rows| {
                for row in rows.chunks_exact(d) {
                    for (j, &x) in row.iter().enumerate() {
                        acc[j] += f(x as f64, j);
                    }
                }
                acc
            },
        )
        .reduce(|| vec![0.0f64; d], add_vecs)
}

fn add_vecs(mut a: Vec<f64>, b: Vec<f64>) -> Vec<f64> {
    for (x, y) in a.iter_mut().zip(&b) {
        *x += y;
    }
    a
}

/// Points per parallel task.
const CHUNK: usize = 2048;

/// Squared Euclidean distance in f32 with eight independent accumulators (vectorised).
#[inline(always)]
fn sqdist(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let ca = a.chunks_exact(8);
    let cb = b.chunks_exact(8);
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for l in 0..8 {
            let t = x[l] - y[l];
            acc[l] += t * t;
        }
    }
    let mut s = 0.0;
    for (x, y) in ra.iter().zip(rb) {
        let t = x - y;
        s += t * t;
    }
    s + ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7]))
}

/// sklearn's greedy k-means++: the first centre uniformly at random, then each next one the
/// best (lowest resulting potential) of `2 + ln k` candidates drawn with probability
/// proportional to the squared distance to the nearest chosen centre. Returns [k, d] f64.
pub fn kmeans_plusplus(data: &[f32], d: usize, k: usize, rng: &mut ChaCha8Rng) -> Vec<f64> {
    let n = data.len() / d;
    let trials = 2 + (k as f64).ln() as usize;
    let mut centers: Vec<f32> = Vec::with_capacity(k * d);
    let first = rng.random_range(0..n);
    centers.extend_from_slice(&data[first * d..(first + 1) * d]);
    let c0 = &centers[..d];
    let mut closest: Vec<f32> = data.par_chunks(d).map(|x| sqdist(x, c0)).collect();
    let mut cumsum = vec![0.0f64; n];
    for _ in 1..k {
        let mut total = 0.0f64;
        for (c, &v) in cumsum.iter_mut().zip(&closest) {
            total += v as f64;
            *c = total;
        }
        let candidates: Vec<usize> = (0..trials)
            .map(|_| {
                let target = rng.random::<f64>() * total;
                cumsum.partition_point(|&c| c <= target).min(n - 1)
            })
            .collect();
        let cand: Vec<&[f32]> = candidates
            .iter()
            .map(|&i| &data[i * d..(i + 1) * d])
            .collect();
        let pots = data
            .par_chunks(CHUNK * d)
            .zip(closest.par_chunks(CHUNK))
            .fold(
                || vec![0.0f64; trials],
                |mut acc, (rows, cl)| {
                    for (x, &c) in rows.chunks_exact(d).zip(cl) {
                        for (a, cv) in acc.iter_mut().zip(&cand) {
                            *a += sqdist(x, cv).min(c) as f64;
                        }
                    }
                    acc
                },
            )
            .reduce(|| vec![0.0f64; trials], add_vecs);
        let mut best = 0;
        for (t, p) in pots.iter().enumerate() {
            if *p < pots[best] {
                best = t;
            }
        }
        let chosen = cand[best];
        closest
            .par_chunks_mut(CHUNK)
            .zip(data.par_chunks(CHUNK * d))
            .for_each(|(cl, rows)| {
                for (c, x) in cl.iter_mut().zip(rows.chunks_exact(d)) {
                    *c = c.min(sqdist(x, chosen));
                }
            });
        centers.extend_from_slice(chosen);
    }
    centers.iter().map(|&v| v as f64).collect()
}

struct Run {
    centroids: Vec<f64>,
    labels: Vec<u32>,
    inertia: f64,
    iterations: usize,
}

/// The nearest and second-nearest distance (not squared) of `x` among `centers` [k, d].
#[inline]
fn nearest_two(x: &[f32], centers: &[f32], d: usize) -> (u32, f32, f32) {
    let (mut best, mut b1, mut b2) = (0u32, f32::INFINITY, f32::INFINITY);
    for (j, c) in centers.chunks_exact(d).enumerate() {
        let s = sqdist(x, c);
        if s < b1 {
            b2 = b1;
            b1 = s;
            best = j as u32;
        } else if s < b2 {
            b2 = s;
        }
    }
    (best, b1.sqrt(), b2.sqrt())
}

/// Exact Lloyd iterations from `init`, with Hamerly's upper / lower bounds to skip points whose
/// nearest centre provably did not change. An empty cluster keeps its centre.
fn lloyd_hamerly(data: &[f32], d: usize, init: Vec<f64>, tol: f64, max_iterations: usize) -> Run {
    let n = data.len() / d;
    let k = init.len() / d;
    let mut centroids = init;
    let mut cf: Vec<f32> = centroids.iter().map(|&v| v as f32).collect();
    let mut labels = vec![0u32; n];
    let mut upper = vec![0.0f32; n];
    let mut lower = vec![0.0f32; n];
    labels
        .par_chunks_mut(CHUNK)
        .zip(upper.par_chunks_mut(CHUNK))
        .zip(lower.par_chunks_mut(CHUNK))
        .zip(data.par_chunks(CHUNK * d))
        .for_each(|(((l, u), lo), rows)| {
            for (i, x) in rows.chunks_exact(d).enumerate() {
                let (b, d1, d2) = nearest_two(x, &cf, d);
                l[i] = b;
                u[i] = d1;
                lo[i] = d2;
            }
        });
    // Bounds are widened by this relative slack so f32 rounding never lets a wrong skip through.
    const SLACK: f32 = 1e-5;
    let mut iterations = 0;
    while iterations < max_iterations {
        iterations += 1;
        // M-step: means of the members (f64); an empty cluster keeps its centre.
        let (sums, counts) = data
            .par_chunks(CHUNK * d)
            .zip(labels.par_chunks(CHUNK))
            .fold(
                || (vec![0.0f64; k * d], vec![0u64; k]),
                |(mut s, mut c), (rows, ls)| {
                    for (x, &l) in rows.chunks_exact(d).zip(ls) {
                        let l = l as usize;
                        c[l] += 1;
                        for (a, &v) in s[l * d..(l + 1) * d].iter_mut().zip(x) {
                            *a += v as f64;
                        }
                    }
                    (s, c)
                },
            )
            .reduce(
                || (vec![0.0f64; k * d], vec![0u64; k]),
                |(s1, mut c1), (s2, c2)| {
                    for (a, b) in c1.iter_mut().zip(&c2) {
                        *a += b;
                    }
                    (add_vecs(s1, s2), c1)
                },
            );
        let mut shift = vec![0.0f64; k];
        for j in 0..k {
            if counts[j] == 0 {
                continue;
            }
            let mut s2 = 0.0;
            for t in 0..d {
                let new = sums[j * d + t] / counts[j] as f64;
                s2 += (new - centroids[j * d + t]).powi(2);
                centroids[j * d + t] = new;
            }
            shift[j] = s2.sqrt();
        }
        let shift_total: f64 = shift.iter().map(|s| s * s).sum();
        cf = centroids.iter().map(|&v| v as f32).collect();
        let (mut m1, mut m1j, mut m2) = (0.0f64, usize::MAX, 0.0f64);
        for (j, &s) in shift.iter().enumerate() {
            if s > m1 {
                m2 = m1;
                m1 = s;
                m1j = j;
            } else if s > m2 {
                m2 = s;
            }
        }
        // Half the distance of each centre to its nearest other centre.
        let half: Vec<f32> = (0..k)
            .into_par_iter()
            .map(|j| {
                let cj = &cf[j * d..(j + 1) * d];
                let mut m = f32::INFINITY;
                for (o, co) in cf.chunks_exact(d).enumerate() {
                    if o != j {
                        m = m.min(sqdist(cj, co));
                    }
                }
                0.5 * m.sqrt()
            })
            .collect();
        // E-step with the bounds moved by the shifts.
        let changed: u64 = labels
            .par_chunks_mut(CHUNK)
            .zip(upper.par_chunks_mut(CHUNK))
            .zip(lower.par_chunks_mut(CHUNK))
            .zip(data.par_chunks(CHUNK * d))
            .map(|(((l, u), lo), rows)| {
                let mut changed = 0u64;
                for (i, x) in rows.chunks_exact(d).enumerate() {
                    let a = l[i] as usize;
                    u[i] = ((u[i] as f64 + shift[a]) as f32) * (1.0 + SLACK);
                    let other = if a == m1j { m2 } else { m1 };
                    lo[i] = ((lo[i] as f64 - other) as f32) * (1.0 - SLACK);
                    let m = half[a].max(lo[i]);
                    if u[i] <= m {
                        continue;
                    }
                    u[i] = sqdist(x, &cf[a * d..(a + 1) * d]).sqrt() * (1.0 + SLACK);
                    if u[i] <= m {
                        continue;
                    }
                    let (b, d1, d2) = nearest_two(x, &cf, d);
                    if b as usize != a {
                        changed += 1;
                    }
                    l[i] = b;
                    u[i] = d1;
                    lo[i] = d2;
                }
                changed
            })
            .sum();
        // The E-step ran with the current centres: the labels are consistent with them.
        if changed == 0 || shift_total <= tol {
            break;
        }
    }
    let inertia = inertia_of(data, d, &centroids, &labels);
    Run {
        centroids,
        labels,
        inertia,
        iterations,
    }
}

/// Nearest centre of every point and the squared distance to it, all in f64.
pub fn assign_exact(data: &[f32], d: usize, centroids: &[f64]) -> (Vec<u32>, Vec<f64>) {
    data.par_chunks(d)
        .map(|x| {
            let (mut best, mut bd) = (0u32, f64::INFINITY);
            for (j, c) in centroids.chunks_exact(d).enumerate() {
                let s: f64 = x.iter().zip(c).map(|(&a, &b)| (a as f64 - b).powi(2)).sum();
                if s < bd {
                    bd = s;
                    best = j as u32;
                }
            }
            (best, bd)
        })
        .unzip()
}

fn linfa_kmeans(data: &[f32], d: usize, config: &KMeansConfig, tol: f64) -> Result<Vec<f64>> {
    use linfa::prelude::*;
    use linfa_clustering::{KMeans, KMeansInit};
    use rand_xoshiro::Xoshiro256Plus;
    use rand_xoshiro::rand_core::SeedableRng as _;
    let n = data.len() / d;
    let records = ndarray::Array2::from_shape_vec((n, d), data.iter().map(|&v| v as f64).collect())
        .map_err(|e| crate::Error::Linfa(e.to_string()))?;
    let dataset = DatasetBase::from(records);
    // linfa stops when the Frobenius norm (not squared) of the centre shift is below its
    // tolerance: the square root of the shared squared-shift threshold.
    let model = KMeans::params_with_rng(config.k, Xoshiro256Plus::seed_from_u64(config.seed))
        .n_runs(config.inits)
        .tolerance(tol.sqrt().max(f64::MIN_POSITIVE))
        .max_n_iterations(config.max_iterations as u64)
        .init_method(KMeansInit::KMeansPlusPlus)
        .fit(&dataset)
        .map_err(|e| crate::Error::Linfa(e.to_string()))?;
    Ok(model.centroids().iter().copied().collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg(k: usize, engine: Engine) -> KMeansConfig {
        KMeansConfig {
            k,
            inits: 3,
            engine,
            ..KMeansConfig::default()
        }
    }

    #[test]
    fn two_pairs_on_a_line() {
        // Points 0, 1, 10, 11 (d = 1): centres 0.5 and 10.5, inertia 4 * 0.25 = 1.
        let data = [0.0f32, 1.0, 10.0, 11.0];
        for engine in [Engine::Fast, Engine::Linfa] {
            let c = kmeans(&data, 1, &cfg(2, engine)).unwrap();
            let mut cs = c.centroids.clone();
            cs.sort_by(f64::total_cmp);
            if engine == Engine::Fast {
                assert_eq!(cs, vec![0.5, 10.5]);
            } else {
                // linfa's update counts the old centre as one more member, so it approaches the
                // means geometrically (factor 1/3 here) and stops once a step moves less than
                // sqrt(1e-4 * 25.25) = 0.05: within 0.05 / 2 of them.
                assert!(
                    (cs[0] - 0.5).abs() < 0.025 && (cs[1] - 10.5).abs() < 0.025,
                    "{cs:?}"
                );
            }
            let tol = if engine == Engine::Fast {
                1e-9
            } else {
                4.0 * 0.025f64.powi(2)
            };
            assert!((c.inertia - 1.0).abs() <= tol, "{engine:?}: {}", c.inertia);
            assert_eq!(c.counts, vec![2, 2]);
            assert_eq!(c.labels[0], c.labels[1]);
            assert_ne!(c.labels[1], c.labels[2]);
        }
    }

    #[test]
    fn sqdist_matches_naive_for_odd_lengths() {
        let a: Vec<f32> = (0..53).map(|i| i as f32 * 0.5).collect();
        let b: Vec<f32> = (0..53).map(|i| (i as f32).sin()).collect();
        for len in [1, 7, 8, 9, 50, 53] {
            let naive: f64 = (0..len).map(|i| (a[i] as f64 - b[i] as f64).powi(2)).sum();
            assert!((sqdist(&a[..len], &b[..len]) as f64 - naive).abs() < 1e-4 * naive.max(1.0));
        }
    }

    #[test]
    fn hamerly_matches_plain_lloyd() {
        // Random 3-D data; run Lloyd without bounds by hand from the same init and compare.
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let d = 3;
        let data: Vec<f32> = (0..600 * d).map(|_| rng.random::<f32>() * 10.0).collect();
        let init = kmeans_plusplus(&data, d, 6, &mut init_rng(1, 0));
        let run = lloyd_hamerly(&data, d, init.clone(), 0.0, 50);
        let mut c = init;
        for _ in 0..run.iterations {
            let (labels, _) = assign_exact(&data, d, &c);
            let mut sums = vec![0.0f64; c.len()];
            let mut counts = [0u64; 6];
            for (x, &l) in data.chunks_exact(d).zip(&labels) {
                counts[l as usize] += 1;
                for t in 0..d {
                    sums[l as usize * d + t] += x[t] as f64;
                }
            }
            for j in 0..6 {
                if counts[j] > 0 {
                    for t in 0..d {
                        c[j * d + t] = sums[j * d + t] / counts[j] as f64;
                    }
                }
            }
        }
        for (a, b) in run.centroids.iter().zip(&c) {
            assert!((a - b).abs() < 1e-9, "{a} vs {b}");
        }
    }

    #[test]
    fn bad_settings_are_errors() {
        let data = [0.0f32, 1.0, 2.0];
        let e = kmeans(&data, 1, &cfg(0, Engine::Fast)).unwrap_err();
        assert!(e.is_bad_input() && e.to_string().contains("--k"), "{e}");
        let e = kmeans(&data, 1, &cfg(4, Engine::Fast)).unwrap_err();
        assert_eq!(
            e.to_string(),
            "k = 4 is larger than the number of windows (3)"
        );
    }
}
