//! Collision-aware safety envelope (issue 16 item 4): the committed allowed-collision matrix is what its
//! generator gives, known colliding segments are refused with the pair and the sample named, free ones
//! pass, the sampling bound holds, and the executor refuses a colliding chunk before sending anything.

use std::path::Path;

use trihands_robot::collision::acm::sample_allowed_collisions;
use trihands_robot::collision::{
    CollisionChecker, CollisionConfig, CollisionPair, CollisionSpec, Obstacle, ObstacleShape, Scene,
};
use trihands_robot::kinematics::{HOME, READY};
use trihands_robot::{ArmModel, Joints, SafetyViolation, ZeroConvention};

fn model() -> ArmModel {
    ArmModel::piper(ZeroConvention::V1_6_3).expect("model")
}

const ACM_PATH: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/src/collision/piper_acm.json");

#[test]
fn the_committed_allowed_collision_matrix_is_what_its_generator_gives() {
    let committed = CollisionSpec::piper_acm().expect("embedded ACM");
    let bodies = CollisionSpec::piper_bodies().expect("embedded shapes");
    let fresh = sample_allowed_collisions(&model(), &bodies, 10_000, 16).expect("sampling");
    if std::env::var_os("TRIHANDS_REGENERATE").is_some() {
        let text = serde_json::to_string_pretty(&fresh).expect("json") + "\n";
        let tmp = format!("{ACM_PATH}.tmp");
        std::fs::write(&tmp, text).expect("write");
        std::fs::rename(&tmp, ACM_PATH).expect("rename");
        return;
    }
    assert_eq!(committed, fresh, "regenerate with TRIHANDS_REGENERATE=1 cargo test --test collision");
}
