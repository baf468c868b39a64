//! Parameter counts, masks and the backbone's information flow.

use proptest::prelude::*;
use trihands_policy::backbone::{MASKED, block_bias};
use trihands_policy::burn::module::Module;
use trihands_policy::burn::prelude::*;
use trihands_policy::config::{EgoBridgeConfig, PAPER_TOTAL_PARAMS, SiglipConfig};
use trihands_policy::model::PolicyModel;
use trihands_policy::synthetic::SyntheticTask;
use trihands_policy::train::step_rng;
use trihands_policy::{Embodiment, NormStats, PolicyConfig, PolicyStats, Variant};

use crate::common::{dev, host, max_abs_diff};

#[test]
fn siglip_so400m_has_412_442_352_params() {
    assert_eq!(SiglipConfig::so400m_patch14_224().num_params(), 412_442_352);
}

#[test]
fn allocated_tiny_models_match_analytic_counts() {
    for v in
        [Variant::Separate, Variant::SharedHeads, Variant::ClsToken, Variant::EgoBridge(EgoBridgeConfig::default())]
    {
        let c = PolicyConfig::tiny().with_variant(v.clone());
        let m = PolicyModel::new(&c, &dev()).expect("tiny model");
        assert_eq!(m.num_params(), c.num_params(), "variant {v:?}");
        assert_eq!(m.vision_tower.num_params(), c.vision.num_params());
    }
}

/// The paper config's total, with the breakdown explained in the crate report: the stated
/// architecture (SigLIP 412,442,352 + 6-layer experts + hidden-1024 heads) gives 845,901,572;
/// the paper's 1,362,151,162 is 516,249,590 more, close to PaliGemma's unused 257,152×2048
/// token table (526,647,296) that the PyTorch pi0 code instantiates.
#[test]
fn paper_config_total_is_reported_and_explained() {
    let c = PolicyConfig::paper();
    let b = c.param_breakdown();
    assert_eq!(b.vision_tower, 412_442_352);
    assert_eq!(b.backbone, 415_289_344, "three experts × 6 layers + final norms (policy.md §2.2)");
    assert_eq!(b.projector, 1152 * 2048 + 2048);
    assert_eq!(b.time_mlp, 3_147_776);
    let total = c.num_params();
    assert_eq!(total, b.total());
    assert_eq!(total, PAPER_OURS_TOTAL);
    assert_eq!(PAPER_TOTAL_PARAMS - total, PAPER_TOTAL_PARAMS - PAPER_OURS_TOTAL);
    // with the PaliGemma vocabulary table the gap shrinks to a few million (head sizes unknown)
    let vocab = 257_152 * 2048;
    assert!(total + vocab > PAPER_TOTAL_PARAMS - 25_000_000 && total + vocab < PAPER_TOTAL_PARAMS + 25_000_000);
}

const PAPER_OURS_TOTAL: usize = 845_901_572;

#[test]
fn block_mask_is_pi0_prefix_state_actions() {
    let (tv, tp, ta) = (3, 1, 2);
    let t = tv + tp + ta;
    let mut valid = vec![true; t];
    valid[2] = false; // a masked-out (e.g. missing wrist) vision token
    let b = host(block_bias(1, tv, tp, ta, &valid, &dev()));
    let allowed = |q: usize, k: usize| b[q * t + k] == 0.0;
    for q in 0..t {
        for k in 0..t {
            let bq = if q < tv {
                0
            } else if q < tv + tp {
                1
            } else {
                2
            };
            let bk = if k < tv {
                0
            } else if k < tv + tp {
                1
            } else {
                2
            };
            assert_eq!(allowed(q, k), bk <= bq && k != 2, "q {q} k {k}");
            if !allowed(q, k) {
                assert_eq!(b[q * t + k], MASKED);
            }
        }
    }
}

fn obs_batch(c: &PolicyConfig, e: Embodiment, b: usize, seed: u64) -> trihands_policy::TrainBatch {
    let task = SyntheticTask::new(c).expect("task");
    task.batch(e, b, &mut step_rng(seed, 0))
}

/// Prefix tokens never see proprio or actions; a masked wrist camera has no influence.
#[test]
fn information_flow_follows_the_mask() {
    let c = PolicyConfig::tiny();
    let d = dev();
    let m = PolicyModel::new_seeded(&c, 3, &d).expect("model");
    let stats = PolicyStats::identity(&c);
    let batch = obs_batch(&c, Embodiment::Robot, 2, 1);
    let obs = batch.obs.to_tensors(&c, &stats, &d).expect("obs");
    let prefix = m.encode_vision(&obs).expect("prefix");
    let x1 = Tensor::<3>::zeros([2, c.horizon, c.robot.action_dim], &d);
    let x2 = Tensor::<3>::ones([2, c.horizon, c.robot.action_dim], &d);
    let tv = prefix.tokens.dims()[1];
    let run = |x: Tensor<3>, p: Tensor<2>| {
        let (v, _) = m.velocity(&prefix, p, x, &[0.5, 0.7], Embodiment::Robot).expect("velocity");
        v
    };
    // velocity depends on actions and proprio
    let v1 = host(run(x1.clone(), obs.proprio.clone()));
    let v2 = host(run(x2.clone(), obs.proprio.clone()));
    assert!(max_abs_diff(&v1, &v2) > 1e-4);
    // backbone vision outputs are independent of the action/proprio tokens
    let p_tok = Tensor::<3>::zeros([2, 1, c.backbone.proprio.width], &d);
    let a1 = Tensor::<3>::zeros([2, c.horizon, c.backbone.action.width], &d);
    let a2 = Tensor::<3>::ones([2, c.horizon, c.backbone.action.width], &d);
    let bias = block_bias(2, tv, 1, c.horizon, &prefix.valid, &d);
    let [va, pa, _] = m.backbone.forward([prefix.tokens.clone(), p_tok.clone(), a1], bias.clone());
    let [vb, pb, _] =
        m.backbone.forward([prefix.tokens.clone(), p_tok.clone().add_scalar(1.0), a2.clone()], bias.clone());
    assert!(max_abs_diff(&host(va), &host(vb)) < 1e-5, "vision tokens saw proprio/actions");
    let [_, pc, _] = m.backbone.forward([prefix.tokens.clone(), p_tok, a2], bias);
    let pc = host(pc);
    assert!(max_abs_diff(&host(pa), &pc) < 1e-5, "proprio token saw actions");
    assert!(max_abs_diff(&host(pb), &pc) > 1e-5);
    // wrist tokens flagged invalid do not influence anything
    let mut o1 = batch.obs.clone();
    o1.wrist_valid = vec![false; 2];
    let mut o2 = o1.clone();
    if let Some(w) = o2.wrist.as_mut() {
        w.data.iter_mut().for_each(|v| *v = 1.0 - *v);
    }
    let vel = |o: &trihands_policy::Observation| {
        let t = o.to_tensors(&c, &stats, &d).expect("obs");
        let p = m.encode_vision(&t).expect("prefix");
        host(m.velocity(&p, t.proprio, x1.clone(), &[0.5, 0.5], Embodiment::Robot).expect("v").0)
    };
    assert!(max_abs_diff(&vel(&o1), &vel(&o2)) < 1e-5);
    let mut o3 = o2.clone();
    o3.wrist_valid = vec![true; 2];
    assert!(max_abs_diff(&vel(&o2), &vel(&o3)) > 1e-5);
}

#[test]
fn bad_shapes_are_errors_not_panics() {
    let c = PolicyConfig::tiny();
    let d = dev();
    let m = PolicyModel::new(&c, &d).expect("model");
    let stats = PolicyStats::identity(&c);
    let mut batch = obs_batch(&c, Embodiment::Human, 2, 2);
    batch.obs.proprio.pop();
    assert!(batch.obs.to_tensors(&c, &stats, &d).is_err());
    let mut bad = PolicyConfig::tiny();
    bad.backbone.num_heads = 3;
    bad.backbone.num_kv_heads = 2;
    assert!(PolicyModel::new(&bad, &d).is_err());
    let ok = obs_batch(&c, Embodiment::Human, 2, 2);
    let obs = ok.obs.to_tensors(&c, &stats, &d).expect("obs");
    let prefix = m.encode_vision(&obs).expect("prefix");
    let x = Tensor::<3>::zeros([2, c.horizon, c.robot.action_dim], &d);
    assert!(m.velocity(&prefix, obs.proprio, x, &[0.5, 0.5], Embodiment::Human).is_err());
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]
    #[test]
    fn norm_stats_round_trip(vals in proptest::collection::vec(-100.0f32..100.0, 3..60)) {
        let d = 3;
        let n = vals.len() / d * d;
        let v = &vals[..n];
        let s = NormStats::from_data(v, d).expect("stats");
        let z = s.normalize(v).expect("norm");
        let back = s.denormalize(&z).expect("denorm");
        for (a, b) in v.iter().zip(&back) {
            prop_assert!((a - b).abs() <= 1e-3 * (1.0 + a.abs()));
        }
    }
}
