//! Exponential moving average (EMA) of the trained weights, the evaluation copy of diffusion- and
//! flow-matching policies (Diffusion Policy, lerobot's `use_ema`): after every optimiser step,
//! `θ_ema ← d·θ_ema + (1 − d)·θ` with the warmed-up decay `d = min(decay, (1 + s)/(10 + s))`, so the
//! average is not dominated by the random initial weights early in a run.
//!
//! The average lives off autodiff (on the training device's inner device) and has the model's
//! parameter ids, so it saves, loads and runs exactly like the trained model.

use std::collections::HashMap;

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param, ParamId};
use burn::prelude::*;

use crate::model::PolicyModel;

/// The decay used after optimiser step `step` (0-based) for a configured `decay`.
pub fn warmed_decay(decay: f64, step: usize) -> f64 {
    decay.min((1.0 + step as f64) / (10.0 + step as f64))
}

/// Every float parameter of a module, flattened, by id.
struct Flatten(HashMap<ParamId, Tensor<1>>);

impl ModuleVisitor for Flatten {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let t = param.val();
        let n = t.shape().num_elements();
        self.0.insert(param.id, t.reshape([n]));
    }
}

/// `ema ← d·ema + (1 − d)·current`, parameter by parameter (matched by id).
struct Blend {
    current: HashMap<ParamId, Tensor<1>>,
    decay: f64,
}

impl ModuleMapper for Blend {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let Some(current) = self.current.remove(&param.id) else { return param };
        let d = self.decay;
        param.map(|ema| {
            let dims = ema.dims();
            ema.mul_scalar(d).add(current.reshape(dims).mul_scalar(1.0 - d))
        })
    }
}

/// Moves `ema` towards `current` (both off autodiff, same structure) with decay `decay`.
pub fn update(ema: PolicyModel, current: &PolicyModel, decay: f64) -> PolicyModel {
    let mut flat = Flatten(HashMap::new());
    current.visit(&mut flat);
    ema.map(&mut Blend { current: flat.0, decay })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::PolicyConfig;

    fn values(m: &PolicyModel) -> Vec<f32> {
        let mut flat = Flatten(HashMap::new());
        m.visit(&mut flat);
        let mut ids: Vec<_> = flat.0.keys().copied().collect();
        ids.sort_by_key(|id| id.val());
        ids.iter().flat_map(|id| flat.0[id].clone().try_into_vec_as::<f32>().expect("f32")).collect()
    }

    struct Times(f64);

    impl ModuleMapper for Times {
        fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
            let k = self.0;
            param.map(|t| t.mul_scalar(k))
        }
    }

    #[test]
    fn the_decay_warms_up_and_caps() {
        assert!((warmed_decay(0.999, 0) - 0.1).abs() < 1e-12);
        assert!((warmed_decay(0.999, 90) - 91.0 / 100.0).abs() < 1e-12);
        assert_eq!(warmed_decay(0.999, 1_000_000), 0.999);
        assert_eq!(warmed_decay(0.0, 5), 0.0);
    }

    #[test]
    fn an_update_blends_every_parameter_by_its_id() {
        let device = Device::flex();
        let c = PolicyConfig::tiny();
        let a = PolicyModel::new_seeded(&c, 1, &device).expect("a");
        // The same structure and ids as `a`, other values: a copy of `a` with every weight doubled.
        let doubled = a.clone().map(&mut Times(2.0));
        let (va, vb) = (values(&a), values(&doubled));
        assert!(va.iter().any(|v| *v != 0.0));
        for (x, y) in va.iter().zip(&vb) {
            assert!((y - 2.0 * x).abs() <= 1e-6 * x.abs().max(1.0), "{x} {y}");
        }
        let mixed = values(&update(a.clone(), &doubled, 0.75));
        for ((x, y), m) in va.iter().zip(&vb).zip(&mixed) {
            let want = 0.75 * x + 0.25 * y;
            assert!((m - want).abs() <= 1e-6 * want.abs().max(1.0), "{m} vs {want}");
        }
        assert_eq!(values(&update(a.clone(), &doubled, 1.0)), va, "decay 1 keeps the average");
        let follow = values(&update(a, &doubled, 0.0));
        for (f, y) in follow.iter().zip(&vb) {
            assert!((f - y).abs() <= 1e-6 * y.abs().max(1.0), "decay 0 follows the model");
        }
    }
}
