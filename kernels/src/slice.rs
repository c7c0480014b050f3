//! `narrow` with a parallel backward pass on Flex.
//!
//! Why: the backward pass of Burn's `narrow` (and `slice`) on Flex builds the input's gradient
//! as a zeroed byte vector, copies it into an aligned buffer and writes the slice's gradient
//! into it: three passes over the whole input on one thread. The model's largest are 13-16 MB
//! (the profiler's keys `[B J, 5, D]` behind its 1-second query, and the single-query
//! attention's output split into pooled tokens and weights). Here the forward pass is Flex's
//! own narrow (a view, no copy), and the backward pass writes each outer row of the input's
//! gradient once (zeros around the slice's values) across rayon's threads.
use super::{FlexInput, flex_input, flex_tensor, give_grad, take_grad, values};
use burn::prelude::*;
use burn::tensor::DType;
use burn_autodiff::checkpoint::base::Checkpointer;
use burn_autodiff::grads::Gradients;
use burn_autodiff::ops::{Backward, Ops};
use burn_flex::Flex;

/// Outer rows per task of the backward pass's writes (each row is `size * inner` values).
const ROWS_PER_TASK: usize = 64;

/// `x.narrow(dim, start, len)`: the same values (Flex's view of them), with the backward pass
/// above on Flex with autodiff; Burn's `narrow` elsewhere (and on invalid arguments, which it
/// reports as usual).
pub fn narrow<const D: usize>(x: Tensor<D>, dim: usize, start: usize, len: usize) -> Tensor<D> {
    let dims = x.dims();
    if dim >= D || start + len > dims[dim] || len == 0 || x.dtype() != DType::F32 {
        return x.narrow(dim, start, len);
    }
    let Some(FlexInput::Tracked(tracked)) = flex_input(&x) else {
        return x.narrow(dim, start, len);
    };
    let view = super::from_plain::<D>(tracked.primitive().clone()).narrow(dim, start, len);
    let Some(FlexInput::Plain(out)) = flex_input(&view) else {
        return x.narrow(dim, start, len);
    };
    let state = Narrowed {
        dims: dims.to_vec(),
        outer: dims[..dim].iter().product(),
        size: dims[dim],
        inner: dims[dim + 1..].iter().product(),
        start,
        len,
    };
    super::record(NarrowBackward, [tracked.node()], state, out)
}

/// The input's shape seen as `[outer, size, inner]`, and the slice `start..start + len` of its
/// middle axis.
#[derive(Clone, Debug)]
struct Narrowed {
    dims: Vec<usize>,
    outer: usize,
    size: usize,
    inner: usize,
    start: usize,
    len: usize,
}

#[derive(Debug)]
struct NarrowBackward;

impl Backward<Flex, 1> for NarrowBackward {
    type State = Narrowed;

    fn backward(self, ops: Ops<Narrowed, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let st = &ops.state;
        let grad = take_grad(grads, &ops);
        let g = values(&grad);
        let (row, part) = (st.size * st.inner, st.len * st.inner);
        let at = st.start * st.inner;
        let dx = super::par_row_blocks(st.outer, row, ROWS_PER_TASK, None, |r0, rows| {
            for (i, r) in rows.chunks_exact_mut(row).enumerate() {
                r[at..at + part].copy_from_slice(&g[(r0 + i) * part..][..part]);
            }
        });
        give_grad(grads, &ops, 0, flex_tensor(dx, &st.dims));
    }
}

// The kernels' own tests compare them with their composed twins: they need the kernels.
#[cfg(all(test, feature = "fused"))]
mod tests {
    use super::*;
    use crate::test_support::vals;
    use burn::tensor::Distribution;

    /// Values and gradients (of a weighted sum, so that every position counts differently)
    /// equal Burn's `narrow` on every axis, at the edges and in the middle.
    #[test]
    fn matches_burns_narrow_values_and_gradients() {
        let device = Device::flex().autodiff();
        device.seed(3);
        let x0 = Tensor::<3>::random([5, 7, 3], Distribution::Normal(0.0, 1.0), &device);
        for (dim, start, len) in [
            (0, 0, 2),
            (0, 4, 1),
            (1, 0, 7),
            (1, 2, 3),
            (1, 6, 1),
            (2, 1, 2),
        ] {
            let mut w_dims = x0.dims();
            w_dims[dim] = len;
            let w = Tensor::<3>::random(w_dims, Distribution::Normal(0.0, 1.0), &device);
            let run = |fused: bool| {
                let x = x0.clone().detach().require_grad();
                let y = if fused {
                    narrow(x.clone(), dim, start, len)
                } else {
                    x.clone().narrow(dim, start, len)
                };
                let grads = (y.clone() * w.clone()).sum().backward();
                (vals(y), vals(x.grad(&grads).expect("x has a gradient")))
            };
            let (y_f, g_f) = run(true);
            let (y_b, g_b) = run(false);
            assert_eq!(y_f, y_b, "values, dim {dim} {start}..+{len}");
            assert_eq!(g_f, g_b, "gradients, dim {dim} {start}..+{len}");
            // Outside the slice the gradient is exactly zero.
            let expected_zeros = (5 * 7 * 3) / x0.dims()[dim] * (x0.dims()[dim] - len);
            assert!(g_f.iter().filter(|v| **v == 0.0).count() >= expected_zeros);
        }
    }

    #[test]
    fn plain_tensors_take_burns_narrow() {
        let device = Device::flex();
        let x = Tensor::<2>::from_floats([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]], &device);
        assert_eq!(vals(narrow(x, 1, 1, 2)), vec![2.0, 3.0, 5.0, 6.0]);
    }
}
