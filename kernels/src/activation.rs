//! GELU as one operation on rayon's threads with a vectorisable `erf` (Flex evaluates it one
//! element at a time on one thread, forward and backward).
use super::{FlexInput, contiguous, flex_input, flex_tensor, give_grad, take_grad, values};
use burn::prelude::*;
use burn_autodiff::checkpoint::base::Checkpointer;
use burn_autodiff::grads::Gradients;
use burn_autodiff::ops::{Backward, Ops};
use burn_flex::{Flex, FlexTensor};

/// The exact GELU `x Phi(x) = x (1 + erf(x / sqrt 2)) / 2`, as `burn::tensor::activation::gelu`
/// (and `burn::nn::Gelu`); fused on Flex, Burn's elsewhere.
pub fn gelu<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    let dims = x.dims();
    match flex_input(&x) {
        Some(FlexInput::Plain(p)) => {
            super::from_plain(flex_tensor(map(values(&contiguous(&p)), gelu_value), &dims))
        }
        Some(FlexInput::Tracked(t)) => {
            let input = contiguous(t.primitive());
            let out = flex_tensor(map(values(&input), gelu_value), &dims);
            super::record(GeluBackward, [t.node()], input, out)
        }
        None => burn::tensor::activation::gelu(x),
    }
}

/// Values per parallel block of the element-wise passes.
const BLOCK: usize = 8192;

fn map(x: &[f32], f: impl Fn(f32) -> f32 + Sync) -> Vec<f32> {
    super::par_row_blocks(x.len(), 1, BLOCK, None, |i0, o| {
        super::simd(|| o.iter_mut().zip(&x[i0..]).for_each(|(o, x)| *o = f(*x)))
    })
}

/// `erf x` within 8e-7 (Abramowitz and Stegun 7.1.26, whose 1.5e-7 grows by the f32 rounding,
/// through [`super::exp`]).
#[inline(always)]
pub fn erf(x: f32) -> f32 {
    let a = x.abs();
    let t = 1.0 / (1.0 + 0.327_591_1 * a);
    let poly = t
        * (0.254_829_6
            + t * (-0.284_496_74 + t * (1.421_413_7 + t * (-1.453_152_1 + t * 1.061_405_4))));
    (1.0 - poly * super::exp(-a * a)).copysign(x)
}

const FRAC_1_SQRT_2: f32 = std::f32::consts::FRAC_1_SQRT_2;

#[inline(always)]
fn gelu_value(x: f32) -> f32 {
    0.5 * x * (1.0 + erf(x * FRAC_1_SQRT_2))
}

/// `d/dx x Phi(x) = Phi(x) + x phi(x)`.
#[inline(always)]
fn gelu_slope(x: f32) -> f32 {
    const FRAC_1_SQRT_2PI: f32 = 0.398_942_3;
    0.5 * (1.0 + erf(x * FRAC_1_SQRT_2)) + x * FRAC_1_SQRT_2PI * super::exp(-0.5 * x * x)
}

#[derive(Debug)]
struct GeluBackward;

impl Backward<Flex, 1> for GeluBackward {
    /// The input.
    type State = FlexTensor;

    fn backward(self, ops: Ops<FlexTensor, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let grad = take_grad(grads, &ops);
        let (x, g) = (values(&ops.state), values(&grad));
        let out = super::par_row_blocks(x.len(), 1, BLOCK, None, |i0, o| {
            super::simd(|| {
                o.iter_mut()
                    .zip(&g[i0..])
                    .zip(&x[i0..])
                    .for_each(|((o, g), x)| *o = g * gelu_slope(*x))
            })
        });
        let dims = ops.state.layout().shape().clone();
        give_grad(grads, &ops, 0, flex_tensor(out, &dims));
    }
}

// The kernels' own tests compare them with their composed twins: they need the kernels.
#[cfg(all(test, feature = "fused"))]
mod tests {
    use super::*;

    #[test]
    fn erf_and_the_gelu_slope_match_f64() {
        for k in -6000..=6000 {
            let x = k as f32 * 1e-3;
            let want = libm_erf(x as f64);
            assert!((erf(x) as f64 - want).abs() < 8e-7, "erf({x})");
            if x.abs() > 5.0 {
                continue; // past the reference's cut-off at erf's argument 4
            }
            let h = 1e-4;
            let g = |x: f64| 0.5 * x * (1.0 + libm_erf(x / 2f64.sqrt()));
            let slope = (g(x as f64 + h) - g(x as f64 - h)) / (2.0 * h);
            assert!((gelu_slope(x) as f64 - slope).abs() < 1e-5, "slope at {x}");
        }
    }

    /// erf in f64 by its Maclaurin series (|x| <= 6 converges in f64 within ~1e-12 after
    /// enough terms; beyond 4 it is 1 to f32 precision).
    fn libm_erf(x: f64) -> f64 {
        if x.abs() > 4.0 {
            return x.signum();
        }
        let (mut term, mut sum) = (x, x);
        for n in 1..200 {
            term *= -x * x / n as f64;
            sum += term / (2 * n + 1) as f64;
        }
        sum * 2.0 / std::f64::consts::PI.sqrt()
    }

    #[test]
    fn fused_gelu_matches_burns_values_and_the_exact_gradient() {
        let device = Device::flex().autodiff();
        device.seed(5);
        let normal = burn::tensor::Distribution::Normal(0.0, 2.0);
        let x = Tensor::<2>::random([37, 129], normal, &device).require_grad();
        let ours = gelu(x.clone());
        let burns = burn::tensor::activation::gelu(x.clone());
        // erf's 8e-7 times |x| / 2, |x| up to ~8 here.
        let diff: f32 = (ours.clone() - burns).abs().max().into_scalar();
        assert!(diff < 4e-6, "{diff}");
        let grads = ours.sum().backward();
        let g: Vec<f32> = x.grad(&grads).unwrap().into_data().iter::<f32>().collect();
        let xs: Vec<f32> = x.into_data().iter::<f32>().collect();
        for (g, x) in g.iter().zip(&xs) {
            let x = *x as f64;
            let phi = (-0.5 * x * x).exp() / (2.0 * std::f64::consts::PI).sqrt();
            let want = 0.5 * (1.0 + libm_erf(x / 2f64.sqrt())) + x * phi;
            assert!(
                (*g as f64 - want).abs() < 2e-6,
                "gelu'({x}) = {g}, want {want}"
            );
        }
        // Plain Flex (inference) takes the same fused forward.
        let plain = Tensor::<2>::random([5, 7], normal, &Device::flex());
        let diff: f32 = (gelu(plain.clone()) - burn::tensor::activation::gelu(plain))
            .abs()
            .max()
            .into_scalar();
        assert!(diff < 4e-6, "{diff}");
    }
}
