//! A dense layer `x W + b` over rows as one operation on Flex, with its products as direct
//! `gemm` calls into buffers of our own.
//!
//! Why: Flex allocates every matrix product's output as a zeroed byte vector that it then
//! copies into a 16-byte-aligned buffer (`Bytes::from_bytes_vec`), adds the bias as a second
//! broadcast operation, and in the backward pass allocates the same way for `dy Wᵀ` and
//! `xᵀ dy` and reduces the bias gradient as a third. On the model's layers (up to 60k rows of
//! 64) those copies and passes cost about as much as the products. Here the output is
//! pre-filled with the bias and the product accumulates onto it; the weight and bias gradients
//! are summed over fixed blocks of rows (so they do not depend on the thread count).
use super::{FlexInput, contiguous, flex_input, flex_tensor, give_grad, take_grad, values};
use burn::prelude::*;
use burn::tensor::DType;
use burn_autodiff::checkpoint::base::Checkpointer;
use burn_autodiff::grads::Gradients;
use burn_autodiff::ops::{Backward, Ops};
use burn_flex::{Flex, FlexTensor};

/// `x W + b` for `x` `[M, K]`, `weight` `[K, N]` (Burn's `Linear` layout), `bias` `[N]` ->
/// `[M, N]`: the maths of `burn::tensor::module::linear`. One fused operation on Flex (with
/// or without autodiff); the composed product and broadcast add elsewhere.
pub fn linear(x: Tensor<2>, weight: Tensor<2>, bias: Option<Tensor<1>>) -> Tensor<2> {
    fused(x, weight, bias, false)
}

/// `relu(x W + b)`, as [`linear`] followed by `burn::tensor::activation::relu`, with the ReLU
/// applied to each block of the product while in cache and its mask applied to the gradient in
/// the same backward pass (no separate ReLU operations).
pub fn linear_relu(x: Tensor<2>, weight: Tensor<2>, bias: Option<Tensor<1>>) -> Tensor<2> {
    fused(x, weight, bias, true)
}

/// [`linear`] or [`linear_relu`] (`relu`) as one operation on Flex, composed elsewhere.
fn fused(x: Tensor<2>, weight: Tensor<2>, bias: Option<Tensor<1>>, relu: bool) -> Tensor<2> {
    let ([m, k], [k2, n]) = (x.dims(), weight.dims());
    let fits = k == k2
        && bias.as_ref().is_none_or(|b| b.dims() == [n])
        && x.dtype() == DType::F32
        && weight.dtype() == DType::F32
        && bias.as_ref().is_none_or(|b| b.dtype() == DType::F32);
    let dims = Dims { m, k, n };
    let inputs = (
        fits.then(|| flex_input(&x)).flatten(),
        flex_input(&weight),
        bias.as_ref().map(flex_input),
    );
    let forward = |x: &FlexTensor, w: &FlexTensor, b: Option<&FlexTensor>| {
        forward(dims, values(x), values(w), b.map(values), relu)
    };
    match inputs {
        (Some(FlexInput::Plain(px)), Some(FlexInput::Plain(pw)), None) => {
            super::from_plain(forward(&contiguous(&px), &contiguous(&pw), None))
        }
        (
            Some(FlexInput::Plain(px)),
            Some(FlexInput::Plain(pw)),
            Some(Some(FlexInput::Plain(pb))),
        ) => super::from_plain(forward(
            &contiguous(&px),
            &contiguous(&pw),
            Some(&contiguous(&pb)),
        )),
        (Some(FlexInput::Tracked(tx)), Some(FlexInput::Tracked(tw)), None) => {
            let (xc, wc) = (contiguous(tx.primitive()), contiguous(tw.primitive()));
            let out = forward(&xc, &wc, None);
            let state = State::new(xc, wc, dims, relu, &out);
            super::record(DenseBackward, [tx.node(), tw.node()], state, out)
        }
        (
            Some(FlexInput::Tracked(tx)),
            Some(FlexInput::Tracked(tw)),
            Some(Some(FlexInput::Tracked(tb))),
        ) => {
            let (xc, wc) = (contiguous(tx.primitive()), contiguous(tw.primitive()));
            let out = forward(&xc, &wc, Some(&contiguous(tb.primitive())));
            let state = State::new(xc, wc, dims, relu, &out);
            super::record(DenseBackward, [tx.node(), tw.node(), tb.node()], state, out)
        }
        // Other backends, dtypes or misfit shapes (reported by Burn as usual).
        _ if relu => linear_relu_composed(x, weight, bias),
        _ => linear_composed(x, weight, bias),
    }
}

/// [`linear`] composed from Burn's operations: the path of every non-Flex backend, and the
/// tests' reference.
pub fn linear_composed(x: Tensor<2>, weight: Tensor<2>, bias: Option<Tensor<1>>) -> Tensor<2> {
    let y = x.matmul(weight);
    match bias {
        Some(b) => y + b.unsqueeze_dim::<2>(0),
        None => y,
    }
}

/// [`linear_relu`] composed from Burn's operations.
pub fn linear_relu_composed(x: Tensor<2>, weight: Tensor<2>, bias: Option<Tensor<1>>) -> Tensor<2> {
    burn::tensor::activation::relu(linear_composed(x, weight, bias))
}

/// The sizes of one call: `x` `[m, k]`, `W` `[k, n]`.
#[derive(Clone, Copy, Debug)]
struct Dims {
    m: usize,
    k: usize,
    n: usize,
}

/// Rows per block of the weight and bias gradients' sums: each block's partial product is one
/// task, and the partials are added in block order.
const ROW_BLOCK: usize = 2048;

/// Products of at least this many multiply-adds run on rayon's threads inside `gemm` (Flex's
/// threshold).
const PARALLEL_THRESHOLD: usize = 192 * 192 * 192;

/// `gemm`'s threading for an `m x k` by `k x n` product.
pub(crate) fn parallelism(m: usize, n: usize, k: usize) -> gemm::Parallelism {
    if m.saturating_mul(n).saturating_mul(k) >= PARALLEL_THRESHOLD {
        gemm::Parallelism::Rayon(0)
    } else {
        gemm::Parallelism::None
    }
}

/// A strided operand of [`product`]: values, column stride, row stride (in elements).
pub(crate) type Operand<'a> = (&'a [f32], isize, isize);

/// `dst` `[m, n]` (row-major) = (`dst` if `accumulate`) + `lhs` `[m, k]` x `rhs` `[k, n]`.
pub(crate) fn product(
    [m, n, k]: [usize; 3],
    dst: &mut [f32],
    accumulate: bool,
    lhs: Operand<'_>,
    rhs: Operand<'_>,
    parallelism: gemm::Parallelism,
) {
    product_rows([m, n, k], (dst, n), accumulate, lhs, rhs, parallelism)
}

/// [`product`] into `m` rows of `n` that lie `dst_rs` apart in `dst` (one head's columns of a
/// `[m, H * n]` matrix, say).
pub(crate) fn product_rows(
    [m, n, k]: [usize; 3],
    (dst, dst_rs): (&mut [f32], usize),
    accumulate: bool,
    (lhs, lhs_cs, lhs_rs): Operand<'_>,
    (rhs, rhs_cs, rhs_rs): Operand<'_>,
    parallelism: gemm::Parallelism,
) {
    if m == 0 || n == 0 {
        return;
    }
    // The last element each operand's strides reach lies inside its slice.
    let last = |rows: usize, cols: usize, cs: isize, rs: isize| {
        ((rows - 1) as isize * rs + (cols - 1) as isize * cs) as usize
    };
    assert!(dst_rs >= n && (m - 1) * dst_rs + n <= dst.len());
    if k == 0 {
        if !accumulate {
            dst.chunks_mut(dst_rs)
                .take(m)
                .for_each(|row| row[..n].fill(0.0));
        }
        return;
    }
    assert!(last(m, k, lhs_cs, lhs_rs) < lhs.len() && last(k, n, rhs_cs, rhs_rs) < rhs.len());
    // SAFETY: every index the strides reach lies inside its slice (checked just above), and
    // `dst` does not alias the operands (it is borrowed mutably).
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            dst_rs as isize,
            accumulate,
            lhs.as_ptr(),
            lhs_cs,
            lhs_rs,
            rhs.as_ptr(),
            rhs_cs,
            rhs_rs,
            1.0,
            1.0,
            false,
            false,
            false,
            parallelism,
        );
    }
}

/// Rows per task of the forward product and of `dx`: the block is pre-filled (bias or zeros)
/// and multiplied in one task, while in cache (see [`super::par_row_blocks`]).
const PRODUCT_BLOCK: usize = 256;

/// `x W + b` (then the ReLU where `relu`) into a new `[m, n]` tensor.
fn forward(d: Dims, x: &[f32], w: &[f32], bias: Option<&[f32]>, relu: bool) -> FlexTensor {
    let out = super::par_row_blocks(d.m, d.n, PRODUCT_BLOCK, bias, |r0, out| {
        let rows = out.len() / d.n;
        product(
            [rows, d.n, d.k],
            out,
            bias.is_some(),
            (&x[r0 * d.k..], 1, d.k as isize),
            (w, 1, d.n as isize),
            gemm::Parallelism::None,
        );
        if relu {
            // Flex's ReLU: NaN passed through, everything not above 0 (-0 too) to 0.
            out.iter_mut().for_each(|y| {
                if !(y.is_nan() || *y > 0.0) {
                    *y = 0.0
                }
            });
        }
    });
    flex_tensor(out, &[d.m, d.n])
}

/// What the backward pass needs: the (contiguous) input and weight, and the output where a
/// ReLU follows the product (its mask).
#[derive(Clone, Debug)]
struct State {
    x: FlexTensor,
    w: FlexTensor,
    dims: Dims,
    relu_out: Option<FlexTensor>,
}

impl State {
    fn new(x: FlexTensor, w: FlexTensor, dims: Dims, relu: bool, out: &FlexTensor) -> Self {
        let relu_out = relu.then(|| out.clone());
        Self {
            x,
            w,
            dims,
            relu_out,
        }
    }
}

/// The backward pass of [`linear`] on Flex, with (3 parents) or without (2) a bias.
#[derive(Debug)]
struct DenseBackward;

impl<const N: usize> Backward<Flex, N> for DenseBackward {
    type State = State;

    fn backward(self, ops: Ops<State, N>, grads: &mut Gradients, _: &mut Checkpointer) {
        let State {
            x,
            w,
            dims: d,
            relu_out,
        } = &ops.state;
        let dy = take_grad(grads, &ops);
        // Through the ReLU first: the gradient is zero where its output is (Burn's mask).
        let masked = relu_out.as_ref().map(|y| {
            let (dy, y) = (values(&dy), values(y));
            super::par_row_blocks(dy.len(), 1, PRODUCT_BLOCK * d.n.max(1), None, |i0, g| {
                g.iter_mut()
                    .zip(&dy[i0..])
                    .zip(&y[i0..])
                    .for_each(|((g, &dy), &y)| *g = if y <= 0.0 { 0.0 } else { dy })
            })
        });
        let g = masked.as_deref().unwrap_or(values(&dy));
        let need = |i: usize| ops.parents.get(i).is_some_and(Option::is_some);
        if need(0) {
            // dx = dy Wᵀ: Wᵀ is W read with its strides swapped.
            let w = values(w);
            let dx = super::par_row_blocks(d.m, d.k, PRODUCT_BLOCK, None, |r0, dx| {
                product(
                    [dx.len() / d.k, d.k, d.n],
                    dx,
                    false,
                    (&g[r0 * d.n..], 1, d.n as isize),
                    (w, d.n as isize, 1),
                    gemm::Parallelism::None,
                );
            });
            give_grad(grads, &ops, 0, flex_tensor(dx, &[d.m, d.k]));
        }
        let (need_w, need_b) = (need(1), N == 3 && need(2));
        if need_w || need_b {
            let (dw, db) = weight_and_bias_grads(*d, values(x), g, need_w, need_b);
            if need_w {
                give_grad(grads, &ops, 1, flex_tensor(dw, &[d.k, d.n]));
            }
            if need_b {
                give_grad(grads, &ops, 2, flex_tensor(db, &[d.n]));
            }
        }
    }
}

/// `dW = xᵀ dy` `[k, n]` and `db` = the column sums of `dy` `[n]` (each empty where not
/// wanted): partial sums over blocks of [`ROW_BLOCK`] rows on rayon's threads, added in block
/// order. `gemm` alone would split only the small `k x n` output, not the long row sum.
fn weight_and_bias_grads(
    d: Dims,
    x: &[f32],
    dy: &[f32],
    need_w: bool,
    need_b: bool,
) -> (Vec<f32>, Vec<f32>) {
    super::sum_row_blocks(d.m, ROW_BLOCK, |r0, r1| {
        let rows = r1 - r0;
        let (xb, gb) = (&x[r0 * d.k..r1 * d.k], &dy[r0 * d.n..r1 * d.n]);
        let mut dw = Vec::new();
        if need_w {
            dw = vec![0.0; d.k * d.n];
            // xᵀ is x read with its strides swapped.
            product(
                [d.k, d.n, rows],
                &mut dw,
                false,
                (xb, d.k as isize, 1),
                (gb, 1, d.n as isize),
                gemm::Parallelism::None,
            );
        }
        let mut db = Vec::new();
        if need_b {
            db = vec![0.0; d.n];
            for row in gb.chunks_exact(d.n) {
                db.iter_mut().zip(row).for_each(|(s, g)| *s += g);
            }
        }
        (dw, db)
    })
}

// The kernels' own tests compare them with their composed twins: they need the kernels.
#[cfg(all(test, feature = "fused"))]
mod tests {
    use super::*;
    use crate::test_support::{max_diff, vals};

    /// Values and gradients against the composed path, with and without a bias, for a row
    /// count spanning several gradient blocks and one that is not a multiple of a block, and
    /// with the input untracked.
    #[test]
    fn fused_dense_matches_the_composed_product() {
        let device = Device::flex().autodiff();
        device.seed(3);
        let normal = burn::tensor::Distribution::Normal(0.0, 1.0);
        for (m, k, n, with_bias, x_tracked) in [
            (5, 3, 7, true, true),
            (2 * ROW_BLOCK + 37, 21, 64, true, true),
            (300, 64, 256, false, true),
            (ROW_BLOCK + 1, 64, 128, true, false),
        ] {
            let x = Tensor::<2>::random([m, k], normal, &device);
            let x = if x_tracked { x.require_grad() } else { x };
            let w = Tensor::<2>::random([k, n], normal, &device).require_grad();
            let b = with_bias.then(|| Tensor::<1>::random([n], normal, &device).require_grad());
            // A weighting of the outputs, so that each output's gradient differs.
            let r = Tensor::<2>::random([m, n], normal, &device);
            let ours = linear(x.clone(), w.clone(), b.clone());
            let theirs = linear_composed(x.clone(), w.clone(), b.clone());
            let scale = (k as f32).sqrt();
            assert!(
                max_diff(ours.clone(), theirs.clone()) < 1e-5 * scale,
                "values {m}x{k}x{n}"
            );
            let go = (ours * r.clone()).sum().backward();
            let gt = (theirs * r).sum().backward();
            let tol = 1e-4 * (m as f32).sqrt();
            assert!(
                max_diff(w.grad(&go).unwrap(), w.grad(&gt).unwrap()) < tol,
                "dW {m}x{k}x{n}"
            );
            if let Some(b) = &b {
                assert!(
                    max_diff(b.grad(&go).unwrap(), b.grad(&gt).unwrap()) < tol,
                    "db"
                );
            }
            if x_tracked {
                let dx = max_diff(x.grad(&go).unwrap(), x.grad(&gt).unwrap());
                assert!(dx < 1e-5 * (n as f32).sqrt(), "dx {m}x{k}x{n}: {dx}");
            } else {
                assert!(x.grad(&go).is_none());
            }
        }
        // Plain Flex (inference) takes the same forward.
        let plain = Device::flex();
        let x = Tensor::<2>::random([9, 4], normal, &plain);
        let w = Tensor::<2>::random([4, 6], normal, &plain);
        let b = Tensor::<1>::random([6], normal, &plain);
        let diff = max_diff(
            linear(x.clone(), w.clone(), Some(b.clone())),
            linear_composed(x, w, Some(b)),
        );
        assert!(diff < 1e-5, "{diff}");
    }

    /// The fused ReLU against `relu(linear_composed)`: values, and gradients through the mask
    /// (about half the outputs are clamped), tracked and plain, over several product blocks.
    #[test]
    fn fused_relu_matches_the_composed_relu() {
        let device = Device::flex().autodiff();
        device.seed(5);
        let normal = burn::tensor::Distribution::Normal(0.0, 1.0);
        let (m, k, n) = (3 * PRODUCT_BLOCK + 11, 17, 40);
        let x = Tensor::<2>::random([m, k], normal, &device).require_grad();
        let w = Tensor::<2>::random([k, n], normal, &device).require_grad();
        let b = Tensor::<1>::random([n], normal, &device).require_grad();
        let r = Tensor::<2>::random([m, n], normal, &device);
        let ours = linear_relu(x.clone(), w.clone(), Some(b.clone()));
        let theirs = linear_relu_composed(x.clone(), w.clone(), Some(b.clone()));
        let zeros = vals(ours.clone()).iter().filter(|v| **v == 0.0).count();
        assert!(
            zeros > m * n / 4 && zeros < 3 * m * n / 4,
            "{zeros} of {}",
            m * n
        );
        assert!(max_diff(ours.clone(), theirs.clone()) < 1e-5 * (k as f32).sqrt());
        let go = (ours * r.clone()).sum().backward();
        let gt = (theirs * r).sum().backward();
        let tol = 1e-4 * (m as f32).sqrt();
        for (name, ours, theirs) in [
            ("dW", w.grad(&go), w.grad(&gt)),
            ("dx", x.grad(&go), x.grad(&gt)),
        ] {
            let diff = max_diff(ours.unwrap(), theirs.unwrap());
            assert!(diff < tol, "{name}: {diff}");
        }
        let diff = max_diff(b.grad(&go).unwrap(), b.grad(&gt).unwrap());
        assert!(diff < tol, "db: {diff}");
        // Plain Flex (inference), with no bias.
        let plain = Device::flex();
        let x = Tensor::<2>::random([9, 4], normal, &plain);
        let w = Tensor::<2>::random([4, 6], normal, &plain);
        let diff = max_diff(
            linear_relu(x.clone(), w.clone(), None),
            linear_relu_composed(x, w, None),
        );
        assert!(diff < 1e-5, "{diff}");
    }

    /// The weight gradient's blocked sum does not depend on how many threads compute it.
    #[test]
    fn weight_gradients_do_not_depend_on_the_thread_count() {
        let (m, k, n) = (3 * ROW_BLOCK + 5, 8, 4);
        let x: Vec<f32> = (0..m * k)
            .map(|i| ((i * 7919) % 1000) as f32 / 999.0 - 0.5)
            .collect();
        let dy: Vec<f32> = (0..m * n)
            .map(|i| ((i * 104_729) % 997) as f32 / 996.0)
            .collect();
        let d = Dims { m, k, n };
        let run = |threads: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| weight_and_bias_grads(d, &x, &dy, true, true))
        };
        let (one, two) = (run(1), run(2));
        assert_eq!(one, two);
        // And against a plain f64 sum.
        for (kk, nn) in [(0, 0), (3, 2), (7, 3)] {
            let want: f64 = (0..m)
                .map(|r| x[r * k + kk] as f64 * dy[r * n + nn] as f64)
                .sum();
            let got = one.0[kk * n + nn] as f64;
            assert!(
                (got - want).abs() < 1e-3 * want.abs().max(1.0),
                "{got} vs {want}"
            );
        }
    }
}
