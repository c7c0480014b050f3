//! The profiler's endpoint risk (`Profiler::endpoint_risk` with both fields) as
//! one operation: per batch item `b`, intention `j` and horizon step `e`, the subjective and
//! objective risk fields of [`crate::field::pair_risk`] summed over the valid neighbour slots.
//!
//! Composed from Burn's operations this is some sixty elementwise operations over a
//! [B, J, N, E] grid, each allocating its output and recording a graph node, most of them with
//! a backward pass of their own. Here the forward pass is one loop over the grid, 8 intentions at
//! a time in vector lanes (branch-free, through the vectorisable [`super::ln`] and
//! [`super::exp_or_zero`]), and the backward pass recomputes each pair's intermediates and
//! differentiates them by hand, one pair at a time (there libm's scalar `powf` and a branch
//! past the pairs without objective risk are faster).
use super::{FlexInput, contiguous, flex_input, flex_tensor, give_grad, take_grad, values};
use crate::field::{FieldTensors, pair_risk};
use burn::prelude::*;
use burn::tensor::DType;
use burn_autodiff::checkpoint::base::Checkpointer;
use burn_autodiff::grads::Gradients;
use burn_autodiff::ops::{Backward, Ops};
use burn_flex::{Flex, FlexTensor};
use rayon::prelude::*;
use rhp_schemas::risk::MIN_REL_SPEED_SQ;
use std::sync::Arc;

/// Floor of a base raised to a learnable power, as the composed field's.
const POW_FLOOR: f32 = crate::field::POW_FLOOR as f32;
/// [`MIN_REL_SPEED_SQ`] as the composed path compares it (`lower_elem` on f32 values).
const MIN_SPEED_SQ: f32 = MIN_REL_SPEED_SQ as f32;

/// Indices of the parameters in [`rhp_schemas::risk::FieldParams::NAMES`] order.
const GX: usize = 0;
const GY: usize = 1;
const BX: usize = 2;
const BY: usize = 3;
const BP: usize = 4;
const BT: usize = 5;
const D_STAR: usize = 6;
const T_STAR: usize = 7;

/// `R[b, j, e] = sum over neighbour slots i with valid[b, i, e] of (r_s, r_o)(intentions[j, e],
/// nbr[b, i, e])`, as `Profiler::endpoint_risk` with both fields: `params` [8] (the
/// constrained parameters, `RiskField::values` order), `intentions` [J, E, 4]
/// (ego states; constant: they get no gradient), `nbr` [B, N, E, 4] (neighbour states), `valid`
/// [B, N, E] (false: a padded slot, which contributes 0) -> [B, J, E, 2] (subjective, then
/// objective). Gradients flow to `params` and `nbr`.
///
/// `None` off Flex, on inputs other than f32, on inconsistent shapes and on degenerate sizes
/// (any of B, J, N, E zero), where the caller composes the same maths from Burn's operations.
pub fn endpoint_risk(
    params: &Tensor<1>,
    intentions: &Tensor<3>,
    nbr: &Tensor<4>,
    valid: &Tensor<3, Bool>,
) -> Option<Tensor<4>> {
    let [j, e, four] = intentions.dims();
    let [b, n, e2, four2] = nbr.dims();
    if params.dims() != [8]
        || four != 4
        || four2 != 4
        || e != e2
        || valid.dims() != [b, n, e]
        || b == 0
        || j == 0
        || n == 0
        || e == 0
    {
        return None;
    }
    if [params.dtype(), intentions.dtype(), nbr.dtype()]
        .iter()
        .any(|d| *d != DType::F32)
    {
        return None;
    }
    let dims = Dims { j, n, e };
    // Intentions are constants whichever way they are held.
    let intentions = match flex_input(intentions)? {
        FlexInput::Plain(t) => contiguous(&t),
        FlexInput::Tracked(t) => contiguous(t.primitive()),
    };
    // Built once; the backward pass reuses them.
    let egos = Egos::new(values(&intentions), dims);
    let valid: Vec<bool> = valid.clone().into_data().iter::<bool>().collect();
    match (flex_input(params)?, flex_input(nbr)?) {
        (FlexInput::Plain(p), FlexInput::Plain(nbr)) => {
            let p = param_values(&p);
            let nbr = contiguous(&nbr);
            let out = forward(&p, &egos, values(&nbr), &valid, dims);
            Some(super::from_plain(flex_tensor(out, &[b, j, e, 2])))
        }
        (FlexInput::Tracked(p_ad), FlexInput::Tracked(nbr_ad)) => {
            let p = param_values(p_ad.primitive());
            let nbr = contiguous(nbr_ad.primitive());
            let out = forward(&p, &egos, values(&nbr), &valid, dims);
            let state = State {
                dims,
                params: p,
                egos: Arc::new(egos),
                nbr,
                valid: Arc::new(valid),
            };
            let out = flex_tensor(out, &[b, j, e, 2]);
            Some(super::record(
                EndpointRiskBackward,
                [p_ad.node(), nbr_ad.node()],
                state,
                out,
            ))
        }
        _ => None,
    }
}

/// [`endpoint_risk`] composed from Burn's operations through [`crate::field::pair_risk`]: the
/// path of every other backend, and the tests' reference.
pub fn endpoint_risk_composed(
    params: &Tensor<1>,
    intentions: &Tensor<3>,
    nbr: &Tensor<4>,
    valid: &Tensor<3, Bool>,
) -> Tensor<4> {
    let [b, n, e, _] = nbr.dims();
    let j = intentions.dims()[0];
    let rp = FieldTensors::from_values(params.clone());
    let ego = intentions.clone().reshape([1, j, 1, e, 4]);
    let other = nbr.clone().reshape([b, 1, n, e, 4]);
    let (rs, ro) = pair_risk(&rp, ego, other);
    let pad = valid
        .clone()
        .bool_not()
        .reshape([b, 1, n, e, 1])
        .expand([b as i64, j as i64, n as i64, e as i64, 1]);
    let sum = |r: Tensor<5>| -> Tensor<4> {
        r.mask_fill(pad.clone(), 0.0)
            .sum_dim(2)
            .reshape([b, j, e, 1])
    };
    Tensor::cat(vec![sum(rs), sum(ro)], 3)
}

/// The endpoint risks split by direction: [B, J, E, 8] = subjective (front, rear, left,
/// right), then objective (the same), each the sum over valid neighbours of the risk times the
/// positive part of the unit vector from the intention towards the neighbour, projected on the
/// intention's own axes (along its velocity). Composed from Burn's operations on every backend.
pub fn endpoint_risk_directional(
    params: &Tensor<1>,
    intentions: &Tensor<3>,
    nbr: &Tensor<4>,
    valid: &Tensor<3, Bool>,
) -> Tensor<4> {
    let [b, n, e, _] = nbr.dims();
    let j = intentions.dims()[0];
    let rp = FieldTensors::from_values(params.clone());
    let ego = intentions.clone().reshape([1, j, 1, e, 4]);
    let other = nbr.clone().reshape([b, 1, n, e, 4]);
    let (rs, ro, [along, across]) = crate::field::pair_risk_with_direction(&rp, ego, other);
    let pad = valid
        .clone()
        .bool_not()
        .reshape([b, 1, n, e, 1])
        .expand([b as i64, j as i64, n as i64, e as i64, 1]);
    let parts = [
        along.clone().clamp_min(0.0),
        along.neg().clamp_min(0.0),
        across.clone().clamp_min(0.0),
        across.neg().clamp_min(0.0),
    ];
    let mut out = Vec::with_capacity(8);
    for r in [rs, ro] {
        for part in &parts {
            out.push(
                (r.clone() * part.clone())
                    .mask_fill(pad.clone(), 0.0)
                    .sum_dim(2)
                    .reshape([b, j, e, 1]),
            );
        }
    }
    Tensor::cat(out, 3)
}

/// Intentions, neighbour slots and horizon steps (the batch size follows from the buffers).
#[derive(Clone, Copy, Debug)]
struct Dims {
    j: usize,
    n: usize,
    e: usize,
}

/// The eight parameter values of a [8] tensor.
fn param_values(t: &FlexTensor) -> [f32; 8] {
    let t = contiguous(t);
    let mut p = [0.0_f32; 8];
    p.copy_from_slice(values(&t));
    p
}

/// Intentions per 8-lane chunk: the chunks of [`Egos`] hold 8 intentions each.
const LANES: usize = 8;

/// The ego states of the intentions lane by lane: per horizon step `e` and chunk of
/// [`LANES`] intentions, their x, y, vx, vy and heading (cos, sin), with the last chunk padded
/// by copies of the last intention (whose results are dropped, and whose gradients are
/// weighted by 0).
#[derive(Debug)]
struct Egos {
    /// `[E][chunks][6][LANES]`.
    lanes: Vec<[[f32; LANES]; 6]>,
    chunks: usize,
}

impl Egos {
    /// From the intentions `[J, E, 4]`.
    fn new(intentions: &[f32], Dims { j, e, .. }: Dims) -> Self {
        let chunks = j.div_ceil(LANES);
        let mut lanes = Vec::with_capacity(e * chunks);
        for ei in 0..e {
            for c in 0..chunks {
                let lane = |l: usize| {
                    let ji = (c * LANES + l).min(j - 1);
                    let ego = &intentions[(ji * e + ei) * 4..][..4];
                    let (cos, sin) = heading(ego[2], ego[3]);
                    [ego[0], ego[1], ego[2], ego[3], cos, sin]
                };
                let by_lane: [[f32; 6]; LANES] = std::array::from_fn(lane);
                lanes.push(std::array::from_fn(|k| {
                    std::array::from_fn(|l| by_lane[l][k])
                }));
            }
        }
        Self { lanes, chunks }
    }

    fn chunk(&self, ei: usize, c: usize) -> &[[f32; LANES]; 6] {
        &self.lanes[ei * self.chunks + c]
    }
}

/// The heading (cos, sin) of a velocity: the frame's x axis when it stands still.
fn heading(vx: f32, vy: f32) -> (f32, f32) {
    let speed_sq = vx * vx + vy * vy;
    if speed_sq < MIN_SPEED_SQ {
        (1.0, 0.0)
    } else {
        let speed = speed_sq.sqrt();
        (vx / speed, vy / speed)
    }
}

/// Burn's `sign`: 0 at 0 (where `f32::signum` gives ±1), so `abs` has derivative 0 there.
#[inline(always)]
fn sign(x: f32) -> f32 {
    if x > 0.0 {
        1.0
    } else if x < 0.0 {
        -1.0
    } else {
        0.0
    }
}

/// `max(u, POW_FLOOR)^b` and its derivatives in `u` and `b` as Burn's `clamp_min` and `powf`
/// give them: `b max(u, floor)^(b-1)` where `u >= floor` (0 below: the clamp's mask), and
/// `max(u, floor)^b ln max(u, floor)`. Through libm: for the backward pass, one pair at a time.
#[inline(always)]
fn pow_and_grads(u: f32, b: f32) -> (f32, f32, f32) {
    let uc = u.max(POW_FLOOR);
    let v = uc.powf(b);
    let du = if u >= POW_FLOOR {
        b * uc.powf(b - 1.0)
    } else {
        0.0
    };
    (v, du, v * uc.ln())
}

/// `max(u, POW_FLOOR)^b` as `e^(b ln u)` through [`super::ln`] and [`super::exp_or_zero`]:
/// no libm calls, so that the forward pass's lanes vectorise (libm's scalar `powf` is faster
/// one value at a time, in the backward pass).
#[inline(always)]
fn pow_lanes(u: f32, b: f32) -> f32 {
    let uc = if u > POW_FLOOR { u } else { POW_FLOOR };
    super::exp_or_zero(b * super::ln(uc))
}

/// The relative state of one (ego, other) pair and the ego's axes.
#[derive(Clone, Copy)]
struct Pair {
    /// `p_i - p_j`.
    dx: f32,
    dy: f32,
    /// `v_i - v_j`.
    wx: f32,
    wy: f32,
    /// The ego's heading (cos, sin).
    cos: f32,
    sin: f32,
}

/// The pair of lane `l` of an ego chunk and the other's state `[x, y, vx, vy]`.
#[inline(always)]
fn pair(ego: &[[f32; LANES]; 6], l: usize, other: &[f32; 4]) -> Pair {
    Pair {
        dx: ego[0][l] - other[0],
        dy: ego[1][l] - other[1],
        wx: ego[2][l] - other[2],
        wy: ego[3][l] - other[3],
        cos: ego[4][l],
        sin: ego[5][l],
    }
}

/// The closest approach of a pair: `(t_m, d_m, |w|^2, applies)`, where `applies` is false
/// where the objective field is 0 (no relative motion, or diverging: `t_m < 0`). Branch-free
/// (the lanes vectorise): without relative motion `|w|^2` is replaced by 1, so that the
/// values stay finite where they are not used.
#[inline(always)]
fn approach(q: &Pair) -> (f32, f32, f32, bool) {
    let w_sq = q.wx * q.wx + q.wy * q.wy;
    // NaN counts as moving, as the composed `lower_elem` mask lets it through.
    let moving = w_sq >= MIN_SPEED_SQ || w_sq.is_nan();
    let w_sq = if moving { w_sq } else { 1.0 };
    let t_m = -(q.dx * q.wx + q.dy * q.wy) / w_sq;
    let d_m = (q.dx * q.wy - q.dy * q.wx).abs() / w_sq.sqrt();
    // `t_m = -0` (coincident positions) is not diverging, as in the composed `lower_elem(0)`.
    (t_m, d_m, w_sq, moving && (t_m >= 0.0 || t_m.is_nan()))
}

/// The subjective field `exp(-(|d_lon / gx|^bx + |d_lat / gy|^by))` and the objective field
/// `exp(-((d_m / d*)^bp + (t_m / t*)^bt))` (0 where [`approach`] does not apply) of one pair.
#[inline(always)]
fn risks(p: &[f32; 8], q: &Pair) -> (f32, f32) {
    let d_lon = q.dx * q.cos + q.dy * q.sin;
    let d_lat = q.dy * q.cos - q.dx * q.sin;
    let px = pow_lanes((d_lon / p[GX]).abs(), p[BX]);
    let py = pow_lanes((d_lat / p[GY]).abs(), p[BY]);
    let (t_m, d_m, _, applies) = approach(q);
    let pm = pow_lanes(d_m / p[D_STAR], p[BP]);
    let pt = pow_lanes(t_m / p[T_STAR], p[BT]);
    let ro = super::exp_or_zero(-(pm + pt));
    (
        super::exp_or_zero(-(px + py)),
        if applies { ro } else { 0.0 },
    )
}

/// The output [B, J, E, 2].
fn forward(p: &[f32; 8], egos: &Egos, nbr: &[f32], valid: &[bool], dims: Dims) -> Vec<f32> {
    let Dims { j, n, e } = dims;
    let b = valid.len() / (n * e);
    let mut out = super::zeros(b * j * e * 2);
    out.par_chunks_mut(j * e * 2)
        .enumerate()
        .for_each(|(bi, out)| item_forward_simd(p, egos, nbr, valid, dims, bi, out));
    out
}

super::simd_kernel!(item_forward_simd(
    p: &[f32; 8],
    egos: &Egos,
    nbr: &[f32],
    valid: &[bool],
    dims: Dims,
    bi: usize,
    out: &mut [f32],
) => item_forward);

/// The risks of batch item `bi` into its `out` [J, E, 2], 8 intentions at a time.
#[inline(always)]
fn item_forward(
    p: &[f32; 8],
    egos: &Egos,
    nbr: &[f32],
    valid: &[bool],
    Dims { j, n, e }: Dims,
    bi: usize,
    out: &mut [f32],
) {
    for ei in 0..e {
        for c in 0..egos.chunks {
            let ego = egos.chunk(ei, c);
            let (mut rs, mut ro) = ([0.0_f32; LANES], [0.0_f32; LANES]);
            // Slots in order, as the composed `sum_dim` adds them.
            for ni in 0..n {
                let slot = (bi * n + ni) * e + ei;
                if !valid[slot] {
                    continue;
                }
                let other: &[f32; 4] = nbr[slot * 4..][..4].try_into().expect("4 values");
                for l in 0..LANES {
                    let (s, o) = risks(p, &pair(ego, l, other));
                    rs[l] += s;
                    ro[l] += o;
                }
            }
            for l in 0..LANES.min(j - c * LANES) {
                let o = &mut out[((c * LANES + l) * e + ei) * 2..][..2];
                o[0] = rs[l];
                o[1] = ro[l];
            }
        }
    }
}

/// The gradient of `g_s r_s + g_o r_o` of one pair, by hand through the same steps as
/// [`risks`]: `(d_other, d_params)`, the other's state `[x, y, vx, vy]` and the parameters.
#[inline(always)]
fn pair_grads(p: &[f32; 8], q: &Pair, [g_s, g_o]: [f32; 2]) -> ([f32; 4], [f32; 8]) {
    let mut d_p = [0.0_f32; 8];

    // Subjective: rs = exp(-(Px + Py)), Px = pow(|d_lon / gx|, bx), Py likewise.
    let d_lon = q.dx * q.cos + q.dy * q.sin;
    let d_lat = q.dy * q.cos - q.dx * q.sin;
    let (ux, uy) = (d_lon / p[GX], d_lat / p[GY]);
    let (px, dpx_du, dpx_db) = pow_and_grads(ux.abs(), p[BX]);
    let (py, dpy_du, dpy_db) = pow_and_grads(uy.abs(), p[BY]);
    let h = -g_s * (-(px + py)).exp(); // d/d(Px + Py)
    d_p[BX] = h * dpx_db;
    d_p[BY] = h * dpy_db;
    let d_ux = h * dpx_du * sign(ux);
    let d_uy = h * dpy_du * sign(uy);
    // u = d / g: du/dd = 1 / g, du/dg = -u / g.
    d_p[GX] = -d_ux * ux / p[GX];
    d_p[GY] = -d_uy * uy / p[GY];
    let (d_lon_g, d_lat_g) = (d_ux / p[GX], d_uy / p[GY]);
    let mut d_dx = d_lon_g * q.cos - d_lat_g * q.sin;
    let mut d_dy = d_lon_g * q.sin + d_lat_g * q.cos;

    // Objective: ro = exp(-(Pm + Pt)), Pm = pow(d_m / d*, bp), Pt = pow(t_m / t*, bt); pairs
    // where it does not apply (no relative motion, diverging) have ro = 0 and no gradient
    // (skipped: this runs one pair at a time, where a branch saves the work). t_m >= 0 where
    // it applies, where the composed `clamp_min(0)` passes its gradient.
    let (mut d_wx, mut d_wy) = (0.0_f32, 0.0_f32);
    let (t_m, d_m, w_sq, applies) = approach(q);
    if applies {
        let (um, ut) = (d_m / p[D_STAR], t_m / p[T_STAR]);
        let (pm, dpm_du, dpm_db) = pow_and_grads(um, p[BP]);
        let (pt, dpt_du, dpt_db) = pow_and_grads(ut, p[BT]);
        let h = -g_o * (-(pm + pt)).exp();
        d_p[BP] = h * dpm_db;
        d_p[BT] = h * dpt_db;
        let (d_um, d_ut) = (h * dpm_du, h * dpt_du);
        d_p[D_STAR] = -d_um * um / p[D_STAR];
        d_p[T_STAR] = -d_ut * ut / p[T_STAR];
        let (d_dm, d_tm) = (d_um / p[D_STAR], d_ut / p[T_STAR]);
        // d_m = |cross| / sqrt(W), cross = dx wy - dy wx, W = wx^2 + wy^2.
        let cross = q.dx * q.wy - q.dy * q.wx;
        let d_cross = d_dm * sign(cross) / w_sq.sqrt();
        // t_m = -D / W, D = dx wx + dy wy.
        let d_dot = -d_tm / w_sq;
        let d_w_sq = -d_dm * d_m / (2.0 * w_sq) - d_tm * t_m / w_sq;
        d_dx += d_cross * q.wy + d_dot * q.wx;
        d_dy += -d_cross * q.wx + d_dot * q.wy;
        d_wx = -d_cross * q.dy + d_dot * q.dx + 2.0 * d_w_sq * q.wx;
        d_wy = d_cross * q.dx + d_dot * q.dy + 2.0 * d_w_sq * q.wy;
    }

    // dx = x_i - x_j and so on: the other's state enters with a minus sign.
    ([-d_dx, -d_dy, -d_wx, -d_wy], d_p)
}

#[derive(Clone, Debug)]
struct State {
    dims: Dims,
    params: [f32; 8],
    /// The intentions (constants) lane by lane, as the forward pass used them.
    egos: Arc<Egos>,
    nbr: FlexTensor,
    valid: Arc<Vec<bool>>,
}

#[derive(Debug)]
struct EndpointRiskBackward;

impl Backward<Flex, 2> for EndpointRiskBackward {
    type State = State;

    fn backward(self, ops: Ops<State, 2>, grads: &mut Gradients, _: &mut Checkpointer) {
        let State {
            dims: Dims { j, n, e },
            params: p,
            egos,
            nbr,
            valid,
        } = ops.state.clone();
        let grad = take_grad(grads, &ops);
        let (grad, nbr) = (values(&grad), values(&nbr));
        let b = valid.len() / (n * e);
        let mut d_nbr = super::zeros(b * n * e * 4);
        // Each batch item writes its own neighbours' gradient; the parameters' gradient is
        // summed per item (in f64: it adds up B J N E terms), then across items.
        let dims = Dims { j, n, e };
        let d_params = d_nbr
            .par_chunks_mut(n * e * 4)
            .enumerate()
            .map(|(bi, d_nbr)| item_backward_simd(&p, &egos, [grad, nbr], &valid, dims, bi, d_nbr))
            .collect::<Vec<[f64; 8]>>();
        // Summed in batch order, not in rayon's reduction tree: the same on every run.
        let mut total = [0.0_f64; 8];
        for item in &d_params {
            total.iter_mut().zip(item).for_each(|(t, x)| *t += x);
        }
        let d_params: Vec<f32> = total.iter().map(|v| *v as f32).collect();
        give_grad(grads, &ops, 0, flex_tensor(d_params, &[8]));
        give_grad(grads, &ops, 1, flex_tensor(d_nbr, &[b, n, e, 4]));
    }
}

super::simd_kernel!(item_backward_simd(
    p: &[f32; 8],
    egos: &Egos,
    inputs: [&[f32]; 2],
    valid: &[bool],
    dims: Dims,
    bi: usize,
    d_nbr: &mut [f32],
) -> [f64; 8] => item_backward);

/// The backward pass of batch item `bi`: from the output's gradient and the neighbours, adds
/// into its neighbours' gradient `d_nbr` [N, E, 4] (zeroed) and returns its parameters'
/// gradient (per intention in f32, summed over intentions in f64).
///
/// One intention at a time: over 8-intention lanes, as [`item_forward`], LLVM left this
/// larger body scalar, and without the branch of [`pair_grads`] it ran at half the speed.
#[inline(always)]
fn item_backward(
    p: &[f32; 8],
    egos: &Egos,
    [grad, nbr]: [&[f32]; 2],
    valid: &[bool],
    Dims { j, n, e }: Dims,
    bi: usize,
    d_nbr: &mut [f32],
) -> [f64; 8] {
    let mut total = [0.0_f64; 8];
    for ji in 0..j {
        let mut d_p = [0.0_f32; 8];
        for ei in 0..e {
            let ego = egos.chunk(ei, ji / LANES);
            let g = &grad[((bi * j + ji) * e + ei) * 2..][..2];
            for ni in 0..n {
                let slot = (bi * n + ni) * e + ei;
                if !valid[slot] {
                    continue;
                }
                let other: &[f32; 4] = nbr[slot * 4..][..4].try_into().expect("4 values");
                let (d_o, d_q) = pair_grads(p, &pair(ego, ji % LANES, other), [g[0], g[1]]);
                let local = (ni * e + ei) * 4;
                d_nbr[local..local + 4]
                    .iter_mut()
                    .zip(d_o)
                    .for_each(|(d, x)| *d += x);
                d_p.iter_mut().zip(d_q).for_each(|(d, x)| *d += x);
            }
        }
        total.iter_mut().zip(d_p).for_each(|(t, d)| *t += d as f64);
    }
    total
}
