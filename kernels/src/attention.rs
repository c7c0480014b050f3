//! The multi-head scaled-dot-product attention core (scores, masked softmax, context) as one
//! operation on Flex, with a hand-written backward pass.
//!
//! Why: composed from Burn's operations, the core is a reshape, two transposes, two batched
//! matmuls over blocks of 9 to 150 rows (too small for the matmul kernel to pay its set-up), a
//! mask fill, and a softmax of five elementwise operations with `exp` one element at a time on
//! one thread, each allocating its output and recording a graph node. Here each (sequence,
//! head) block is done in cache, across rayon's threads, reading every head in place from the
//! `[S, L, H*d]` inputs: small blocks (the encoder's 9-agent spatial blocks at N = 8) with
//! 8-lane loops over zero-padded key rows, larger ones (16 steps, 31 agents, the decoder's 150
//! queries) with a `gemm` call per product. The softmax weights are kept for the backward
//! pass.
//!
//! The projections around the core (query, key, value, output linears) are
//! [`super::dense`] layers.
use std::sync::Arc;

use burn::prelude::*;
use burn::tensor::DType;
use burn::tensor::activation::softmax;
use burn_autodiff::checkpoint::base::Checkpointer;
use burn_autodiff::grads::Gradients;
use burn_autodiff::ops::{Backward, Ops};
use burn_flex::{Flex, FlexTensor};
use rayon::prelude::*;

use super::{FlexInput, contiguous, flex_input, flex_tensor, values};

/// Multi-head scaled-dot-product attention core: `q` `[S, Lq, H*dk]`, `k` `[S, Lk, H*dk]`, `v`
/// `[S, Lk, H*dv]` (head `h` is columns `h*dk..(h+1)*dk`, as Burn's `MultiHeadAttention`
/// reshapes to `[.., H, dk]`), `key_pad` `[S, Lk]` (true = padded: the score is set to
/// `min_float` before the softmax, as Burn's MHA does; a sequence whose keys are all padded
/// gets uniform weights), `scale` (`1/sqrt(dk)` in MHA) -> context `[S, Lq, H*dv]`.
///
/// On Flex (with or without autodiff) this is one fused operation; on every other backend it
/// is [`attention_composed`].
pub fn attention(
    q: Tensor<3>,
    k: Tensor<3>,
    v: Tensor<3>,
    key_pad: Option<Tensor<2, Bool>>,
    n_heads: usize,
    scale: f32,
    min_float: f32,
) -> Tensor<3> {
    let Some(dims) = Dims::of(&q, &k, &v, key_pad.as_ref(), n_heads) else {
        return attention_composed(q, k, v, key_pad, n_heads, scale, min_float);
    };
    if dims.s == 0 || dims.lq == 0 || dims.lk == 0 {
        // Nothing to attend to (or nothing attending): the context is empty or, with no keys,
        // taken as zero rather than the softmax of an empty row.
        return Tensor::zeros([dims.s, dims.lq, dims.h * dims.dv], &q.device());
    }
    match (flex_input(&q), flex_input(&k), flex_input(&v)) {
        (
            Some(FlexInput::Tracked(tq)),
            Some(FlexInput::Tracked(tk)),
            Some(FlexInput::Tracked(tv)),
        ) => {
            let pad = key_pad.map(|m| Arc::new(mask_values(m)));
            let (qc, kc, vc) = (
                contiguous(tq.primitive()),
                contiguous(tk.primitive()),
                contiguous(tv.primitive()),
            );
            // The weights are kept for the backward pass (an autodiff call whose inputs all
            // are untracked, which training never makes, keeps them needlessly).
            let mut weights = super::zeros(dims.s * dims.h * dims.lq * dims.lk);
            let out = forward(
                &dims,
                [values(&qc), values(&kc), values(&vc)],
                pad.as_deref().map(Vec::as_slice),
                scale,
                min_float,
                Some(&mut weights),
            );
            let state = State {
                q: qc,
                k: kc,
                v: vc,
                weights: Arc::new(weights),
                pad,
                dims,
                scale,
            };
            super::record(
                AttentionBackward,
                [tq.node(), tk.node(), tv.node()],
                state,
                out,
            )
        }
        (Some(FlexInput::Plain(pq)), Some(FlexInput::Plain(pk)), Some(FlexInput::Plain(pv))) => {
            let pad = key_pad.map(mask_values);
            let (qc, kc, vc) = (contiguous(&pq), contiguous(&pk), contiguous(&pv));
            let out = forward(
                &dims,
                [values(&qc), values(&kc), values(&vc)],
                pad.as_deref(),
                scale,
                min_float,
                None,
            );
            super::from_plain(out)
        }
        // Other backends, and a mix of tracked and plain inputs (which the model never makes).
        _ => attention_composed(q, k, v, key_pad, n_heads, scale, min_float),
    }
}

/// Queries x keys per head from which a (sequence, head) block's products are `gemm` calls
/// ([`forward_sequence_gemm`], [`backward_sequence_gemm`]) rather than loops: the encoder's
/// 16-step temporal blocks, its 31-agent spatial blocks at N = 30 and the decoder's 150-query
/// blocks; the 9-agent spatial blocks at N = 8 stay loops. Measured side by side: 1024 -> 256
/// took a training step from 617 to 589 ms at N = 8 and from 1234 to 1126 ms at N = 30; 64
/// (every block a `gemm`) was no faster than 256 at N = 8.
const LARGE_BLOCK: usize = 256;

/// [`attention`] composed from Burn's tensor operations, as Burn's `MultiHeadAttention` computes
/// it: the path of every non-Flex backend, and the tests' reference.
pub fn attention_composed(
    q: Tensor<3>,
    k: Tensor<3>,
    v: Tensor<3>,
    key_pad: Option<Tensor<2, Bool>>,
    n_heads: usize,
    scale: f32,
    min_float: f32,
) -> Tensor<3> {
    let [s, lq, hdk] = q.dims();
    let [_, lk, hdv] = v.dims();
    let (dk, dv) = (hdk / n_heads, hdv / n_heads);
    let heads = |t: Tensor<3>, l: usize, d: usize| t.reshape([s, l, n_heads, d]).swap_dims(1, 2);
    let (q, k, v) = (heads(q, lq, dk), heads(k, lk, dk), heads(v, lk, dv));
    let mut scores = q.matmul(k.transpose()).mul_scalar(scale);
    if let Some(pad) = key_pad {
        scores = scores.mask_fill(pad.reshape([s, 1, 1, lk]), min_float);
    }
    softmax(scores, 3)
        .matmul(v)
        .swap_dims(1, 2)
        .reshape([s, lq, n_heads * dv])
}

/// The sizes of one call.
#[derive(Clone, Copy, Debug)]
struct Dims {
    /// Sequences.
    s: usize,
    /// Queries per sequence.
    lq: usize,
    /// Keys (and values) per sequence.
    lk: usize,
    /// Heads.
    h: usize,
    /// Query and key width of one head.
    dk: usize,
    /// Value width of one head.
    dv: usize,
}

impl Dims {
    /// The sizes where the shapes fit together and the tensors are f32, else `None` (left to
    /// the composed path, which reports a misfit as Burn does).
    fn of(
        q: &Tensor<3>,
        k: &Tensor<3>,
        v: &Tensor<3>,
        key_pad: Option<&Tensor<2, Bool>>,
        h: usize,
    ) -> Option<Self> {
        let ([s, lq, hdk], [sk, lk, hdk2], [sv, lv, hdv]) = (q.dims(), k.dims(), v.dims());
        let fits = h > 0
            && hdk % h == 0
            && hdv % h == 0
            && hdk2 == hdk
            && sk == s
            && sv == s
            && lv == lk
            && key_pad.is_none_or(|m| m.dims() == [s, lk])
            && [q, k, v].iter().all(|t| t.dtype() == DType::F32);
        fits.then_some(Self {
            s,
            lq,
            lk,
            h,
            dk: hdk / h,
            dv: hdv / h,
        })
    }

    /// Rayon items (sequences) per task, so that a task is some 64k flops: the small cores
    /// (9 queries, 9 keys) are ~20k flops a sequence, too little to schedule one at a time.
    fn min_len(&self) -> usize {
        let flops = 2 * self.h * self.lq * self.lk * (self.dk + self.dv);
        (65_536 / flops.max(1)).max(1)
    }
}

/// The mask's values, row-major (small: one per key).
fn mask_values(m: Tensor<2, Bool>) -> Vec<bool> {
    m.into_data().iter::<bool>().collect()
}

/// The context `[S, Lq, H*dv]` of `[q, k, v]` (row-major values), writing the softmax weights
/// `[S, H, Lq, Lk]` into `weights` where given.
fn forward(
    d: &Dims,
    [q, k, v]: [&[f32]; 3],
    pad: Option<&[bool]>,
    scale: f32,
    min_float: f32,
    weights: Option<&mut Vec<f32>>,
) -> FlexTensor {
    let (hdk, hdv) = (d.h * d.dk, d.h * d.dv);
    let mut out = super::zeros(d.s * d.lq * hdv);
    let block = d.h * d.lq * d.lk;
    let kernel = if d.lq * d.lk >= LARGE_BLOCK {
        forward_sequence_gemm
    } else {
        forward_sequence_simd
    };
    let seq = |s: usize, o: &mut [f32], p: &mut [f32], scratch: &mut Scratch| {
        kernel(
            d,
            &q[s * d.lq * hdk..][..d.lq * hdk],
            &k[s * d.lk * hdk..][..d.lk * hdk],
            &v[s * d.lk * hdv..][..d.lk * hdv],
            pad.map(|m| &m[s * d.lk..][..d.lk]),
            scale,
            min_float,
            o,
            p,
            scratch,
        )
    };
    match weights {
        Some(w) => out
            .par_chunks_mut(d.lq * hdv)
            .zip(w.par_chunks_mut(block))
            .enumerate()
            .with_min_len(d.min_len())
            .for_each_init(Scratch::default, |scratch, (s, (o, p))| {
                seq(s, o, p, scratch)
            }),
        // Inference: the weights of one sequence at a time, in a per-task buffer.
        None => out
            .par_chunks_mut(d.lq * hdv)
            .enumerate()
            .with_min_len(d.min_len())
            .for_each_init(
                || (vec![0.0; block], Scratch::default()),
                |(p, scratch), (s, o)| seq(s, o, p, scratch),
            ),
    }
    flex_tensor(out, &[d.s, d.lq, hdv])
}

super::simd_kernel!(forward_sequence_simd(
    d: &Dims,
    q: &[f32],
    k: &[f32],
    v: &[f32],
    pad: Option<&[bool]>,
    scale: f32,
    min_float: f32,
    out: &mut [f32],
    p: &mut [f32],
    scratch: &mut Scratch,
) => forward_sequence);

/// One sequence of [`forward`]: `q` `[Lq, H*dk]`, `k` `[Lk, H*dk]`, `v` `[Lk, H*dv]`, `pad`
/// `[Lk]` -> `out` `[Lq, H*dv]` (zeroed) and `p` `[H, Lq, Lk]`.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn forward_sequence(
    d: &Dims,
    q: &[f32],
    k: &[f32],
    v: &[f32],
    pad: Option<&[bool]>,
    scale: f32,
    min_float: f32,
    out: &mut [f32],
    p: &mut [f32],
    scratch: &mut Scratch,
) {
    let (hdk, hdv, lk) = (d.h * d.dk, d.h * d.dv, d.lk);
    let lkp = lk.next_multiple_of(8);
    let Scratch { t: kt, row: padded } = scratch;
    padded.clear();
    padded.resize(lkp, 0.0);
    for h in 0..d.h {
        // This head's keys transposed to [dk, Lk] (rows padded with zeros to a multiple of 8),
        // so that the scores of a query are built by whole vectors of keys rather than by dot
        // products of dk (reductions).
        transpose_head(k, lk, hdk, h * d.dk, d.dk, kt, lkp);
        for i in 0..d.lq {
            padded.fill(0.0);
            let qi = &q[i * hdk + h * d.dk..][..d.dk];
            for (c, &qc) in qi.iter().enumerate() {
                super::axpy(padded, qc * scale, &kt[c * lkp..][..lkp]);
            }
            let row = &mut p[(h * d.lq + i) * lk..][..lk];
            row.copy_from_slice(&padded[..lk]);
            if let Some(pad) = pad {
                mask_row(row, pad, min_float);
            }
            softmax_row(row);
            let oi = &mut out[i * hdv + h * d.dv..][..d.dv];
            for (j, &w) in row.iter().enumerate() {
                super::axpy(oi, w, &v[j * hdv + h * d.dv..][..d.dv]);
            }
        }
    }
}

/// [`forward_sequence`] with each head's two products as `gemm` calls on the heads' strided
/// columns (no copies), for large blocks.
#[allow(clippy::too_many_arguments)]
fn forward_sequence_gemm(
    d: &Dims,
    q: &[f32],
    k: &[f32],
    v: &[f32],
    pad: Option<&[bool]>,
    scale: f32,
    min_float: f32,
    out: &mut [f32],
    p: &mut [f32],
    _: &mut Scratch,
) {
    use super::dense::product_rows;
    let (hdk, hdv, lk) = ((d.h * d.dk) as isize, (d.h * d.dv) as isize, d.lk);
    let none = gemm::Parallelism::None;
    for h in 0..d.h {
        let (ck, cv) = (h * d.dk, h * d.dv);
        let block = &mut p[h * d.lq * lk..][..d.lq * lk];
        // Scores q_h k_hᵀ ([Lq, Lk]): kᵀ is k read with its strides swapped.
        product_rows(
            [d.lq, lk, d.dk],
            (block, lk),
            false,
            (&q[ck..], 1, hdk),
            (&k[ck..], hdk, 1),
            none,
        );
        weights_of_scores_simd(block, lk, scale, pad, min_float);
        // Context P v_h into this head's columns of `out`.
        product_rows(
            [d.lq, d.dv, lk],
            (&mut out[cv..], hdv as usize),
            false,
            (block, 1, lk as isize),
            (&v[cv..], 1, hdv),
            none,
        );
    }
}

super::simd_kernel!(weights_of_scores_simd(
    block: &mut [f32],
    lk: usize,
    scale: f32,
    pad: Option<&[bool]>,
    min_float: f32,
) => weights_of_scores);

/// The rows (`lk` keys each) of one head's scores `block`, in place, scaled, masked and
/// normalised by [`softmax_row`].
#[inline(always)]
fn weights_of_scores(
    block: &mut [f32],
    lk: usize,
    scale: f32,
    pad: Option<&[bool]>,
    min_float: f32,
) {
    for row in block.chunks_exact_mut(lk) {
        super::map8(row, |r| r * scale);
        if let Some(pad) = pad {
            mask_row(row, pad, min_float);
        }
        softmax_row(row);
    }
}

/// Sets the scores of padded keys to `value`.
#[inline(always)]
fn mask_row(row: &mut [f32], pad: &[bool], value: f32) {
    for (r, &m) in row.iter_mut().zip(pad) {
        if m {
            *r = value;
        }
    }
}

/// Columns `col..col + width` of the `rows` x `stride` matrix `m`, transposed into `t`
/// (`[width, padded]`, columns from `rows` on zero).
#[inline(always)]
fn transpose_head(
    m: &[f32],
    rows: usize,
    stride: usize,
    col: usize,
    width: usize,
    t: &mut Vec<f32>,
    padded: usize,
) {
    t.clear();
    t.resize(width * padded, 0.0);
    for j in 0..rows {
        for (c, &x) in m[j * stride + col..][..width].iter().enumerate() {
            t[c * padded + j] = x;
        }
    }
}

/// The softmax of `row` in place, max-subtracted. A weight whose exponent is below -87 is 0
/// ([`super::exp_or_zero`]): so a padded key of a sequence with an unpadded one weighs exactly
/// nothing, as in the composed path.
#[inline(always)]
fn softmax_row(row: &mut [f32]) {
    let max = super::max(row);
    super::map8(row, |r| super::exp_or_zero(r - max));
    // At least 1 (the maximum's own weight), unless the scores are NaN.
    let inv = 1.0 / super::sum(row);
    super::map8(row, |r| r * inv);
}

/// The score gradients `dS = scale P ∘ (dP − rowsum(dP ∘ P))` of one query's weight gradients
/// `dp` (in place) and weights `p`, zero at padded keys (whose scores are constants).
#[inline(always)]
fn score_grads_row(dp: &mut [f32], p: &[f32], scale: f32, pad: Option<&[bool]>) {
    let dot = super::dot(dp, p);
    super::zip_map8(dp, p, |g, w| scale * w * (g - dot));
    if let Some(pad) = pad {
        mask_row(dp, pad, 0.0);
    }
}

super::simd_kernel!(score_grads_simd(
    ds: &mut [f32],
    p: &[f32],
    lk: usize,
    scale: f32,
    pad: Option<&[bool]>,
) => score_grads);

/// [`score_grads_row`] over the rows (`lk` keys each) of one head's `ds` and `p`.
#[inline(always)]
fn score_grads(ds: &mut [f32], p: &[f32], lk: usize, scale: f32, pad: Option<&[bool]>) {
    for (row, pr) in ds.chunks_exact_mut(lk).zip(p.chunks_exact(lk)) {
        score_grads_row(row, pr, scale, pad);
    }
}

/// What the backward pass needs: the (contiguous) inputs, the softmax weights and the mask.
#[derive(Clone, Debug)]
struct State {
    q: FlexTensor,
    k: FlexTensor,
    v: FlexTensor,
    /// `[S, H, Lq, Lk]`.
    weights: Arc<Vec<f32>>,
    /// `[S, Lk]`, true = padded.
    pad: Option<Arc<Vec<bool>>>,
    dims: Dims,
    scale: f32,
}

/// The backward pass of [`attention`] on Flex.
#[derive(Debug)]
struct AttentionBackward;

impl Backward<Flex, 3> for AttentionBackward {
    type State = State;

    fn backward(
        self,
        ops: Ops<Self::State, 3>,
        grads: &mut Gradients,
        _checkpointer: &mut Checkpointer,
    ) {
        let st = &ops.state;
        let d = st.dims;
        let need = [0, 1, 2].map(|i| ops.parents[i].is_some());
        let d_out = super::take_grad(grads, &ops);
        let g = values(&d_out);
        let (hdk, hdv) = (d.h * d.dk, d.h * d.dv);
        let (q, k, v) = (values(&st.q), values(&st.k), values(&st.v));
        let pad = st.pad.as_deref().map(Vec::as_slice);
        // All three buffers even where a parent is untracked (its loops are skipped): the
        // sequences are zipped across them, and an unused buffer is small beside the weights.
        let mut dq = super::zeros(d.s * d.lq * hdk);
        let mut dk = super::zeros(d.s * d.lk * hdk);
        let mut dv = super::zeros(d.s * d.lk * hdv);
        let kernel = if d.lq * d.lk >= LARGE_BLOCK {
            backward_sequence_gemm
        } else {
            backward_sequence_simd
        };
        dq.par_chunks_mut(d.lq * hdk)
            .zip(dk.par_chunks_mut(d.lk * hdk))
            .zip(dv.par_chunks_mut(d.lk * hdv))
            .enumerate()
            .with_min_len(d.min_len())
            .for_each_init(Scratch::default, |scratch, (s, ((dqs, dks), dvs))| {
                kernel(
                    &d,
                    Sequence {
                        q: &q[s * d.lq * hdk..][..d.lq * hdk],
                        k: &k[s * d.lk * hdk..][..d.lk * hdk],
                        v: &v[s * d.lk * hdv..][..d.lk * hdv],
                        p: &st.weights[s * d.h * d.lq * d.lk..][..d.h * d.lq * d.lk],
                        g: &g[s * d.lq * hdv..][..d.lq * hdv],
                        pad: pad.map(|m| &m[s * d.lk..][..d.lk]),
                    },
                    st.scale,
                    need,
                    [dqs, dks, dvs],
                    scratch,
                )
            });
        let shapes = [[d.s, d.lq, hdk], [d.s, d.lk, hdk], [d.s, d.lk, hdv]];
        for (i, (grad, shape)) in [dq, dk, dv].into_iter().zip(shapes).enumerate() {
            if need[i] {
                super::give_grad(grads, &ops, i, flex_tensor(grad, &shape));
            }
        }
    }
}

/// One sequence's slices of the backward pass's inputs.
struct Sequence<'a> {
    /// `[Lq, H*dk]`.
    q: &'a [f32],
    /// `[Lk, H*dk]`.
    k: &'a [f32],
    /// `[Lk, H*dv]`.
    v: &'a [f32],
    /// The softmax weights, `[H, Lq, Lk]`.
    p: &'a [f32],
    /// The output's gradient, `[Lq, H*dv]`.
    g: &'a [f32],
    /// `[Lk]`, true = padded.
    pad: Option<&'a [bool]>,
}

/// Per-task buffers of [`forward_sequence`] and [`backward_sequence`].
#[derive(Default)]
struct Scratch {
    /// One head's keys (forward) or values (backward) transposed, `[dk or dv, Lk]` with rows
    /// padded to a multiple of 8.
    t: Vec<f32>,
    /// A query's scores (forward) or weight then score gradients (backward), `[Lk]` padded to
    /// a multiple of 8.
    row: Vec<f32>,
}

super::simd_kernel!(backward_sequence_simd(
    d: &Dims,
    x: Sequence<'_>,
    scale: f32,
    need: [bool; 3],
    grads: [&mut [f32]; 3],
    scratch: &mut Scratch,
) => backward_sequence);

/// One sequence of the backward pass, adding into `[dq, dk, dv]` (zeroed, the inputs' shapes)
/// the gradients of the parents that `need` them. With `P` the weights and `dO` the output's
/// gradient: `dP = dO vᵀ`, `dS = P ∘ (dP − rowsum(dP ∘ P))` (zero at padded keys, whose scores
/// are constants), `dq = scale dS k`, `dk = scale dSᵀ q`, `dv = Pᵀ dO`.
#[inline(always)]
fn backward_sequence(
    d: &Dims,
    x: Sequence<'_>,
    scale: f32,
    need: [bool; 3],
    [dq, dk, dv]: [&mut [f32]; 3],
    scratch: &mut Scratch,
) {
    let (hdk, hdv, lk) = (d.h * d.dk, d.h * d.dv, d.lk);
    let lkp = lk.next_multiple_of(8);
    let Scratch { t: vt, row: padded } = scratch;
    padded.clear();
    padded.resize(lkp, 0.0);
    for h in 0..d.h {
        let (ck, cv) = (h * d.dk, h * d.dv);
        if need[0] || need[1] {
            transpose_head(x.v, lk, hdv, cv, d.dv, vt, lkp);
        }
        for i in 0..d.lq {
            let p = &x.p[(h * d.lq + i) * lk..][..lk];
            let gi = &x.g[i * hdv + cv..][..d.dv];
            if need[2] {
                for (j, &w) in p.iter().enumerate() {
                    super::axpy(&mut dv[j * hdv + cv..][..d.dv], w, gi);
                }
            }
            if !(need[0] || need[1]) {
                continue;
            }
            // dP of this query by whole (padded) rows of vᵀ, vectorised over the keys.
            padded.fill(0.0);
            for (e, &ge) in gi.iter().enumerate() {
                super::axpy(padded, ge, &vt[e * lkp..][..lkp]);
            }
            let dp = &mut padded[..lk];
            score_grads_row(dp, p, scale, x.pad);
            if need[0] {
                let dqi = &mut dq[i * hdk + ck..][..d.dk];
                for (j, &a) in dp.iter().enumerate() {
                    super::axpy(dqi, a, &x.k[j * hdk + ck..][..d.dk]);
                }
            }
            if need[1] {
                let qi = &x.q[i * hdk + ck..][..d.dk];
                for (j, &a) in dp.iter().enumerate() {
                    super::axpy(&mut dk[j * hdk + ck..][..d.dk], a, qi);
                }
            }
        }
    }
}

/// [`backward_sequence`] with each head's products as `gemm` calls on the heads' strided
/// columns, for large blocks; `scratch.row` holds one head's `dP`, then `dS`, `[Lq, Lk]`.
fn backward_sequence_gemm(
    d: &Dims,
    x: Sequence<'_>,
    scale: f32,
    need: [bool; 3],
    [dq, dk, dv]: [&mut [f32]; 3],
    scratch: &mut Scratch,
) {
    use super::dense::product_rows;
    let (hdk, hdv, lk) = ((d.h * d.dk) as isize, (d.h * d.dv) as isize, d.lk);
    let none = gemm::Parallelism::None;
    let ds = &mut scratch.row;
    ds.clear();
    ds.resize(d.lq * lk, 0.0);
    for h in 0..d.h {
        let (ck, cv) = (h * d.dk, h * d.dv);
        let p = &x.p[h * d.lq * lk..][..d.lq * lk];
        let g = (&x.g[cv..], 1, hdv);
        if need[2] {
            // dv_h = Pᵀ dO_h.
            product_rows(
                [lk, d.dv, d.lq],
                (&mut dv[cv..], hdv as usize),
                false,
                (p, lk as isize, 1),
                g,
                none,
            );
        }
        if !(need[0] || need[1]) {
            continue;
        }
        // dP = dO_h v_hᵀ, then dS = scale P (dP - rowsum(dP P)), zero at padded keys.
        product_rows(
            [d.lq, lk, d.dv],
            (ds, lk),
            false,
            g,
            (&x.v[cv..], hdv, 1),
            none,
        );
        score_grads_simd(ds, p, lk, scale, x.pad);
        if need[0] {
            // dq_h = dS k_h.
            product_rows(
                [d.lq, d.dk, lk],
                (&mut dq[ck..], hdk as usize),
                false,
                (ds, 1, lk as isize),
                (&x.k[ck..], 1, hdk),
                none,
            );
        }
        if need[1] {
            // dk_h = dSᵀ q_h.
            product_rows(
                [lk, d.dk, d.lq],
                (&mut dk[ck..], hdk as usize),
                false,
                (ds, lk as isize, 1),
                (&x.q[ck..], 1, hdk),
                none,
            );
        }
    }
}

// The kernels' own tests compare them with their composed twins: they need the kernels.
#[cfg(all(test, feature = "fused"))]
mod tests {
    use super::*;
    use burn::tensor::{Distribution, TensorData};

    use crate::test_support::vals;

    fn max_abs(a: &[f32]) -> f32 {
        a.iter().fold(0.0, |m, x| m.max(x.abs()))
    }

    fn max_diff(a: &[f32], b: &[f32]) -> f32 {
        assert_eq!(a.len(), b.len());
        a.iter().zip(b).fold(0.0, |m, (x, y)| m.max((x - y).abs()))
    }

    /// `[S, Lk]` padding: sequence 0 unpadded, 1 with its last keys padded, 2 all padded,
    /// the rest with every third key padded.
    fn mask(device: &Device, s: usize, lk: usize) -> (Vec<bool>, Tensor<2, Bool>) {
        let m: Vec<bool> = (0..s * lk)
            .map(|x| {
                let (seq, j) = (x / lk, x % lk);
                match seq {
                    0 => false,
                    1 => j >= lk / 2,
                    2 => true,
                    _ => j % 3 == 1,
                }
            })
            .collect();
        let t = Tensor::from_data(TensorData::new(m.clone(), [s, lk]), device);
        (m, t)
    }

    /// [`attention`] or [`attention_composed`].
    type Core =
        fn(Tensor<3>, Tensor<3>, Tensor<3>, Option<Tensor<2, Bool>>, usize, f32, f32) -> Tensor<3>;

    /// The shapes tried: (S, Lq, Lk, H, dk, dv).
    /// The last one is a large block (Lq * Lk >= LARGE_BLOCK): matrix products.
    const SHAPES: [(usize, usize, usize, usize, usize, usize); 5] = [
        (5, 9, 9, 4, 16, 16),
        (4, 7, 12, 2, 8, 5),
        (3, 1, 5, 3, 4, 6),
        (6, 11, 3, 1, 7, 7),
        (3, 40, 30, 2, 8, 6),
    ];

    fn inputs(
        device: &Device,
        (s, lq, lk, h, dk, dv): (usize, usize, usize, usize, usize, usize),
    ) -> [Tensor<3>; 3] {
        let n = Distribution::Normal(0.0, 1.0);
        [
            Tensor::random([s, lq, h * dk], n, device),
            Tensor::random([s, lk, h * dk], n, device),
            Tensor::random([s, lk, h * dv], n, device),
        ]
    }

    #[test]
    fn values_and_gradients_match_the_composed_path() {
        let device = Device::flex().autodiff();
        device.seed(11);
        for shape in SHAPES {
            let (s, lq, lk, h, dk, dv) = shape;
            let [q, k, v] = inputs(&device, shape);
            // The fused operation, not the fallback, is under test.
            assert!(matches!(flex_input(&q), Some(FlexInput::Tracked(_))));
            let w = Tensor::<3>::random([s, lq, h * dv], Distribution::Normal(0.0, 1.0), &device);
            for masked in [false, true] {
                let pad = masked.then(|| mask(&device, s, lk).1);
                let scale = 1.0 / (dk as f32).sqrt();
                let run = |f: Core| {
                    let (q, k, v) = (
                        q.clone().require_grad(),
                        k.clone().require_grad(),
                        v.clone().require_grad(),
                    );
                    let out = f(
                        q.clone(),
                        k.clone(),
                        v.clone(),
                        pad.clone(),
                        h,
                        scale,
                        -1.0e4,
                    );
                    let grads = (out.clone() * w.clone()).sum().backward();
                    let g = [q, k, v].map(|t| vals(t.grad(&grads).expect("a gradient")));
                    (vals(out), g)
                };
                let (ours, g_ours) = run(attention);
                let (want, g_want) = run(attention_composed);
                let what = format!("{shape:?} masked {masked}");
                assert!(max_diff(&ours, &want) < 1e-5, "{what}: values");
                for (name, (a, b)) in ["q", "k", "v"].iter().zip(g_ours.iter().zip(&g_want)) {
                    let err = max_diff(a, b) / max_abs(b).max(1e-6);
                    assert!(
                        err < 1e-5,
                        "{what}: gradient of {name}, relative error {err}"
                    );
                }
            }
        }
    }

    #[test]
    fn only_tracked_inputs_get_gradients() {
        let device = Device::flex().autodiff();
        device.seed(16);
        let shape = (4, 5, 6, 2, 3, 4);
        let (s, lq, lk, h, _, dv) = shape;
        let [q, k, v] = inputs(&device, shape);
        let w = Tensor::<3>::random([s, lq, h * dv], Distribution::Normal(0.0, 1.0), &device);
        let pad = mask(&device, s, lk).1;
        // Every non-empty subset of {q, k, v} tracked.
        for tracked in 1..8_u32 {
            let track = |t: &Tensor<3>, i: u32| {
                if tracked & (1 << i) != 0 {
                    t.clone().require_grad()
                } else {
                    t.clone()
                }
            };
            let (q, k, v) = (track(&q, 0), track(&k, 1), track(&v, 2));
            let grads = |f: Core| {
                let out = f(
                    q.clone(),
                    k.clone(),
                    v.clone(),
                    Some(pad.clone()),
                    h,
                    0.5,
                    -1.0e4,
                );
                let g = (out * w.clone()).sum().backward();
                [&q, &k, &v].map(|t| t.grad(&g).map(vals))
            };
            let (ours, want) = (grads(attention), grads(attention_composed));
            for (i, (a, b)) in ours.iter().zip(&want).enumerate() {
                assert_eq!(
                    a.is_some(),
                    tracked & (1 << i) != 0,
                    "{tracked:03b}: input {i}"
                );
                if let (Some(a), Some(b)) = (a, b) {
                    let err = max_diff(a, b) / max_abs(b).max(1e-6);
                    assert!(err < 1e-5, "{tracked:03b}: input {i}, relative error {err}");
                }
            }
        }
    }

    #[test]
    fn a_fully_padded_sequence_averages_its_values() {
        let device = Device::flex().autodiff();
        device.seed(12);
        let (s, lq, lk, h, dk, dv) = (3, 4, 5, 2, 3, 4);
        let [q, k, v] = inputs(&device, (s, lq, lk, h, dk, dv));
        let pad = mask(&device, s, lk).1;
        let out = vals(attention(q, k, v.clone(), Some(pad), h, 0.5, -1.0e4));
        let v = vals(v);
        // Sequence 2 is all padded: every query's context is the mean of its values.
        for i in 0..lq {
            for c in 0..h * dv {
                let mean = (0..lk).map(|j| v[(2 * lk + j) * h * dv + c]).sum::<f32>() / lk as f32;
                let got = out[(2 * lq + i) * h * dv + c];
                assert!(
                    (got - mean).abs() < 1e-5,
                    "query {i} column {c}: {got} vs {mean}"
                );
            }
        }
    }

    #[test]
    fn plain_flex_matches_the_composed_path() {
        let device = Device::flex();
        device.seed(13);
        for shape in SHAPES {
            let (s, _, lk, h, dk, _) = shape;
            let [q, k, v] = inputs(&device, shape);
            assert!(matches!(flex_input(&q), Some(FlexInput::Plain(_))));
            for masked in [false, true] {
                let pad = masked.then(|| mask(&device, s, lk).1);
                let scale = 1.0 / (dk as f32).sqrt();
                let ours = vals(attention(
                    q.clone(),
                    k.clone(),
                    v.clone(),
                    pad.clone(),
                    h,
                    scale,
                    -1.0e4,
                ));
                let want = vals(attention_composed(
                    q.clone(),
                    k.clone(),
                    v.clone(),
                    pad,
                    h,
                    scale,
                    -1.0e4,
                ));
                assert!(max_diff(&ours, &want) < 1e-5, "{shape:?} masked {masked}");
            }
        }
    }

    #[test]
    fn padded_keys_do_not_change_the_output() {
        let device = Device::flex().autodiff();
        device.seed(14);
        let shape = (5, 6, 8, 2, 4, 3);
        let (s, _, lk, h, _, _) = shape;
        let [q, k, v] = inputs(&device, shape);
        let (m, pad) = mask(&device, s, lk);
        let before = vals(attention(
            q.clone(),
            k.clone(),
            v.clone(),
            Some(pad.clone()),
            h,
            0.5,
            -1.0e4,
        ));
        // Other keys and values at the padded positions.
        let keep = Tensor::<2>::from_data(
            TensorData::new(
                m.iter()
                    .map(|&p| if p { 0.0 } else { 1.0 })
                    .collect::<Vec<f32>>(),
                [s, lk],
            ),
            &device,
        )
        .unsqueeze_dim::<3>(2);
        let n = Distribution::Normal(0.0, 10.0);
        let other = |t: Tensor<3>| {
            let noise = Tensor::random(t.dims(), n, &device);
            t.clone() * keep.clone() + noise * keep.clone().neg().add_scalar(1.0)
        };
        let after = vals(attention(q, other(k), other(v), Some(pad), h, 0.5, -1.0e4));
        let width = before.len() / s;
        for seq in 0..s {
            if m[seq * lk..][..lk].iter().all(|&p| p) {
                continue;
            }
            assert_eq!(
                before[seq * width..][..width],
                after[seq * width..][..width],
                "sequence {seq}"
            );
        }
    }

    #[test]
    fn non_contiguous_and_empty_inputs() {
        let device = Device::flex().autodiff();
        device.seed(15);
        let (s, l, h, d) = (3, 5, 2, 4);
        let n = Distribution::Normal(0.0, 1.0);
        // Transposed views: [S, L, H*d] from [S, H*d, L].
        let [q, k, v] =
            [0; 3].map(|_| Tensor::<3>::random([s, h * d, l], n, &device).swap_dims(1, 2));
        let ours = vals(attention(
            q.clone(),
            k.clone(),
            v.clone(),
            None,
            h,
            0.3,
            -1.0e4,
        ));
        let want = vals(attention_composed(
            q.clone(),
            k.clone(),
            v.clone(),
            None,
            h,
            0.3,
            -1.0e4,
        ));
        assert!(max_diff(&ours, &want) < 1e-5);
        for (s, lq, lk) in [(0, 4, 4), (2, 0, 4), (2, 4, 0)] {
            let q = Tensor::<3>::zeros([s, lq, h * d], &device);
            let k = Tensor::<3>::zeros([s, lk, h * d], &device);
            let pad = Tensor::<2, Bool>::from_data(
                TensorData::new(vec![false; s * lk], [s, lk]),
                &device,
            );
            let out = attention(q, k.clone(), k, Some(pad), h, 0.3, -1.0e4);
            assert_eq!(out.dims(), [s, lq, h * d]);
        }
    }
}
