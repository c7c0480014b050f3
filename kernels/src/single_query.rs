//! Attention of one query per sequence over a few tokens that serve as both keys and values,
//! with per-head queries already folded into the token space (the profiler's horizon
//! attention, `rhp_model::rhp::layers::attend_one`): per sequence `s` and head `h`,
//! `w[s, h, :] = softmax_l(scale * kv[s, l, :] . u[s, h, :])` and
//! `pooled[s, h, :] = sum_l w[s, h, l] kv[s, l, :]`.
//!
//! Composed from Burn's operations these are two batched products of tiny matrices (L x D by
//! D x H, with L = 5 and H = 4) per sequence, thousands of sequences per batch; their backward
//! passes are four more. Here they are one pass over the sequences each way.
use super::{
    FlexInput, axpy, contiguous, dot, flex_input, flex_tensor, give_grad, take_grad, values,
};
use burn::prelude::*;
use burn_autodiff::checkpoint::base::Checkpointer;
use burn_autodiff::grads::Gradients;
use burn_autodiff::ops::{Backward, Ops};
use burn_flex::{Flex, FlexTensor};
use rayon::prelude::*;
use std::sync::Arc;

/// `u` [S, H, D] (per-head queries in token space) and `kv` [S, L, D] -> [S, H, D + L]: per
/// head, the pooled tokens (`D` columns) then the attention weights over the `L` tokens. `None`
/// off Flex (the caller composes the same maths from Burn's operations).
pub fn pooled_and_weights(u: &Tensor<3>, kv: &Tensor<3>, scale: f32) -> Option<Tensor<3>> {
    let [s, h, d] = u.dims();
    let [s2, l, d2] = kv.dims();
    if s != s2 || d != d2 || s == 0 || h == 0 || l == 0 || d == 0 {
        return None;
    }
    let dims = Dims { h, l, d };
    match (flex_input(u)?, flex_input(kv)?) {
        (FlexInput::Plain(u), FlexInput::Plain(kv)) => {
            let (out, _) = forward(
                values(&contiguous(&u)),
                values(&contiguous(&kv)),
                dims,
                scale,
            );
            Some(super::from_plain(flex_tensor(out, &[s, h, d + l])))
        }
        (FlexInput::Tracked(u_ad), FlexInput::Tracked(kv_ad)) => {
            let (u, kv) = (contiguous(u_ad.primitive()), contiguous(kv_ad.primitive()));
            let (out, weights) = forward(values(&u), values(&kv), dims, scale);
            let state = State {
                dims,
                scale,
                u,
                kv,
                weights: Arc::new(weights),
            };
            let out = flex_tensor(out, &[s, h, d + l]);
            Some(super::record(
                SingleQueryBackward,
                [u_ad.node(), kv_ad.node()],
                state,
                out,
            ))
        }
        _ => None,
    }
}

/// Heads, tokens and token width.
#[derive(Clone, Copy, Debug)]
struct Dims {
    h: usize,
    l: usize,
    d: usize,
}

/// The output [S, H, D + L] and the weights [S, H, L].
fn forward(u: &[f32], kv: &[f32], Dims { h, l, d }: Dims, scale: f32) -> (Vec<f32>, Vec<f32>) {
    let s = kv.len() / (l * d);
    let mut out = super::zeros(s * h * (d + l));
    let mut weights = super::zeros(s * h * l);
    out.par_chunks_mut(h * (d + l))
        .zip(weights.par_chunks_mut(h * l))
        .enumerate()
        .with_min_len(16)
        .for_each(|(seq, (out, w))| {
            forward_sequence_simd(
                Dims { h, l, d },
                scale,
                &u[seq * h * d..][..h * d],
                &kv[seq * l * d..][..l * d],
                out,
                w,
            )
        });
    (out, weights)
}

super::simd_kernel!(forward_sequence_simd(
    dims: Dims,
    scale: f32,
    u: &[f32],
    kv: &[f32],
    out: &mut [f32],
    w: &mut [f32],
) => forward_sequence);

/// One sequence of [`forward`]: queries `u` [H, D], tokens `kv` [L, D] -> `out` [H, D + L],
/// weights `w` [H, L].
#[inline(always)]
fn forward_sequence(
    Dims { h, l, d }: Dims,
    scale: f32,
    u: &[f32],
    kv: &[f32],
    out: &mut [f32],
    w: &mut [f32],
) {
    for head in 0..h {
        let q = &u[head * d..(head + 1) * d];
        let w = &mut w[head * l..(head + 1) * l];
        for (k, wk) in w.iter_mut().enumerate() {
            *wk = scale * dot(&kv[k * d..(k + 1) * d], q);
        }
        softmax(w);
        let row = &mut out[head * (d + l)..(head + 1) * (d + l)];
        let (pooled, w_out) = row.split_at_mut(d);
        for (k, &wk) in w.iter().enumerate() {
            axpy(pooled, wk, &kv[k * d..(k + 1) * d]);
        }
        w_out.copy_from_slice(w);
    }
}

#[inline(always)]
fn softmax(w: &mut [f32]) {
    let max = super::max(w);
    super::map8(w, |x| super::exp(x - max));
    let inv = 1.0 / super::sum(w);
    super::map8(w, |x| x * inv);
}

super::simd_kernel!(backward_sequence_simd(
    dims: Dims,
    scale: f32,
    inputs: [&[f32]; 4],
    d_u: &mut [f32],
    d_kv: &mut [f32],
    d_w: &mut Vec<f32>,
) => backward_sequence);

/// One sequence of the backward pass: from the output's gradient [H, D + L], the weights
/// [H, L], the queries [H, D] and the tokens [L, D], adds into `d_u` [H, D] and `d_kv` [L, D]
/// (zeroed); `d_w` is scratch.
#[inline(always)]
fn backward_sequence(
    Dims { h, l, d }: Dims,
    scale: f32,
    [grad, weights, u, kv]: [&[f32]; 4],
    d_u: &mut [f32],
    d_kv: &mut [f32],
    d_w: &mut Vec<f32>,
) {
    d_w.clear();
    d_w.resize(l, 0.0);
    for head in 0..h {
        let row = &grad[head * (d + l)..(head + 1) * (d + l)];
        let (d_pooled, d_w_out) = row.split_at(d);
        let w = &weights[head * l..(head + 1) * l];
        let q = &u[head * d..(head + 1) * d];
        // The weights reach the output directly and through the pooled tokens.
        for k in 0..l {
            d_w[k] = d_w_out[k] + dot(d_pooled, &kv[k * d..(k + 1) * d]);
        }
        let mean = dot(w, d_w);
        let d_u = &mut d_u[head * d..(head + 1) * d];
        for k in 0..l {
            let d_score = scale * w[k] * (d_w[k] - mean);
            let token = &kv[k * d..(k + 1) * d];
            axpy(d_u, d_score, token);
            let d_token = &mut d_kv[k * d..(k + 1) * d];
            axpy(d_token, w[k], d_pooled);
            axpy(d_token, d_score, q);
        }
    }
}

#[derive(Clone, Debug)]
struct State {
    dims: Dims,
    scale: f32,
    u: FlexTensor,
    kv: FlexTensor,
    weights: Arc<Vec<f32>>,
}

#[derive(Debug)]
struct SingleQueryBackward;

impl Backward<Flex, 2> for SingleQueryBackward {
    type State = State;

    fn backward(self, ops: Ops<State, 2>, grads: &mut Gradients, _: &mut Checkpointer) {
        let State {
            dims: Dims { h, l, d },
            scale,
            u,
            kv,
            weights,
        } = ops.state.clone();
        let grad = take_grad(grads, &ops);
        let (grad, u, kv) = (values(&grad), values(&u), values(&kv));
        let s = kv.len() / (l * d);
        let mut d_u = super::zeros(s * h * d);
        let mut d_kv = super::zeros(s * l * d);
        d_u.par_chunks_mut(h * d)
            .zip(d_kv.par_chunks_mut(l * d))
            .enumerate()
            .with_min_len(16)
            .for_each_init(Vec::new, |d_w, (seq, (d_u, d_kv))| {
                backward_sequence_simd(
                    Dims { h, l, d },
                    scale,
                    [
                        &grad[seq * h * (d + l)..][..h * (d + l)],
                        &weights[seq * h * l..][..h * l],
                        &u[seq * h * d..][..h * d],
                        &kv[seq * l * d..][..l * d],
                    ],
                    d_u,
                    d_kv,
                    d_w,
                )
            });
        give_grad(grads, &ops, 0, flex_tensor(d_u, &[s, h, d]));
        give_grad(grads, &ops, 1, flex_tensor(d_kv, &[s, l, d]));
    }
}
