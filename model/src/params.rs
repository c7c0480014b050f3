//! A module's float parameters by id: their ids in visiting order, their values and their
//! gradients on the host (for clipping groups, exports and the comparisons with PyTorch).
use burn::module::{Module, ModuleVisitor, Param, ParamId};
use burn::optim::GradientsParams;
use burn::prelude::*;
use std::collections::HashMap;

/// The float parameter ids of `module` (every parameter, trainable or not), in visiting order.
pub fn param_ids<M: Module>(module: &M) -> Vec<ParamId> {
    struct Ids(Vec<ParamId>);
    impl ModuleVisitor for Ids {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            self.0.push(param.id);
        }
    }
    let mut ids = Ids(Vec::new());
    module.visit(&mut ids);
    ids.0
}

/// The values of every float parameter of `module`, row-major, by id.
pub fn values_by_id<M: Module>(module: &M) -> HashMap<ParamId, Vec<f32>> {
    struct Values(HashMap<ParamId, Vec<f32>>);
    impl ModuleVisitor for Values {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if let Ok(v) = param.val().into_data().convert::<f32>().try_to_vec::<f32>() {
                self.0.insert(param.id, v);
            }
        }
    }
    let mut v = Values(HashMap::new());
    module.visit(&mut v);
    v.0
}

/// The gradients in `grads` of `module`'s float parameters, row-major, by id (parameters
/// without a gradient are absent).
pub fn grads_by_id<M: Module>(module: &M, grads: &GradientsParams) -> HashMap<ParamId, Vec<f32>> {
    struct Grads<'a>(&'a GradientsParams, HashMap<ParamId, Vec<f32>>);
    impl ModuleVisitor for Grads<'_> {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if let Some(g) = self.0.get::<D>(param.id)
                && let Ok(v) = g.into_data().convert::<f32>().try_to_vec::<f32>()
            {
                self.1.insert(param.id, v);
            }
        }
    }
    let mut v = Grads(grads, HashMap::new());
    module.visit(&mut v);
    v.1
}
