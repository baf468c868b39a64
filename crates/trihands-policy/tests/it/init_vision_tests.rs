//! `TrainConfig::init_vision`: HF SigLIP weights are the trainer's starting point, a tower of another
//! shape is a typed error naming the tensor, and the trained weights (not re-imported ones) survive
//! checkpoint save and resume (issue 20).

use std::path::PathBuf;

use trihands_policy::burn::module::{Module, ModuleVisitor, Param};
use trihands_policy::burn::prelude::*;
use trihands_policy::config::SiglipConfig;
use trihands_policy::import::load_siglip_safetensors;
use trihands_policy::siglip::SiglipVision;
use trihands_policy::synthetic::SyntheticTask;
use trihands_policy::{PolicyConfig, PolicyError, PolicyStats, TrainConfig, Trainer};

use crate::common::{dev, host};

const DIR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../fixtures/policy/siglip_tiny");

/// Every float parameter of a module, flattened in visiting order.
struct Collect(Vec<Vec<f32>>);

impl ModuleVisitor for Collect {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        self.0.push(host(param.val()));
    }
}

fn params(tower: &SiglipVision) -> Vec<Vec<f32>> {
    let mut c = Collect(Vec::new());
    tower.visit(&mut c);
    c.0
}

/// The tiny policy with the fixture's tower, read from its `config.json`.
fn fixture_config() -> PolicyConfig {
    let vision = SiglipConfig::from_hf_config(&PathBuf::from(format!("{DIR}/config.json"))).expect("config.json");
    PolicyConfig { vision, ..PolicyConfig::tiny() }
}

fn train(init: Option<PathBuf>) -> TrainConfig {
    TrainConfig {
        steps: 4,
        batch_size: 2,
        warmup_steps: 1,
        lr_vision: 1e-3,
        seed: 3,
        init_vision: init,
        ..TrainConfig::default()
    }
}

#[test]
fn the_fixture_config_reads_as_the_tower_that_wrote_it() {
    let c = fixture_config().vision;
    assert_eq!(
        (c.hidden_size, c.intermediate_size, c.num_hidden_layers, c.num_attention_heads, c.image_size, c.patch_size),
        (32, 48, 2, 4, 16, 4)
    );
    let dir = tempfile::tempdir().expect("tmp");
    let bad = dir.path().join("config.json");
    std::fs::write(&bad, r#"{"hidden_size": 32, "hidden_act": "relu"}"#).expect("write");
    assert!(SiglipConfig::from_hf_config(&bad).is_err());
}

#[test]
fn imported_weights_are_the_starting_point_and_survive_save_and_resume() {
    let dir = tempfile::tempdir().expect("tmp");
    // A copy, so that the resumed run can prove it does not read the file again.
    let weights = dir.path().join("model.safetensors");
    std::fs::copy(format!("{DIR}/model.safetensors"), &weights).expect("copy");
    let c = fixture_config();
    let mut reference = SiglipVision::new(&c.vision, &dev());
    load_siglip_safetensors(&mut reference, &weights).expect("load");
    let imported = params(&reference);
    let stats = PolicyStats::identity(&c);
    let random = Trainer::new(c.clone(), train(None), stats.clone(), &dev()).expect("random");
    assert_ne!(params(&random.model.vision_tower), imported);
    let mut t = Trainer::new(c.clone(), train(Some(weights.clone())), stats, &dev()).expect("trainer");
    assert_eq!(params(&t.model.vision_tower), imported, "the trainer starts from the file's weights");
    let mut task = SyntheticTask::new(&c).expect("task");
    for _ in 0..2 {
        t.step(&mut task).expect("step");
    }
    let trained = params(&t.model.vision_tower);
    assert_ne!(trained, imported, "training moved the tower");
    let ck = dir.path().join("ck");
    t.save_checkpoint(&ck).expect("save");
    std::fs::remove_file(&weights).expect("rm");
    let mut resumed = Trainer::resume(&ck, &dev()).expect("resume does not need the SigLIP file");
    assert_eq!(resumed.train.init_vision.as_deref(), Some(weights.as_path()));
    assert_eq!(params(&resumed.model.vision_tower), trained, "resumed from the trained weights");
    // The resumed run continues exactly as the uninterrupted one.
    let a = t.step(&mut task).expect("step");
    let b = resumed.step(&mut task).expect("step");
    assert_eq!(a, b);
    // A fresh trainer with the file gone is an I/O error naming it.
    let err = Trainer::new(c.clone(), train(Some(weights.clone())), PolicyStats::identity(&c), &dev())
        .err()
        .expect("missing file");
    assert!(err.to_string().contains("model.safetensors"), "{err}");
}

#[test]
fn a_tower_of_another_shape_is_refused_naming_the_tensor() {
    let weights = PathBuf::from(format!("{DIR}/model.safetensors"));
    // PolicyConfig::tiny's tower has an MLP of 64, the file's 48.
    let c = PolicyConfig::tiny();
    let err = Trainer::new(c.clone(), train(Some(weights.clone())), PolicyStats::identity(&c), &dev())
        .err()
        .expect("shape mismatch");
    match &err {
        PolicyError::WeightShape { tensor, expected, found, path } => {
            assert_eq!(tensor, "encoder.layers.0.mlp.fc1.weight");
            assert_eq!(expected, &vec![64, 32]);
            assert_eq!(found, "[48, 32]");
            assert_eq!(path, &weights);
        }
        other => panic!("expected WeightShape, got {other}"),
    }
    // A larger grid: the position table differs.
    let mut big = fixture_config();
    big.vision.image_size = 32;
    let err = Trainer::new(big.clone(), train(Some(weights)), PolicyStats::identity(&big), &dev())
        .err()
        .expect("grid mismatch");
    assert!(err.to_string().contains("embeddings.position_embedding.weight"), "{err}");
}
