//! The risk potential field's formula on tensors (METHOD.md, "Risk potential field"): the
//! subjective and objective risk of a pair of agent states for given constrained parameters,
//! composed from Burn's operations. It is the composed twin of the fused endpoint risk
//! ([`crate::risk`]) and what the model's learnable field (`rhp_model::rhp::risk_field`)
//! evaluates; its f64 reference is `rhp_features::risk`.
use burn::prelude::*;
use rhp_schemas::risk::MIN_REL_SPEED_SQ;

/// Floor of a base raised to a learnable power, so that `0^b` has a finite gradient in `b`.
pub const POW_FLOOR: f64 = 1e-12;

/// The eight constrained parameters as tensors of shape [1] (broadcastable scalars).
#[derive(Debug, Clone)]
pub struct FieldTensors {
    /// gx (m).
    pub gx: Tensor<1>,
    /// gy (m).
    pub gy: Tensor<1>,
    /// bx.
    pub bx: Tensor<1>,
    /// by.
    pub by: Tensor<1>,
    /// bp.
    pub bp: Tensor<1>,
    /// bt.
    pub bt: Tensor<1>,
    /// d* (m).
    pub d_star: Tensor<1>,
    /// t* (s).
    pub t_star: Tensor<1>,
}

impl FieldTensors {
    /// The parameters of `values` [8], in `FieldParams::NAMES` order.
    pub fn from_values(values: Tensor<1>) -> Self {
        let p = |i: usize| values.clone().narrow(0, i, 1);
        FieldTensors {
            gx: p(0),
            gy: p(1),
            bx: p(2),
            by: p(3),
            bp: p(4),
            bt: p(5),
            d_star: p(6),
            t_star: p(7),
        }
    }
}

fn bcast<const D: usize>(p: &Tensor<1>) -> Tensor<D> {
    p.clone().reshape([1; D])
}

fn pow<const D: usize>(base: Tensor<D>, exponent: &Tensor<1>) -> Tensor<D> {
    base.clamp_min(POW_FLOOR).powf(bcast::<D>(exponent))
}

/// The field of parameters `p` (the learnable field's forward pass); the last axis of the result has size 1.
pub fn pair_risk<const D: usize>(
    p: &FieldTensors,
    ego: Tensor<D>,
    other: Tensor<D>,
) -> (Tensor<D>, Tensor<D>) {
    let (rs, ro, _) = pair_risk_with_direction(p, ego, other);
    (rs, ro)
}

/// [`pair_risk`] and the unit vector from i towards j in i's axes `(along, across)` (zero
/// where the two coincide), whose positive and negative parts split a risk into its front /
/// rear and left / right components (METHOD.md, "Direction").
pub fn pair_risk_with_direction<const D: usize>(
    p: &FieldTensors,
    ego: Tensor<D>,
    other: Tensor<D>,
) -> (Tensor<D>, Tensor<D>, [Tensor<D>; 2]) {
    let comp = |t: &Tensor<D>, k: usize| t.clone().narrow(D - 1, k, 1);
    let (xi, yi, vxi, vyi) = (comp(&ego, 0), comp(&ego, 1), comp(&ego, 2), comp(&ego, 3));
    let (xj, yj, vxj, vyj) = (
        comp(&other, 0),
        comp(&other, 1),
        comp(&other, 2),
        comp(&other, 3),
    );
    // d = p_i - p_j, w = v_i - v_j.
    let dx = xi - xj;
    let dy = yi - yj;
    let wx = vxi.clone() - vxj;
    let wy = vyi.clone() - vyj;

    // i's axes from its velocity (frame x axis when it stands still).
    let speed_sq = vxi.clone().square() + vyi.clone().square();
    let still = speed_sq.clone().lower_elem(MIN_REL_SPEED_SQ);
    let speed = speed_sq.mask_fill(still.clone(), 1.0).sqrt();
    let cos = (vxi / speed.clone()).mask_fill(still.clone(), 1.0);
    let sin = (vyi / speed).mask_fill(still, 0.0);
    let d_lon = dx.clone() * cos.clone() + dy.clone() * sin.clone();
    let d_lat = dy.clone() * cos - dx.clone() * sin;
    // j - i = -d; its length, 1 where the two coincide (then both components are 0).
    let dist_sq = d_lon.clone().square() + d_lat.clone().square();
    let dist = dist_sq
        .clone()
        .mask_fill(dist_sq.lower_elem(POW_FLOOR), 1.0)
        .sqrt();
    let toward = [-d_lon.clone() / dist.clone(), -d_lat.clone() / dist];

    let rs = (-(pow((d_lon / bcast::<D>(&p.gx)).abs(), &p.bx)
        + pow((d_lat / bcast::<D>(&p.gy)).abs(), &p.by)))
    .exp();

    let w_sq = wx.clone().square() + wy.clone().square();
    let no_motion = w_sq.clone().lower_elem(MIN_REL_SPEED_SQ);
    let w_sq_safe = w_sq.mask_fill(no_motion.clone(), 1.0);
    let t_m = -(dx.clone() * wx.clone() + dy.clone() * wy.clone()) / w_sq_safe.clone();
    let d_m = (dx * wy - dy * wx).abs() / w_sq_safe.sqrt();
    let diverging = t_m.clone().lower_elem(0.0);
    let ro = (-(pow(d_m / bcast::<D>(&p.d_star), &p.bp)
        + pow(t_m.clamp_min(0.0) / bcast::<D>(&p.t_star), &p.bt)))
    .exp();
    let ro = ro.mask_fill(no_motion.bool_or(diverging), 0.0);
    (rs, ro, toward)
}
