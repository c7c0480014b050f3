//! The residual connection and LayerNorm of every block, `LayerNorm(x + branch)` (and
//! `LayerNorm(x + GLU(gate))` for the encoder's blocks), as one operation on Flex with a
//! hand-written backward pass.
//!
//! Why: Burn's autodiff has no LayerNorm of its own and composes it from nine operations
//! (mean, centring, square, mean, add, sqrt, divide, scale, shift), the GLU from two slices, a
//! sigmoid Flex evaluates one element at a time on one thread, and a product, and the residual
//! sum is one more: a dozen full-size tensors per block, forward and backward. Here each row is
//! one pass in cache, and the backward pass keeps only the normalised rows and their inverse
//! standard deviations.
use super::{FlexInput, contiguous, flex_input, flex_tensor, give_grad, take_grad, values};
use burn::nn::LayerNorm;
use burn::prelude::*;
use burn::tensor::DType;
use burn::tensor::activation::glu;
use burn_autodiff::checkpoint::base::Checkpointer;
use burn_autodiff::grads::Gradients;
use burn_autodiff::ops::{Backward, Ops};
use burn_flex::{Flex, FlexTensor};
use rayon::prelude::*;
use std::sync::Arc;

/// `norm.forward(x + branch)` over the last axis (`norm`'s epsilon is `epsilon`, which Burn's
/// `LayerNorm` does not expose). Fused on Flex; composed from Burn's operations elsewhere.
pub fn add_norm<const D: usize>(
    x: Tensor<D>,
    branch: Tensor<D>,
    norm: &LayerNorm,
    epsilon: f64,
) -> Tensor<D> {
    fused(&x, &branch, Branch::Add, norm, epsilon).unwrap_or_else(|| norm.forward(x + branch))
}

/// `norm.forward(x + glu(gate))`, the GLU over the last axis of `gate` (twice `x`'s width:
/// `a * sigmoid(b)` of its two halves). Fused on Flex; composed elsewhere.
pub fn glu_add_norm<const D: usize>(
    x: Tensor<D>,
    gate: Tensor<D>,
    norm: &LayerNorm,
    epsilon: f64,
) -> Tensor<D> {
    fused(&x, &gate, Branch::Glu, norm, epsilon)
        .unwrap_or_else(|| norm.forward(x + glu(gate, D - 1)))
}

/// `norm.forward(x)`: on Flex the fused operation with a zero (untracked) branch, which costs a
/// zeroed buffer where Burn's autodiff composes the norm from nine operations.
pub fn layer_norm<const D: usize>(x: Tensor<D>, norm: &LayerNorm, epsilon: f64) -> Tensor<D> {
    if flex_input(&x).is_none() {
        return norm.forward(x);
    }
    let zero = Tensor::zeros(x.shape(), &x.device());
    add_norm(x, zero, norm, epsilon)
}

/// What is added to the residual before the norm.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Branch {
    /// The branch itself, `[.., W]`.
    Add,
    /// The GLU of the branch, `[.., 2W]`.
    Glu,
}

/// The fused operation, or `None` where it does not apply (another backend, dtype or misfit
/// shapes).
fn fused<const D: usize>(
    x: &Tensor<D>,
    branch: &Tensor<D>,
    kind: Branch,
    norm: &LayerNorm,
    epsilon: f64,
) -> Option<Tensor<D>> {
    let dims = x.dims();
    let w = dims[D - 1];
    let mut branch_dims = dims;
    branch_dims[D - 1] = if kind == Branch::Glu { 2 * w } else { w };
    let gamma = norm.gamma.val();
    let beta = norm.beta.as_ref().map(|b| b.val());
    let fits = branch.dims() == branch_dims
        && gamma.dims() == [w]
        && [x, branch].iter().all(|t| t.dtype() == DType::F32)
        && gamma.dtype() == DType::F32
        && beta.as_ref().is_none_or(|b| b.dtype() == DType::F32);
    if !fits {
        return None;
    }
    let d = Dims {
        rows: dims[..D - 1].iter().product(),
        width: w,
        kind,
        epsilon: epsilon as f32,
    };
    let inputs = (
        flex_input(x),
        flex_input(branch),
        flex_input(&gamma),
        beta.as_ref().map(flex_input),
    );
    let out = match inputs {
        (
            Some(FlexInput::Plain(px)),
            Some(FlexInput::Plain(pb)),
            Some(FlexInput::Plain(pg)),
            beta,
        ) => {
            let beta = match beta {
                None => None,
                Some(Some(FlexInput::Plain(p))) => Some(contiguous(&p)),
                Some(_) => return None,
            };
            let (xc, bc, gc) = (contiguous(&px), contiguous(&pb), contiguous(&pg));
            let f = forward(
                &d,
                values(&xc),
                values(&bc),
                values(&gc),
                beta.as_ref().map(values),
            );
            super::from_plain(flex_tensor(f.out, &dims))
        }
        (
            Some(FlexInput::Tracked(tx)),
            Some(FlexInput::Tracked(tb)),
            Some(FlexInput::Tracked(tg)),
            beta,
        ) => {
            let (xc, bc, gc) = (
                contiguous(tx.primitive()),
                contiguous(tb.primitive()),
                contiguous(tg.primitive()),
            );
            let beta = match beta {
                None => None,
                Some(Some(FlexInput::Tracked(t))) => Some(t),
                Some(_) => return None,
            };
            let beta_values = beta.as_ref().map(|t| contiguous(t.primitive()));
            let f = forward(
                &d,
                values(&xc),
                values(&bc),
                values(&gc),
                beta_values.as_ref().map(values),
            );
            let state = State {
                dims: d,
                normalised: Arc::new(f.normalised),
                inv_std: Arc::new(f.inv_std),
                gamma: gc,
                // The GLU's backward pass needs its input; the plain sum's does not.
                gate: (kind == Branch::Glu).then_some(bc),
                out_dims: dims.to_vec(),
                branch_dims: branch_dims.to_vec(),
            };
            let out = flex_tensor(f.out, &dims);
            match beta {
                Some(tbeta) => super::record(
                    NormBackward,
                    [tx.node(), tb.node(), tg.node(), tbeta.node()],
                    state,
                    out,
                ),
                None => super::record(NormBackward, [tx.node(), tb.node(), tg.node()], state, out),
            }
        }
        _ => return None,
    };
    Some(out)
}

/// The sizes and kind of one call.
#[derive(Clone, Copy, Debug)]
struct Dims {
    /// Rows normalised (every leading index).
    rows: usize,
    /// The normalised axis' width W.
    width: usize,
    kind: Branch,
    epsilon: f32,
}

/// Rows per rayon task (a row of 64 is ~0.5k flops) and per call of a row kernel.
const MIN_ROWS: usize = 128;

/// Rows per block of the gamma and beta gradients' sums, added in block order so that they do
/// not depend on the thread count.
const ROW_BLOCK: usize = 2048;

/// The forward pass's results.
struct Forward {
    out: Vec<f32>,
    /// `(s - mean) / std` of each row's sum `s`, `[rows, W]`.
    normalised: Vec<f32>,
    /// `1 / sqrt(var + eps)` per row.
    inv_std: Vec<f32>,
}

fn forward(d: &Dims, x: &[f32], branch: &[f32], gamma: &[f32], beta: Option<&[f32]>) -> Forward {
    let w = d.width;
    let bw = if d.kind == Branch::Glu { 2 * w } else { w };
    let mut out = super::zeros(d.rows * w);
    let mut normalised = super::zeros(d.rows * w);
    let mut inv_std = vec![0.0; d.rows];
    out.par_chunks_mut(MIN_ROWS * w)
        .zip(normalised.par_chunks_mut(MIN_ROWS * w))
        .zip(inv_std.par_chunks_mut(MIN_ROWS))
        .enumerate()
        .for_each(|(block, ((o, n), is))| {
            let (r0, rows) = (block * MIN_ROWS, is.len());
            forward_rows_simd(
                d,
                [
                    &x[r0 * w..][..rows * w],
                    &branch[r0 * bw..][..rows * bw],
                    gamma,
                ],
                beta,
                o,
                n,
                is,
            )
        });
    Forward {
        out,
        normalised,
        inv_std,
    }
}

super::simd_kernel!(forward_rows_simd(
    d: &Dims,
    inputs: [&[f32]; 3],
    beta: Option<&[f32]>,
    out: &mut [f32],
    normalised: &mut [f32],
    inv_std: &mut [f32],
) => forward_rows);

/// Rows of [`forward`]: `[x, branch, gamma]` -> `out`, `normalised`, `inv_std`.
#[inline(always)]
fn forward_rows(
    d: &Dims,
    [x, branch, gamma]: [&[f32]; 3],
    beta: Option<&[f32]>,
    out: &mut [f32],
    normalised: &mut [f32],
    inv_std: &mut [f32],
) {
    let w = d.width;
    let bw = if d.kind == Branch::Glu { 2 * w } else { w };
    for (r, is) in inv_std.iter_mut().enumerate() {
        let (xr, br) = (&x[r * w..][..w], &branch[r * bw..][..bw]);
        let (o, n) = (&mut out[r * w..][..w], &mut normalised[r * w..][..w]);
        // The sum, held in `n` until it is normalised.
        match d.kind {
            Branch::Add => n.iter_mut().zip(xr.iter().zip(br)).for_each(|(s, (a, b))| {
                *s = a + b;
            }),
            Branch::Glu => {
                let (a, g) = br.split_at(w);
                for k in 0..w {
                    n[k] = xr[k] + a[k] * super::sigmoid(g[k]);
                }
            }
        }
        let mean = super::sum(n) / w as f32;
        n.iter_mut().for_each(|s| *s -= mean);
        let var = super::dot(n, n) / w as f32;
        let inv = 1.0 / (var + d.epsilon).sqrt();
        *is = inv;
        for k in 0..w {
            n[k] *= inv;
            o[k] = n[k] * gamma[k] + beta.map_or(0.0, |b| b[k]);
        }
    }
}

super::simd_kernel!(sum_grad_rows_simd(
    d: &Dims,
    inputs: [&[f32]; 4],
    ds: &mut [f32],
) => sum_grad_rows);

/// Rows of the sum's gradient from `[dout, normalised, gamma, inv_std]`:
/// `inv_std (dn - mean(dn) - n mean(dn n))` with `dn = dout gamma`.
#[inline(always)]
fn sum_grad_rows(d: &Dims, [g, n, gamma, inv_std]: [&[f32]; 4], ds: &mut [f32]) {
    let w = d.width;
    for (r, &inv) in inv_std.iter().enumerate() {
        let (gr, nr, dsr) = (&g[r * w..][..w], &n[r * w..][..w], &mut ds[r * w..][..w]);
        for k in 0..w {
            dsr[k] = gr[k] * gamma[k];
        }
        let mean_dn = super::sum(dsr) / w as f32;
        let mean_dnn = super::dot(dsr, nr) / w as f32;
        for k in 0..w {
            dsr[k] = inv * (dsr[k] - mean_dn - nr[k] * mean_dnn);
        }
    }
}

super::simd_kernel!(glu_grad_rows_simd(
    d: &Dims,
    ds: &[f32],
    gate: &[f32],
    out: &mut [f32],
) => glu_grad_rows);

/// Rows of [`glu_grad`].
#[inline(always)]
fn glu_grad_rows(d: &Dims, ds: &[f32], gate: &[f32], out: &mut [f32]) {
    let w = d.width;
    for (r, o) in out.chunks_exact_mut(2 * w).enumerate() {
        let (a, b) = gate[r * 2 * w..][..2 * w].split_at(w);
        let dsr = &ds[r * w..][..w];
        let (da, db) = o.split_at_mut(w);
        for k in 0..w {
            let s = super::sigmoid(b[k]);
            da[k] = dsr[k] * s;
            db[k] = dsr[k] * a[k] * s * (1.0 - s);
        }
    }
}

super::simd_kernel!(shift_grads_simd(
    d: &Dims,
    dout: &[f32],
    n: &[f32],
    dg: &mut [f32],
    db: &mut [f32],
) => shift_grads);

/// Adds `Σ dout n` into `dg` and `Σ dout` into `db` over the rows of `dout` and `n`.
#[inline(always)]
fn shift_grads(d: &Dims, dout: &[f32], n: &[f32], dg: &mut [f32], db: &mut [f32]) {
    let w = d.width;
    for (gr, nr) in dout.chunks_exact(w).zip(n.chunks_exact(w)) {
        for k in 0..w {
            dg[k] += gr[k] * nr[k];
            db[k] += gr[k];
        }
    }
}

/// What the backward pass needs.
#[derive(Clone, Debug)]
struct State {
    dims: Dims,
    normalised: Arc<Vec<f32>>,
    inv_std: Arc<Vec<f32>>,
    gamma: FlexTensor,
    /// The GLU's input, `[rows, 2W]` (GLU only).
    gate: Option<FlexTensor>,
    out_dims: Vec<usize>,
    branch_dims: Vec<usize>,
}

/// The backward pass of [`add_norm`] and [`glu_add_norm`]: parents x, branch, gamma and (with
/// 4 parents) beta.
#[derive(Debug)]
struct NormBackward;

impl<const N: usize> Backward<Flex, N> for NormBackward {
    type State = State;

    fn backward(self, ops: Ops<State, N>, grads: &mut Gradients, _: &mut Checkpointer) {
        let st = &ops.state;
        let d = st.dims;
        let w = d.width;
        let need = |i: usize| ops.parents.get(i).is_some_and(Option::is_some);
        let dout = take_grad(grads, &ops);
        let g = values(&dout);
        let (n, inv_std, gamma) = (&st.normalised[..], &st.inv_std[..], values(&st.gamma));
        if need(0) || need(1) {
            // d(sum) of each row: inv_std (dn - mean(dn) - n mean(dn n)), dn = dout gamma.
            let mut ds = super::zeros(d.rows * w);
            ds.par_chunks_mut(MIN_ROWS * w)
                .enumerate()
                .for_each(|(block, dsb)| {
                    let (r0, rows) = (block * MIN_ROWS, dsb.len() / w);
                    let block_inputs = [
                        &g[r0 * w..][..rows * w],
                        &n[r0 * w..][..rows * w],
                        gamma,
                        &inv_std[r0..][..rows],
                    ];
                    sum_grad_rows_simd(&d, block_inputs, dsb)
                });
            if need(1) {
                let branch_grad = match (&st.gate, d.kind) {
                    (Some(gate), Branch::Glu) => glu_grad(&d, &ds, values(gate)),
                    // The sum's gradient is the same for both terms: copied where x needs it too.
                    _ if need(0) => ds.clone(),
                    _ => std::mem::take(&mut ds),
                };
                give_grad(grads, &ops, 1, flex_tensor(branch_grad, &st.branch_dims));
            }
            if need(0) {
                give_grad(grads, &ops, 0, flex_tensor(ds, &st.out_dims));
            }
        }
        let need_beta = N == 4 && need(3);
        if need(2) || need_beta {
            let (dgamma, dbeta) = scale_and_shift_grads(&d, g, n);
            if need(2) {
                give_grad(grads, &ops, 2, flex_tensor(dgamma, &[w]));
            }
            if need_beta {
                give_grad(grads, &ops, 3, flex_tensor(dbeta, &[w]));
            }
        }
    }
}

/// The GLU input's gradient `[rows, 2W]` from the sum's `ds`: `d a = ds sigmoid(b)`,
/// `d b = ds a sigmoid(b) (1 - sigmoid(b))`.
fn glu_grad(d: &Dims, ds: &[f32], gate: &[f32]) -> Vec<f32> {
    let w = d.width;
    let mut out = super::zeros(d.rows * 2 * w);
    out.par_chunks_mut(MIN_ROWS * 2 * w)
        .enumerate()
        .for_each(|(block, o)| {
            let (r0, rows) = (block * MIN_ROWS, o.len() / (2 * w));
            glu_grad_rows_simd(
                d,
                &ds[r0 * w..][..rows * w],
                &gate[r0 * 2 * w..][..rows * 2 * w],
                o,
            )
        });
    out
}

/// `dgamma = Σ dout n` and `dbeta = Σ dout` over the rows: partial sums over blocks of
/// [`ROW_BLOCK`] rows on rayon's threads, added in block order.
fn scale_and_shift_grads(d: &Dims, dout: &[f32], n: &[f32]) -> (Vec<f32>, Vec<f32>) {
    let w = d.width;
    super::sum_row_blocks(d.rows, ROW_BLOCK, |r0, r1| {
        let (mut dg, mut db) = (vec![0.0_f32; w], vec![0.0_f32; w]);
        let (gb, nb) = (&dout[r0 * w..r1 * w], &n[r0 * w..r1 * w]);
        shift_grads_simd(d, gb, nb, &mut dg, &mut db);
        (dg, db)
    })
}

// The kernels' own tests compare them with their composed twins: they need the kernels.
#[cfg(all(test, feature = "fused"))]
mod tests {
    use super::*;
    use burn::module::Param;
    use burn::nn::LayerNormConfig;

    use crate::test_support::max_diff;

    /// Values and gradients (x, branch, gamma, beta) against the composed path, for both
    /// kinds, a row count spanning several gradient blocks, with and without beta, and with
    /// the residual untracked.
    #[test]
    fn fused_norms_match_burns_layer_norm() {
        let device = Device::flex().autodiff();
        device.seed(11);
        let normal = burn::tensor::Distribution::Normal(0.0, 1.5);
        let eps = 1e-5;
        for (rows, w, kind, bias, x_tracked) in [
            (7, 5, Branch::Add, true, true),
            (2 * ROW_BLOCK + 9, 64, Branch::Glu, true, true),
            (300, 64, Branch::Add, false, true),
            (ROW_BLOCK + 3, 16, Branch::Glu, true, false),
        ] {
            let mut norm = LayerNormConfig::new(w)
                .with_epsilon(eps)
                .with_bias(bias)
                .init(&device);
            // Non-trivial scale and shift, so that their gradients and uses are checked.
            norm.gamma = Param::from_tensor(Tensor::random([w], normal, &device));
            if bias {
                norm.beta = Some(Param::from_tensor(Tensor::random([w], normal, &device)));
            }
            let x = Tensor::<3>::random([rows, 1, w], normal, &device);
            let x = if x_tracked { x.require_grad() } else { x };
            let bw = if kind == Branch::Glu { 2 * w } else { w };
            let br = Tensor::<3>::random([rows, 1, bw], normal, &device).require_grad();
            let r = Tensor::<3>::random([rows, 1, w], normal, &device);
            let (ours, theirs) = match kind {
                Branch::Add => (
                    add_norm(x.clone(), br.clone(), &norm, eps),
                    norm.forward(x.clone() + br.clone()),
                ),
                Branch::Glu => (
                    glu_add_norm(x.clone(), br.clone(), &norm, eps),
                    norm.forward(x.clone() + glu(br.clone(), 2)),
                ),
            };
            assert!(
                max_diff(ours.clone(), theirs.clone()) < 2e-5,
                "values {rows}x{w}"
            );
            let go = (ours * r.clone()).sum().backward();
            let gt = (theirs * r).sum().backward();
            let db = max_diff(br.grad(&go).unwrap(), br.grad(&gt).unwrap());
            assert!(db < 2e-4, "d branch {rows}x{w} {kind:?}: {db}");
            if x_tracked {
                let dx = max_diff(x.grad(&go).unwrap(), x.grad(&gt).unwrap());
                assert!(dx < 2e-4, "dx {rows}x{w}: {dx}");
            } else {
                assert!(x.grad(&go).is_none());
            }
            let tol = 1e-4 * (rows as f32).sqrt();
            let gamma = norm.gamma.val();
            let dg = max_diff(gamma.grad(&go).unwrap(), gamma.grad(&gt).unwrap());
            assert!(dg < tol, "dgamma {rows}x{w}: {dg}");
            if let Some(beta) = norm.beta.as_ref().map(|b| b.val()) {
                let dbeta = max_diff(beta.grad(&go).unwrap(), beta.grad(&gt).unwrap());
                assert!(dbeta < tol, "dbeta {rows}x{w}: {dbeta}");
            }
        }
        // The plain norm (a zero branch): values and gradients.
        let norm = LayerNormConfig::new(64).init(&device);
        let x = Tensor::<2>::random([33, 64], normal, &device).require_grad();
        let r = Tensor::<2>::random([33, 64], normal, &device);
        let (ours, theirs) = (layer_norm(x.clone(), &norm, eps), norm.forward(x.clone()));
        assert!(max_diff(ours.clone(), theirs.clone()) < 2e-5);
        let go = (ours * r.clone()).sum().backward();
        let gt = (theirs * r).sum().backward();
        assert!(max_diff(x.grad(&go).unwrap(), x.grad(&gt).unwrap()) < 2e-4);
        let gamma = norm.gamma.val();
        assert!(max_diff(gamma.grad(&go).unwrap(), gamma.grad(&gt).unwrap()) < 1e-3);
        // Plain Flex (inference) takes the same forward.
        let plain = Device::flex();
        let norm = LayerNormConfig::new(8).init(&plain);
        let x = Tensor::<2>::random([9, 8], normal, &plain);
        let g = Tensor::<2>::random([9, 16], normal, &plain);
        let diff = max_diff(
            glu_add_norm(x.clone(), g.clone(), &norm, 1e-5),
            norm.forward(x + glu(g, 1)),
        );
        assert!(diff < 2e-5, "{diff}");
    }
}
