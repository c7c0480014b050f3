//! The learnable risk potential field (METHOD.md, "Risk potential field").
//!
//! The eight parameters are kept in range by a softplus reparametrisation:
//! `gx, gy, d*, t* = softplus(raw)` (> 0) and `bx, by, bp, bt = 2 + softplus(raw)` (>= 2), with
//! `raw` initialised so that the field starts at the features stage's defaults. A default on the
//! bound (`bt = 2`) starts at `2 + 1e-6`, since the softplus reaches its bound only at `-inf`.
//!
//! The f64 reference of the same field is `rhp_features::risk`; this module is tested against it.
use burn::module::{Module, Param};
use burn::prelude::*;
use burn::tensor::activation::softplus;
pub use rhp_kernels::field::{FieldTensors, POW_FLOOR, pair_risk, pair_risk_with_direction};
use rhp_schemas::risk::FieldParams;

/// Smallest initial distance to the bound (a default on the bound starts this far above it).
const MIN_INIT_MARGIN: f64 = 1e-6;

/// The authors' fixed constants of the decoder's future risk on highD (AUTHORS-CODE.md,
/// section 2.4 A) at the ego speed `speed_mps`: `gx = |v|`, `gy = 0.03 |v|`,
/// `bx = 0.04 |v| + 2`, `by = 5.5`, `t* = 2 s`, `bt = 3`, and their
/// `(d_m^2 / 1 m^2)^5`, which is `(d_m / 1 m)^10`: `d* = 1 m`, `bp = 10`. Their field works
/// on bumper gaps with their own sign conventions; this is only the parameter set.
pub fn authors_highd_field(speed_mps: f64) -> FieldParams {
    let v = speed_mps.abs().max(1.0);
    FieldParams {
        gx: v,
        gy: 0.03 * v,
        bx: 0.04 * v + 2.0,
        by: 5.5,
        bp: 10.0,
        bt: 3.0,
        d_star: 1.0,
        t_star: 2.0,
    }
}

/// `softplus^-1(y) = y + ln(1 - exp(-y))`, for y > 0.
fn inv_softplus(y: f64) -> f64 {
    y + (-(-y).exp_m1()).ln()
}

/// The learnable risk field: eight raw parameters, reparametrised on use.
#[derive(Module, Debug)]
pub struct RiskField {
    /// Raw (unconstrained) parameters in [`FieldParams::NAMES`] order, shape [8].
    pub raw: Param<Tensor<1>>,
}

impl RiskField {
    /// The field on `device`, starting at `initial` (validate user input first).
    pub fn init(initial: &FieldParams, device: &Device) -> Self {
        let raw: Vec<f32> = initial
            .values()
            .iter()
            .zip(FieldParams::LOWER_BOUNDS)
            .map(|(v, lo)| inv_softplus((v - lo).max(MIN_INIT_MARGIN)) as f32)
            .collect();
        RiskField {
            raw: Param::from_tensor(Tensor::from_data(TensorData::new(raw, [8]), device)),
        }
    }

    /// The constrained parameters, shape [8], in [`FieldParams::NAMES`] order.
    pub fn values(&self) -> Tensor<1> {
        let raw = self.raw.val();
        let offsets = Tensor::<1>::from_data(
            TensorData::new(
                FieldParams::LOWER_BOUNDS
                    .iter()
                    .map(|v| *v as f32)
                    .collect(),
                [8],
            ),
            &raw.device(),
        )
        .cast(raw.dtype());
        softplus(raw, 1.0) + offsets
    }

    /// The constrained parameters as named scalars.
    pub fn params(&self) -> FieldTensors {
        FieldTensors::from_values(self.values())
    }

    /// Subjective and objective risk that vehicle j causes ego i, element-wise over any shape.
    ///
    /// Inputs are `[.., 4]` states `(x, y, vx, vy)` of i and j in one frame (m, m/s), broadcast
    /// against each other. The longitudinal axis of i is its velocity direction (the frame's x
    /// axis when i stands still). Returns `(r_s, r_o)` with the last axis removed.
    pub fn forward<const D: usize>(
        &self,
        ego: Tensor<D>,
        other: Tensor<D>,
    ) -> (Tensor<D>, Tensor<D>) {
        pair_risk(&self.params(), ego, other)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{DType, FloatDType, TensorCreationOptions};

    fn f64_tensor<const D: usize>(v: Vec<f64>, shape: [usize; D], device: &Device) -> Tensor<D> {
        let opts = TensorCreationOptions::new(device.clone()).with_dtype(DType::F64);
        Tensor::from_data(TensorData::new(v, shape), opts)
    }
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rhp_features::risk::{AgentState, pair_risk_with};

    /// Random (ego, other) pairs in a range where both fields are far from 0 and 1.
    fn random_pairs(n: usize, seed: u64) -> Vec<([f64; 4], [f64; 4])> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| {
                let ego = [
                    rng.random_range(-5.0..5.0),
                    rng.random_range(-2.0..2.0),
                    rng.random_range(15.0..35.0),
                    rng.random_range(-2.0..2.0),
                ];
                let other = [
                    ego[0] + rng.random_range(-30.0..30.0),
                    ego[1] + rng.random_range(-4.0..4.0),
                    rng.random_range(15.0..35.0),
                    rng.random_range(-2.0..2.0),
                ];
                (ego, other)
            })
            .collect()
    }

    fn reference(p: &FieldParams, ego: [f64; 4], other: [f64; 4]) -> (f64, f64) {
        let i = AgentState {
            x: ego[0],
            y: ego[1],
            vx: ego[2],
            vy: ego[3],
            heading: ego[3].atan2(ego[2]),
            width: 1.9,
        };
        let j = AgentState {
            x: other[0],
            y: other[1],
            vx: other[2],
            vy: other[3],
            heading: other[3].atan2(other[2]),
            width: 1.9,
        };
        let r = pair_risk_with(&i, &j, p);
        (r.subjective, r.objective)
    }

    fn tensors(
        pairs: &[([f64; 4], [f64; 4])],
        device: &Device,
        f64_: bool,
    ) -> (Tensor<2>, Tensor<2>) {
        let n = pairs.len();
        let ego: Vec<f64> = pairs.iter().flat_map(|p| p.0).collect();
        let other: Vec<f64> = pairs.iter().flat_map(|p| p.1).collect();
        let mk = |v: Vec<f64>| {
            let t = f64_tensor(v, [n, 4], device);
            if f64_ { t } else { t.cast(FloatDType::F32) }
        };
        (mk(ego), mk(other))
    }

    fn to_vec(t: Tensor<2>) -> Vec<f64> {
        t.cast(FloatDType::F64)
            .into_data()
            .try_to_vec::<f64>()
            .unwrap()
    }

    fn assert_close(got: &[f64], want: &[f64], rel: f64, what: &str) {
        let mut nonzero = 0;
        for (k, (g, w)) in got.iter().zip(want).enumerate() {
            assert!(
                (g - w).abs() <= rel * w.abs() + 1e-30,
                "{what}[{k}]: burn {g} vs reference {w} (rel {})",
                (g - w).abs() / w.abs()
            );
            nonzero += usize::from(*w > 1e-6);
        }
        // The random pairs must exercise the field, not only its zeros.
        assert!(
            nonzero > got.len() / 10,
            "{what}: only {nonzero} values above 1e-6"
        );
    }

    #[test]
    fn initial_values_are_the_defaults() {
        let cfg = FieldParams::defaults_at(30.0, 1.9);
        let field = RiskField::init(&cfg, &Device::flex());
        let got = field
            .values()
            .cast(FloatDType::F64)
            .into_data()
            .try_to_vec::<f64>()
            .unwrap();
        for ((g, w), name) in got.iter().zip(cfg.values()).zip(FieldParams::NAMES) {
            assert!((g - w).abs() <= 2e-6 * w.abs(), "{name}: {g} vs {w}");
        }
        // gx(30) from the cubic by hand.
        let gx = 5.1053e-4 * 27000.0 - 3.7051e-2 * 900.0 + 1.0621 * 30.0 + 1.2925;
        assert!((cfg.gx - gx).abs() < 1e-9);
        assert!((cfg.d_star - 1.9).abs() < 1e-12);
        assert!(cfg.validate().is_ok());
    }

    #[test]
    fn burn_field_equals_reference_field() {
        let cfg = FieldParams::defaults_at(27.0, 1.9);
        let device = Device::flex();
        let field = RiskField::init(&cfg, &device);
        let pairs = random_pairs(2000, 7);
        // The reference at the parameters the module holds (within 2e-6 of the defaults, see
        // `initial_values_are_the_defaults`): the f32 rounding of the stored parameters is
        // amplified by the exponents (up to ~35 here) and is not what this test is about.
        let raw64 = field.raw.val().cast(FloatDType::F64);
        let field64 = RiskField {
            raw: Param::from_tensor(raw64),
        };
        let held = field64.values().into_data().try_to_vec::<f64>().unwrap();
        let held = FieldParams {
            gx: held[0],
            gy: held[1],
            bx: held[2],
            by: held[3],
            bp: held[4],
            bt: held[5],
            d_star: held[6],
            t_star: held[7],
        };
        let (want_s, want_o): (Vec<f64>, Vec<f64>) =
            pairs.iter().map(|(e, o)| reference(&held, *e, *o)).unzip();
        // f64 evaluation of the initialised (f32-stored) parameters.
        let (e, o) = tensors(&pairs, &device, true);
        let (rs, ro) = field64.forward(e, o);
        assert_close(&to_vec(rs), &want_s, 1e-5, "subjective f64");
        assert_close(&to_vec(ro), &want_o, 1e-5, "objective f64");
        // The f32 path the model trains with: f32 rounding (~1e-7) amplified by the exponents
        // (bp = 10) allows about 1e-4 relative on the values that matter (above 1e-3).
        let (e, o) = tensors(&pairs, &device, false);
        let (rs, ro) = field.forward(e, o);
        for (got, want, what) in [
            (to_vec(rs), &want_s, "subjective f32"),
            (to_vec(ro), &want_o, "objective f32"),
        ] {
            for (k, (g, w)) in got.iter().zip(want.iter()).enumerate() {
                if *w > 1e-3 {
                    assert!((g - w).abs() <= 1e-4 * w, "{what}[{k}]: {g} vs {w}");
                } else {
                    assert!((g - w).abs() <= 1e-6, "{what}[{k}]: {g} vs {w}");
                }
            }
        }
    }

    #[test]
    fn special_cases_match_reference() {
        // Receding (t_m < 0), no relative motion, coincident positions, a standing ego.
        let cfg = FieldParams::defaults_at(25.0, 1.8);
        let device = Device::flex();
        let field = RiskField::init(&cfg, &device);
        let pairs = vec![
            ([0.0, 0.0, 20.0, 0.0], [10.0, 0.0, 25.0, 0.0]),
            ([0.0, 0.0, 20.0, 0.0], [10.0, 1.0, 20.0, 0.0]),
            ([0.0, 0.0, 20.0, 0.0], [0.0, 0.0, 10.0, 0.0]),
            ([0.0, 0.0, 0.0, 0.0], [5.0, 0.5, -1.0, 0.0]),
            ([0.0, 0.0, 20.0, 0.0], [15.0, 0.0, 15.0, 0.0]),
        ];
        let (e, o) = tensors(&pairs, &device, true);
        let raw64 = field.raw.val().cast(FloatDType::F64);
        let (rs, ro) = RiskField {
            raw: Param::from_tensor(raw64),
        }
        .forward(e, o);
        let (rs, ro) = (to_vec(rs), to_vec(ro));
        for (k, (e, o)) in pairs.iter().enumerate() {
            let (ws, wo) = reference(&cfg, *e, *o);
            assert!(
                (rs[k] - ws).abs() <= 1e-5 * ws + 1e-30,
                "rs[{k}] {} vs {ws}",
                rs[k]
            );
            assert!(
                (ro[k] - wo).abs() <= 1e-5 * wo + 1e-30,
                "ro[{k}] {} vs {wo}",
                ro[k]
            );
        }
        assert_eq!(ro[0], 0.0); // receding
        assert_eq!(ro[1], 0.0); // no relative motion
        assert!(rs[2] > 0.999_99 && ro[2] > 0.999_99); // coincident, approaching at t_m = 0
    }

    #[test]
    fn gradients_match_finite_differences() {
        let cfg = FieldParams::defaults_at(28.0, 1.9);
        let device = Device::flex().autodiff();
        let pairs = random_pairs(64, 11);
        let raw0: Vec<f64> = RiskField::init(&cfg, &Device::flex())
            .raw
            .val()
            .cast(FloatDType::F64)
            .into_data()
            .try_to_vec::<f64>()
            .unwrap();
        // Scalar objective: sum of both fields over the pairs, as a function of raw and inputs.
        type Grads = Option<(Vec<f64>, Vec<f64>)>;
        let eval = |raw: &[f64], ego_shift: f64, grad: bool| -> (f64, Grads) {
            let raw_t = f64_tensor(raw.to_vec(), [8], &device);
            let raw_t = if grad { raw_t.require_grad() } else { raw_t };
            let field = RiskField {
                raw: Param::from_tensor(raw_t.clone()),
            };
            let (e, o) = tensors(&pairs, &device, true);
            let e = e.add_scalar(0.0);
            let shift = f64_tensor(vec![ego_shift, 0.0, 0.0, 0.0], [1, 4], &device);
            let e = if grad { e.require_grad() } else { e };
            let (rs, ro) = field.forward(e.clone() + shift, o);
            let total = rs.sum() + ro.sum();
            let v = total.clone().into_scalar::<f64>();
            if !grad {
                return (v, None);
            }
            let g = total.backward();
            let g_raw = raw_t
                .grad(&g)
                .unwrap()
                .into_data()
                .try_to_vec::<f64>()
                .unwrap();
            let g_e = e.grad(&g).unwrap().into_data().try_to_vec::<f64>().unwrap();
            (v, Some((g_raw, g_e)))
        };
        let (_, grads) = eval(&raw0, 0.0, true);
        let (g_raw, g_e) = grads.unwrap();
        let h = 1e-6;
        let mut bad = Vec::new();
        for k in 0..8 {
            let mut up = raw0.clone();
            let mut dn = raw0.clone();
            up[k] += h;
            dn[k] -= h;
            let fd = (eval(&up, 0.0, false).0 - eval(&dn, 0.0, false).0) / (2.0 * h);
            if (fd - g_raw[k]).abs() > 1e-5 * fd.abs().max(1e-3) {
                bad.push(format!(
                    "{}: autodiff {} vs finite difference {fd}",
                    FieldParams::NAMES[k],
                    g_raw[k]
                ));
            }
        }
        assert!(bad.is_empty(), "{bad:?}");
        // Input gradient: shifting every ego x by h moves the sum by the sum of d/dx_i.
        let fd = (eval(&raw0, h, false).0 - eval(&raw0, -h, false).0) / (2.0 * h);
        let ad: f64 = g_e.iter().step_by(4).sum();
        assert!(
            (fd - ad).abs() <= 1e-5 * fd.abs().max(1e-3),
            "d/dx: autodiff {ad} vs fd {fd}"
        );
    }
}
// The kernels' own tests compare them with their composed twins: they need the kernels.
#[cfg(all(test, feature = "fused"))]
mod kernel_tests {
    use super::RiskField;
    use burn::module::Param;
    use burn::prelude::*;
    use burn::tensor::{Distribution, TensorData};
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rhp_kernels::risk::*;
    use rhp_schemas::risk::FieldParams;

    // One full chunk of 8 intentions and one with 5 padding lanes.
    const J: usize = 11;
    const B: usize = 3;
    const N: usize = 4;
    const E: usize = 5;

    use rhp_kernels::test_support::vals;

    fn max_abs(a: &[f32]) -> f32 {
        a.iter().fold(0.0, |m, x| m.max(x.abs()))
    }

    /// Largest difference relative to the largest magnitude of `want`.
    fn rel_err(got: &[f32], want: &[f32]) -> f32 {
        assert_eq!(got.len(), want.len());
        let diff = got
            .iter()
            .zip(want)
            .fold(0.0_f32, |m, (x, y)| m.max((x - y).abs()));
        diff / max_abs(want).max(1e-12)
    }

    /// Intentions [J, E, 4], neighbours [B, N, E, 4] and validity [B, N, E] in a realistic
    /// range, with special cases: a standing intention (j = 6), a neighbour moving exactly as
    /// intention 2 (no relative motion), one at intention 3's position (coincident), padded
    /// slots (slot 3 of item 0, every third slot elsewhere) and an item-step with no valid slot.
    fn inputs(seed: u64) -> (Vec<f32>, Vec<f32>, Vec<bool>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut inten = Vec::with_capacity(J * E * 4);
        for j in 0..J {
            for e in 0..E {
                let still = j == 6;
                inten.extend([
                    rng.random_range(-5.0..5.0) + 20.0 * e as f32,
                    rng.random_range(-2.0..2.0),
                    if still {
                        0.0
                    } else {
                        rng.random_range(15.0..35.0)
                    },
                    if still {
                        0.0
                    } else {
                        rng.random_range(-2.0..2.0)
                    },
                ]);
            }
        }
        let mut nbr = Vec::with_capacity(B * N * E * 4);
        let mut valid = Vec::with_capacity(B * N * E);
        for b in 0..B {
            for i in 0..N {
                for e in 0..E {
                    let ego = &inten[(e * 4)..(e * 4 + 4)];
                    let mut s = [
                        ego[0] + rng.random_range(-30.0..30.0),
                        ego[1] + rng.random_range(-4.0..4.0),
                        rng.random_range(15.0..35.0),
                        rng.random_range(-2.0..2.0),
                    ];
                    let of = |j: usize| &inten[(j * E + e) * 4..][..4];
                    if (b, i) == (0, 1) {
                        s[2] = of(2)[2];
                        s[3] = of(2)[3];
                    }
                    if (b, i) == (1, 2) {
                        s[0] = of(3)[0];
                        s[1] = of(3)[1];
                    }
                    nbr.extend(s);
                    valid.push(match (b, i) {
                        (0, 3) => false,
                        (2, _) if e == 4 => false,
                        (0, _) | (1, 2) => true,
                        _ => (i + e) % 3 != 0,
                    });
                }
            }
        }
        (inten, nbr, valid)
    }

    fn field(device: &Device) -> (RiskField, Tensor<1>) {
        let raw = RiskField::init(&FieldParams::defaults_at(30.0, 1.9), device)
            .raw
            .val()
            .detach()
            .require_grad();
        let field = RiskField {
            raw: Param::from_tensor(raw.clone()),
        };
        (field, raw)
    }

    type Tensors = (Tensor<3>, Tensor<4>, Tensor<3, Bool>);

    fn tensors(device: &Device, seed: u64) -> Tensors {
        let (inten, nbr, valid) = inputs(seed);
        (
            Tensor::from_data(TensorData::new(inten, [J, E, 4]), device),
            Tensor::from_data(TensorData::new(nbr, [B, N, E, 4]), device),
            Tensor::from_data(TensorData::new(valid, [B, N, E]), device),
        )
    }

    #[test]
    fn values_and_gradients_match_the_composed_path() {
        let device = Device::flex().autodiff();
        device.seed(3);
        let (inten, nbr, valid) = tensors(&device, 5);
        let w = Tensor::<4>::random([B, J, E, 2], Distribution::Normal(0.0, 1.0), &device);
        type Risk = fn(&Tensor<1>, &Tensor<3>, &Tensor<4>, &Tensor<3, Bool>) -> Tensor<4>;
        // Gradients of the raw parameters (through the softplus, as training sees them) and,
        // separately, of the constrained values as a leaf: bt sits on its bound, where the
        // softplus passes ~1e-6 of its gradient to raw, too little to check it there.
        let run = |f: Risk| {
            let (field, raw) = field(&device);
            let nbr = nbr.clone().require_grad();
            let out = f(&field.values(), &inten, &nbr, &valid);
            let grads = (out.clone() * w.clone()).sum().backward();
            let g_raw = vals(raw.grad(&grads).expect("a gradient of raw"));
            let g_nbr = vals(nbr.grad(&grads).expect("a gradient of nbr"));
            let values = field.values().detach().require_grad();
            let grads = (f(&values, &inten, &nbr, &valid) * w.clone())
                .sum()
                .backward();
            let g_values = vals(values.grad(&grads).expect("a gradient of the values"));
            (vals(out), g_raw, g_nbr, g_values)
        };
        let fused: Risk = |p, i, n, v| endpoint_risk(p, i, n, v).expect("the fused operation");
        let (ours, g_raw, g_nbr, g_values) = run(fused);
        let (want, w_raw, w_nbr, w_values) = run(endpoint_risk_composed);
        // The data must exercise both fields, not only their zeros.
        let nonzero = |k: usize| {
            want.iter()
                .skip(k)
                .step_by(2)
                .filter(|v| **v > 1e-3)
                .count()
        };
        assert!(nonzero(0) > 10 && nonzero(1) > 10, "{want:?}");
        let err = rel_err(&ours, &want);
        assert!(err < 1e-5, "values: relative error {err}");
        let err = rel_err(&g_nbr, &w_nbr);
        assert!(err < 1e-4, "gradient of nbr: relative error {err}");
        let err = rel_err(&g_raw, &w_raw);
        assert!(
            err < 1e-4,
            "gradient of raw: {g_raw:?} vs {w_raw:?} ({err})"
        );
        // Each parameter on its own scale (they differ by orders of magnitude).
        for (k, name) in rhp_schemas::risk::FieldParams::NAMES.iter().enumerate() {
            let (g, want) = (g_values[k], w_values[k]);
            let err = (g - want).abs() / want.abs().max(1e-6);
            assert!(err < 1e-4, "gradient of {name}: {g} vs {want} ({err})");
            // Every parameter gets a gradient (none is silently dropped).
            assert!(want.abs() > 1e-6, "gradient of {name}: {want}");
        }
    }

    #[test]
    fn plain_forward_matches_the_composed_path() {
        let device = Device::flex();
        let (inten, nbr, valid) = tensors(&device, 8);
        let params = RiskField::init(&FieldParams::defaults_at(30.0, 1.9), &device).values();
        let fused = endpoint_risk(&params, &inten, &nbr, &valid).expect("the fused operation");
        let want = vals(endpoint_risk_composed(&params, &inten, &nbr, &valid));
        let err = rel_err(&vals(fused), &want);
        assert!(err < 1e-5, "values: relative error {err}");
    }

    #[test]
    fn padded_slots_contribute_nothing() {
        let device = Device::flex().autodiff();
        let (inten, nbr, valid) = tensors(&device, 9);
        let params = field(&device).0.values();
        let before = vals(endpoint_risk(&params, &inten, &nbr, &valid).expect("fused"));
        // Move every padded slot somewhere else (onto the intentions' path, where it would
        // count most).
        let (_, mut moved, mask) = inputs(9);
        for (k, v) in mask.iter().enumerate() {
            if !v {
                moved[k * 4..k * 4 + 4].copy_from_slice(&[20.0, 0.5, 10.0, 1.0]);
            }
        }
        let moved = Tensor::<4>::from_data(TensorData::new(moved, [B, N, E, 4]), &device);
        let after = vals(endpoint_risk(&params, &inten, &moved, &valid).expect("fused"));
        assert_eq!(before, after);
        // Item 2 has no valid slot at the last step: no risk there.
        for j in 0..J {
            let o = ((2 * J + j) * E + 4) * 2;
            assert_eq!(&after[o..o + 2], &[0.0, 0.0]);
        }
    }
}
