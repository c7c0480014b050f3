//! Gradient clipping by the global norm of a group of parameters, as PyTorch's
//! `clip_grad_norm_` does: every gradient of the group is scaled by
//! `min(1, max_norm / (norm + 1e-6))`, where `norm` is the L2 norm of all of the group's
//! gradients taken together, so the direction of the whole update is kept.
//!
//! Burn's `GradientClippingConfig::Norm` clips each tensor on its own (its norm against the
//! bound), which changes the direction of the update; it is kept as [`ClipScope::PerTensor`]
//! for runs trained with it (runs from before this module read as per-tensor).
//!
//! Also the sum of gradients computed on several devices ([`sum_on`]): a global norm needs
//! the whole batch's gradient, so a data-parallel step adds the shards' gradients first.
use burn::module::{Module, ModuleVisitor, Param, ParamId};
use burn::optim::GradientsParams;
use burn::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::HashSet;

/// PyTorch's guard against a zero norm in `clip_grad_norm_`.
const NORM_EPS: f64 = 1e-6;

/// What a clipping bound applies to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ClipScope {
    /// The global norm over the whole model, or over each of the model's clipping groups
    /// (the authors' network: encoder, endpoint predictor, decoder), as `clip_grad_norm_`.
    Global,
    /// Each parameter tensor against the bound on its own (Burn's `GradientClipping::Norm`).
    PerTensor,
}

impl ClipScope {
    /// The names, as `config.json` and `--form clip=` take them.
    pub const NAMES: [&str; 2] = ["global", "per-tensor"];
}

impl std::str::FromStr for ClipScope {
    type Err = String;

    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "global" => Ok(ClipScope::Global),
            "per-tensor" => Ok(ClipScope::PerTensor),
            other => Err(format!(
                "clipping `{other}`: expected {}",
                ClipScope::NAMES.join(" or ")
            )),
        }
    }
}

pub use crate::params::param_ids;

/// Sum of squares of the gradients of `module`'s parameters (those in `only`, if given).
struct SquaredNorm<'a> {
    grads: &'a GradientsParams,
    only: Option<&'a HashSet<ParamId>>,
    total: Option<Tensor<1>>,
}

impl ModuleVisitor for SquaredNorm<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if self.only.is_some_and(|ids| !ids.contains(&param.id)) {
            return;
        }
        if let Some(g) = self.grads.get::<D>(param.id) {
            let s = g.square().sum();
            self.total = Some(match self.total.take() {
                Some(t) => t + s,
                None => s,
            });
        }
    }
}

/// Scales the gradients of the visited parameters (those in `only`, if given) by `factor`.
struct Scale<'a> {
    grads: &'a mut GradientsParams,
    only: Option<&'a HashSet<ParamId>>,
    factor: f32,
}

impl ModuleVisitor for Scale<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if self.only.is_some_and(|ids| !ids.contains(&param.id)) {
            return;
        }
        if let Some(g) = self.grads.remove::<D>(param.id) {
            self.grads.register(param.id, g.mul_scalar(self.factor));
        }
    }
}

/// The L2 norm of all gradients of `module`'s parameters in `only` (all of them if `None`),
/// taken together; 0 without any gradient.
pub fn global_norm<M: Module>(
    grads: &GradientsParams,
    module: &M,
    only: Option<&HashSet<ParamId>>,
) -> f64 {
    let mut v = SquaredNorm {
        grads,
        only,
        total: None,
    };
    module.visit(&mut v);
    v.total
        .map_or(0.0, |t| f64::from(t.into_scalar::<f32>()).max(0.0).sqrt())
}

/// Clips the gradients of `module`'s parameters in `only` (all if `None`) to a global L2 norm
/// of at most `max_norm`, as `torch.nn.utils.clip_grad_norm_`; returns the norm before
/// clipping. `max_norm <= 0` leaves the gradients as they are.
pub fn clip_global_norm<M: Module>(
    grads: &mut GradientsParams,
    module: &M,
    max_norm: f64,
    only: Option<&HashSet<ParamId>>,
) -> f64 {
    let norm = global_norm(grads, module, only);
    if max_norm > 0.0 {
        let coef = max_norm / (norm + NORM_EPS);
        if coef < 1.0 {
            module.visit(&mut Scale {
                grads,
                only,
                factor: coef as f32,
            });
        }
    }
    norm
}

/// The sum of the per-device gradients `parts` of `module`'s parameters, on `device`.
pub fn sum_on<M: Module>(
    parts: Vec<GradientsParams>,
    module: &M,
    device: &Device,
) -> GradientsParams {
    struct Sum<'a> {
        parts: &'a mut [GradientsParams],
        out: GradientsParams,
        device: &'a Device,
    }
    impl ModuleVisitor for Sum<'_> {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            let mut total: Option<Tensor<D>> = None;
            for part in self.parts.iter_mut() {
                if let Some(g) = part.remove::<D>(param.id) {
                    let g = g.to_device(self.device);
                    total = Some(match total.take() {
                        Some(t) => t + g,
                        None => g,
                    });
                }
            }
            if let Some(t) = total {
                self.out.register(param.id, t);
            }
        }
    }
    let mut parts = parts;
    let mut v = Sum {
        parts: &mut parts,
        out: GradientsParams::new(),
        device,
    };
    module.visit(&mut v);
    v.out
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::module::Param;

    #[derive(Module, Debug)]
    struct Two {
        a: Param<Tensor<2>>,
        b: Param<Tensor<1>>,
    }

    fn two(dev: &Device) -> Two {
        Two {
            a: Param::from_tensor(Tensor::from_data(
                TensorData::new(vec![1.0f32, -2.0, 0.5, 3.0], [2, 2]),
                dev,
            )),
            b: Param::from_tensor(Tensor::from_data(
                TensorData::new(vec![0.25f32, -1.0], [2]),
                dev,
            )),
        }
    }

    /// The gradients of `loss = sum(w_a * a) + sum(w_b * b)`: exactly `w_a` and `w_b`.
    fn grads_of(m: &Two, wa: [f32; 4], wb: [f32; 2], dev: &Device) -> GradientsParams {
        let ta = Tensor::<2>::from_data(TensorData::new(wa.to_vec(), [2, 2]), dev);
        let tb = Tensor::<1>::from_data(TensorData::new(wb.to_vec(), [2]), dev);
        let loss = (m.a.val() * ta).sum() + (m.b.val() * tb).sum();
        GradientsParams::from_grads(loss.backward(), m)
    }

    fn host<const D: usize>(g: &GradientsParams, id: ParamId) -> Vec<f32> {
        g.get::<D>(id)
            .unwrap()
            .into_data()
            .try_to_vec::<f32>()
            .unwrap()
    }

    #[test]
    fn clipping_bounds_the_global_norm_and_keeps_the_direction() {
        let dev = Device::flex().autodiff();
        let m = two(&dev);
        let (wa, wb) = ([3.0, 4.0, 0.0, 12.0], [0.0, 84.0]);
        // |g| = sqrt(9 + 16 + 144 + 7056) = 85.
        let mut g = grads_of(&m, wa, wb, &dev);
        let norm = clip_global_norm(&mut g, &m, 5.0, None);
        assert!((norm - 85.0).abs() < 1e-4, "{norm}");
        let (ga, gb) = (host::<2>(&g, m.a.id), host::<1>(&g, m.b.id));
        let after = global_norm(&g, &m, None);
        assert!(after <= 5.0 + 1e-5 && after > 4.999, "{after}");
        // Every component scaled by the same factor 5 / 85.
        let f = 5.0 / (85.0 + 1e-6);
        for (x, w) in ga.iter().chain(&gb).zip(wa.iter().chain(&wb)) {
            assert!((x - w * f as f32).abs() < 1e-5, "{x} vs {w} * {f}");
        }
        // Per-tensor clipping (Burn's) would have left `a` (norm 13) at 5 / 13 of itself and
        // `b` at 5 / 84: another direction. Below the bound nothing changes.
        let mut g = grads_of(&m, wa, wb, &dev);
        let norm = clip_global_norm(&mut g, &m, 100.0, None);
        assert!((norm - 85.0).abs() < 1e-4);
        assert_eq!(host::<1>(&g, m.b.id), vec![0.0, 84.0]);
    }

    #[test]
    fn a_group_is_clipped_on_its_own_norm() {
        let dev = Device::flex().autodiff();
        let m = two(&dev);
        let mut g = grads_of(&m, [3.0, 4.0, 0.0, 0.0], [0.0, 84.0], &dev);
        let only: HashSet<ParamId> = [m.a.id].into_iter().collect();
        let norm = clip_global_norm(&mut g, &m, 1.0, Some(&only));
        assert!((norm - 5.0).abs() < 1e-5, "{norm}");
        let ga = host::<2>(&g, m.a.id);
        assert!(
            (ga[0] - 0.6).abs() < 1e-5 && (ga[1] - 0.8).abs() < 1e-5,
            "{ga:?}"
        );
        // The other tensor is outside the group: untouched.
        assert_eq!(host::<1>(&g, m.b.id), vec![0.0, 84.0]);
    }

    #[test]
    fn per_device_gradients_sum_to_the_whole_batch() {
        let dev = Device::flex().autodiff();
        let m = two(&dev);
        let g1 = grads_of(&m, [1.0, 2.0, 3.0, 4.0], [5.0, 6.0], &dev);
        let g2 = grads_of(&m, [0.5, 0.5, 0.5, 0.5], [-5.0, 1.0], &dev);
        let s = sum_on(vec![g1, g2], &m, &dev.clone().without_autodiff());
        assert_eq!(host::<2>(&s, m.a.id), vec![1.5, 2.5, 3.5, 4.5]);
        assert_eq!(host::<1>(&s, m.b.id), vec![0.0, 7.0]);
        assert_eq!(param_ids(&m), vec![m.a.id, m.b.id]);
        assert_eq!("per-tensor".parse::<ClipScope>(), Ok(ClipScope::PerTensor));
        assert!(
            "tensor"
                .parse::<ClipScope>()
                .unwrap_err()
                .contains("global")
        );
    }
}
