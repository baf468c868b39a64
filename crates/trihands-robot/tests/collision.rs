//! Collision-aware safety envelope (issue 16 item 4): the committed allowed-collision matrix is what its
//! generator gives, known colliding segments are refused with the pair and the sample named, free ones
//! pass, the sampling bound holds, and the executor refuses a colliding chunk before sending anything.

use trihands_robot::collision::acm::sample_allowed_collisions;
use trihands_robot::collision::{
    CollisionChecker, CollisionConfig, CollisionPair, CollisionSpec, Obstacle, ObstacleShape, Scene,
};
use trihands_robot::kinematics::{HOME, READY};
use trihands_robot::safety::CollisionRefusal;
use trihands_robot::{ArmModel, Joints, SafetyViolation, ZeroConvention};

fn model() -> ArmModel {
    ArmModel::piper(ZeroConvention::V1_6_3).expect("model")
}

const ACM_PATH: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/src/collision/piper_acm.json");

#[test]
fn the_committed_allowed_collision_matrix_is_what_its_generator_gives() {
    let committed = CollisionSpec::piper_acm().expect("embedded ACM");
    let bodies = CollisionSpec::piper_bodies().expect("embedded shapes");
    let fresh =
        sample_allowed_collisions(&model(), &bodies, &CollisionConfig::default(), 10_000, 16).expect("sampling");
    if std::env::var_os("TRIHANDS_REGENERATE").is_some() {
        let text = serde_json::to_string_pretty(&fresh).expect("json") + "\n";
        let tmp = format!("{ACM_PATH}.tmp");
        std::fs::write(&tmp, text).expect("write");
        std::fs::rename(&tmp, ACM_PATH).expect("rename");
        return;
    }
    assert_eq!(committed, fresh, "regenerate with TRIHANDS_REGENERATE=1 cargo test --test collision");
}

fn checker(scene: Scene, config: CollisionConfig) -> CollisionChecker {
    CollisionChecker::new(&model(), &CollisionSpec::piper(scene, config).expect("spec"))
}

fn refusal(c: &CollisionChecker, q0: &Joints, q1: &Joints) -> (CollisionPair, f64) {
    match c.check_segment(7, q0, q1) {
        Err(SafetyViolation::Collision(r)) => {
            let CollisionRefusal { step, pair, t, joints_rad, distance_m, required_m, margin_m } = *r;
            assert_eq!(step, 7);
            assert!((0.0..=1.0).contains(&t) && distance_m < required_m, "{t} {distance_m}");
            assert!(required_m == margin_m || required_m == margin_m + CollisionConfig::default().tolerance_m);
            let expect: Joints = std::array::from_fn(|k| q0[k] + t * (q1[k] - q0[k]));
            assert!(joints_rad.iter().zip(&expect).all(|(a, b)| (a - b).abs() < 1e-12), "the sample's joints");
            (pair, t)
        }
        other => panic!("expected a collision, got {other:?}"),
    }
}

/// Folding the gripper back into the base (a known self-collision) with no obstacles at all.
const FOLDED_INTO_BASE: Joints = [0.0, 2.0, -0.3, 0.0, 0.8, 0.0];
/// Reaching down through the table (TCP below z = 0).
const THROUGH_TABLE: Joints = [0.0, 2.5, -0.6, 0.0, 1.0, 0.0];

#[test]
fn colliding_segments_are_refused_naming_the_pair_and_the_sample() {
    let free = checker(Scene::default(), CollisionConfig::default());
    // The folded configuration itself (a zero-length segment), and the move into it from READY.
    let (pair, _) = refusal(&free, &FOLDED_INTO_BASE, &FOLDED_INTO_BASE);
    assert!(matches!(pair, CollisionPair::SelfCollision { .. }), "{pair}");
    let (pair, t) = refusal(&free, &READY, &FOLDED_INTO_BASE);
    assert!(matches!(&pair, CollisionPair::SelfCollision { a, .. } if a == "base_link"), "{pair} at {t}");
    assert!(
        free.check_configuration(&READY).expect("query").is_none()
            && free.check_configuration(&HOME).expect("query").is_none()
    );
    assert!(
        free.check_configuration(&[0.0; 6]).expect("query").is_none(),
        "the folded zero pose is allowed (default pairs)"
    );

    assert!(model().base_from_tcp(&THROUGH_TABLE).translation.vector.z < 0.0);
    let table = checker(Scene::table(), CollisionConfig::default());
    let (pair, _) = refusal(&table, &READY, &THROUGH_TABLE);
    assert!(matches!(&pair, CollisionPair::Obstacle { obstacle, .. } if obstacle == "table"), "{pair}");

    // A ball on the path of a short, otherwise free move.
    let target: Joints = [0.3, 1.4, -1.2, 0.0, 0.6, 0.0];
    table.check_segment(0, &READY, &target).expect("free without the ball");
    let mid: Joints = std::array::from_fn(|k| 0.5 * (READY[k] + target[k]));
    let centre = model().base_from_tcp(&mid).translation.vector;
    let mut scene = Scene::table();
    scene.obstacles.push(Obstacle {
        name: "ball".into(),
        shape: ObstacleShape::Sphere { centre_m: [centre.x, centre.y, centre.z], radius_m: 0.02 },
        ignore_links: Vec::new(),
    });
    let (pair, t) = refusal(&checker(scene, CollisionConfig::default()), &READY, &target);
    assert!(matches!(&pair, CollisionPair::Obstacle { obstacle, .. } if obstacle == "ball"), "{pair}");
    assert!(t < 1.0, "before the end: {t}");
}

#[test]
fn scene_files_load_and_bad_ones_name_the_file_and_the_obstacle() {
    let dir = tempfile::tempdir().expect("tmp");
    let path = dir.path().join("scene.json");
    let json = r#"{"obstacles": [
        {"name": "table", "shape": {"half_space": {"normal": [0, 0, 1], "offset_m": 0}}, "ignore_links": ["base_link"]},
        {"name": "shelf", "shape": {"cuboid": {"centre_m": [0.3, 0.3, 0.2], "half_extents_m": [0.1, 0.05, 0.2], "rpy_rad": [0, 0, 0.3]}}}
    ]}"#;
    std::fs::write(&path, json).expect("write");
    let scene = Scene::load(&path).expect("valid scene");
    assert_eq!(scene.obstacles.len(), 2);
    CollisionSpec::piper(scene, CollisionConfig::default()).expect("spec");
    std::fs::write(&path, json.replace("0.05", "-0.05")).expect("write");
    let err = Scene::load(&path).expect_err("negative size").to_string();
    assert!(err.contains("scene.json") && err.contains("obstacle 1") && err.contains("shelf"), "{err}");
    std::fs::write(&path, json.replace("\"half_space\"", "\"plane\"")).expect("write");
    let err = Scene::load(&path).expect_err("unknown shape").to_string();
    assert!(err.contains("scene.json") && err.contains("line"), "{err}");
    let mut bad = Scene::table();
    bad.obstacles[0].ignore_links = vec!["link9".into()];
    assert!(CollisionSpec::piper(bad, CollisionConfig::default()).is_err(), "unknown ignored link");
    let loose = CollisionConfig { margin_m: 0.01, tolerance_m: 0.02 };
    assert!(CollisionSpec::piper(Scene::table(), loose).is_err(), "tolerance above the margin");
    let none = CollisionConfig { margin_m: 0.01, tolerance_m: 0.0 };
    assert!(CollisionSpec::piper(Scene::table(), none).is_err(), "no tolerance: advancement might not end");
}

#[test]
fn the_executor_refuses_a_chunk_that_moves_into_an_obstacle() {
    use trihands_robot::executor::{ActionChunk, ActionStep, demo_base_from_camera};
    use trihands_robot::{ChunkExecutor, ExecutorConfig, Grasp, SafetyEnvelope};
    let m = model();
    let base_from_camera = demo_base_from_camera();
    let tcp = m.base_from_tcp(&READY);
    let goal = trihands_geometry::Pose::from_parts(
        (tcp.translation.vector + nalgebra::Vector3::new(0.0, 0.0, 0.02)).into(),
        tcp.rotation,
    );
    let chunk = ActionChunk {
        steps: vec![ActionStep { camera_from_tcp: base_from_camera.inverse() * goal, grasp: Grasp::Open }],
    };
    let plan = |envelope: SafetyEnvelope| {
        ChunkExecutor::new(m.clone(), base_from_camera, ExecutorConfig::default(), envelope).plan(&chunk, &READY)
    };
    let on_table = SafetyEnvelope::default().with_collision(CollisionSpec::piper_on_table().expect("spec"));
    plan(on_table).expect("free on the table");
    let mut scene = Scene::table();
    let g = goal.translation.vector;
    scene.obstacles.push(Obstacle {
        name: "cup".into(),
        shape: ObstacleShape::Sphere { centre_m: [g.x, g.y, g.z + 0.03], radius_m: 0.02 },
        ignore_links: Vec::new(),
    });
    let envelope = SafetyEnvelope::default()
        .with_collision(CollisionSpec::piper(scene, CollisionConfig::default()).expect("spec"));
    let err = plan(envelope).expect_err("into the cup");
    assert!(
        matches!(&err, SafetyViolation::Collision(r) if r.step == 0 && matches!(&r.pair, CollisionPair::Obstacle { obstacle, .. } if obstacle == "cup")),
        "{err}"
    );
}

/// Segments of every size anywhere within the joint limits, with and without the table.
fn random_segment() -> impl proptest::strategy::Strategy<Value = (Joints, Joints, bool)> {
    use proptest::prelude::*;
    (proptest::array::uniform6(0.0f64..=1.0), proptest::array::uniform6(-1.0f64..=1.0), 0.0f64..=1.2, any::<bool>())
        .prop_map(|(start, direction, size, table)| {
            let limits = model().limits();
            let q0: Joints = std::array::from_fn(|k| limits[k].lower + start[k] * (limits[k].upper - limits[k].lower));
            let q1: Joints = std::array::from_fn(|k| limits[k].clamp(q0[k] + size * direction[k]));
            (q0, q1, table)
        })
}

/// A start near READY (mostly free), so that most segments are accepted or refused part-way.
fn segment_near_ready() -> impl proptest::strategy::Strategy<Value = (Joints, Joints, bool)> {
    use proptest::prelude::*;
    (proptest::array::uniform6(-1.0f64..1.0), proptest::array::uniform6(-0.6f64..0.6), any::<bool>()).prop_map(
        |(start, delta, table)| {
            let limits = model().limits();
            let q0: Joints = std::array::from_fn(|k| limits[k].clamp(READY[k] + start[k]));
            let q1: Joints = std::array::from_fn(|k| limits[k].clamp(q0[k] + delta[k]));
            (q0, q1, table)
        },
    )
}

/// The segment property: `check_segment` never accepts a segment on which dense sampling (500
/// configurations) finds a pair within the margin, and a refusal names a sample closer than it needed.
fn verdict_agrees_with_dense_sampling(
    q0: Joints,
    q1: Joints,
    table: bool,
) -> Result<(), proptest::test_runner::TestCaseError> {
    let config = CollisionConfig::default();
    let c = checker(if table { Scene::table() } else { Scene::default() }, config);
    match c.check_segment(0, &q0, &q1) {
        Ok(_) => {
            for s in 0..=500 {
                let t = s as f64 / 500.0;
                let q: Joints = std::array::from_fn(|k| q0[k] + t * (q1[k] - q0[k]));
                let hit = c.check_configuration(&q).expect("parry answers every pair");
                proptest::prop_assert!(hit.is_none(), "accepted, but at t = {t}: {hit:?}");
            }
        }
        Err(SafetyViolation::Collision(r)) => {
            let (distance_m, required_m) = (r.distance_m, r.required_m);
            proptest::prop_assert!(distance_m < required_m && required_m <= config.margin_m + config.tolerance_m);
        }
        Err(other) => proptest::prop_assert!(false, "unexpected refusal {other}"),
    }
    Ok(())
}

/// Found by sampling: accepted by the first checker (1 cm at its samples, only 5 mm promised between
/// them) although the end configuration has link8 9.45 mm above the table.
#[test]
fn a_segment_ending_within_the_margin_of_the_table_is_refused() {
    let q0: Joints = [
        -2.3575986536737084,
        1.4835073453197873,
        -1.5563821638232522,
        -0.4932002813868377,
        -0.24529796452109165,
        -0.4380189100756353,
    ];
    let q1: Joints = [
        -2.6179,
        1.8642110987103282,
        -1.0025041115073652,
        -0.5064084732277817,
        0.1107923692814145,
        -1.0016828726823097,
    ];
    let c = checker(Scene::table(), CollisionConfig::default());
    let (pair, d) = c.check_configuration(&q1).expect("query").expect("the end is within the margin");
    assert!(matches!(&pair, CollisionPair::Obstacle { obstacle, .. } if obstacle == "table") && d < 0.01, "{pair} {d}");
    refusal(&c, &q0, &q1);
    verdict_agrees_with_dense_sampling(q0, q1, true).expect("property");
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(64))]
    #[test]
    fn an_accepted_segment_has_no_configuration_within_the_margin((q0, q1, table) in random_segment()) {
        verdict_agrees_with_dense_sampling(q0, q1, table)?;
    }

    #[test]
    fn an_accepted_segment_near_ready_has_no_configuration_within_the_margin((q0, q1, table) in segment_near_ready()) {
        verdict_agrees_with_dense_sampling(q0, q1, table)?;
    }
}

/// parry answers every shape combination the checker builds (a failure would be a typed `QueryError`,
/// never a guessed distance), with the distances of shapes placed by hand on the base.
#[test]
fn every_shape_combination_gets_its_exact_distance() {
    use trihands_robot::collision::{BodyShape, CAPSULE_ALLOWANCE_M, LinkBody, LinkFrame};
    let body =
        |name: &str, shape| LinkBody { name: name.into(), frame: LinkFrame::Base, shape, mesh: None, mesh_blob: None };
    let cuboid = |name: &str, min_m, max_m| body(name, BodyShape::Cuboid { min_m, max_m });
    let capsule = |name: &str, a_m, b_m| body(name, BodyShape::Capsule { a_m, b_m, radius_m: 0.05 });
    let box_a = cuboid("box_a", [-0.1, -0.1, 0.0], [0.1, 0.1, 0.2]);
    let box_b = cuboid("box_b", [0.3, -0.1, 0.0], [0.4, 0.1, 0.1]);
    let cap_a = capsule("cap_a", [0.5, 0.0, 0.1], [0.5, 0.0, 0.3]);
    let cap_b = capsule("cap_b", [0.5, 0.3, 0.1], [0.5, 0.3, 0.3]);
    let obstacle = |shape| Obstacle { name: "o".into(), shape, ignore_links: Vec::new() };
    let floor = obstacle(ObstacleShape::HalfSpace { normal: [0.0, 0.0, 2.0], offset_m: -0.1 });
    let ball = obstacle(ObstacleShape::Sphere { centre_m: [0.0, 0.0, 0.5], radius_m: 0.1 });
    let crate_ = obstacle(ObstacleShape::Cuboid {
        centre_m: [-0.5, 0.0, 0.1],
        half_extents_m: [0.1, 0.1, 0.1],
        rpy_rad: [0.0, 0.0, 0.0],
    });
    let turned = obstacle(ObstacleShape::Cuboid {
        centre_m: [-0.5, 0.0, 0.1],
        half_extents_m: [0.1, 0.1, 0.1],
        rpy_rad: [0.0, 0.0, std::f64::consts::FRAC_PI_4],
    });
    let far = CollisionConfig { margin_m: 5.0, tolerance_m: 0.001 };
    let distance = |bodies: Vec<LinkBody>, obstacles: Vec<Obstacle>| {
        let spec = CollisionSpec::new(bodies, Vec::new(), Scene { obstacles }, far).expect("spec");
        let hit = CollisionChecker::new(&model(), &spec).check_configuration(&READY).expect("parry answers");
        hit.expect("within 5 m").1
    };
    let cases = [
        (distance(vec![box_a.clone(), box_b], vec![]), 0.2),
        (distance(vec![box_a.clone(), cap_a.clone()], vec![]), 0.35),
        (distance(vec![box_a.clone(), capsule("near", [0.16, 0.0, 0.1], [0.16, 0.05, 0.3])], vec![]), 0.01),
        (distance(vec![box_a.clone(), capsule("near", [0.16, 0.0, 0.1], [0.46, 0.05, 0.3])], vec![]), 0.01),
        (distance(vec![cap_a.clone(), cap_b], vec![]), 0.2),
        (distance(vec![box_a.clone()], vec![floor.clone()]), 0.1),
        (distance(vec![cap_a.clone()], vec![floor]), 0.15),
        (distance(vec![box_a.clone()], vec![ball.clone()]), 0.2),
        (distance(vec![cap_a.clone()], vec![ball]), (0.25f64 + 0.04).sqrt() - 0.15),
        (distance(vec![box_a.clone()], vec![crate_.clone()]), 0.3),
        (distance(vec![cap_a], vec![crate_]), 0.85),
        (distance(vec![box_a.clone()], vec![turned.clone()]), 0.4 - 0.1 * 2f64.sqrt()),
        (
            distance(vec![capsule("near", [-0.25, 0.0, 0.0], [-0.25, 0.0, 0.2])], vec![turned]),
            0.25 - 0.1 * 2f64.sqrt() - 0.05,
        ),
    ];
    // Cases 1–4, 6, 8, 10 and 12 have a capsule: the distance is then short by up to the allowance.
    let with_capsule = [1, 2, 3, 4, 6, 8, 10, 12];
    for (k, (got, want)) in cases.iter().enumerate() {
        let low = if with_capsule.contains(&k) { want - CAPSULE_ALLOWANCE_M } else { *want };
        assert!(*got >= low - 1e-6 && *got <= want + 1e-6, "case {k}: {got} m, expected {want} m");
    }
}
