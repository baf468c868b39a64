//! The collision-aware envelope refuses none of the scripted expert's demonstrations (issue 16 item 4):
//! every episode runs with the rig's envelope plus collision checking (self-collision and the table on
//! every joint-space segment, opt-in) without a refusal, and each recorded segment passes the checker
//! again on its own.

use trihands_robot::collision::{CollisionChecker, CollisionSpec};
use trihands_sim::motion::MotionStyle;
use trihands_sim::robot::{EpisodeConfig, RigConfig, RobotRig, ScriptedExpert, run_episode};
use trihands_sim::task::{EnvSpec, Split, TaskKind};

#[test]
fn no_segment_of_the_experts_demonstrations_is_refused() {
    let mut rig = RobotRig::new(&RigConfig::default()).expect("rig");
    let spec = CollisionSpec::piper_on_table().expect("spec");
    rig.envelope = rig.envelope.clone().with_collision(spec.clone());
    let checker = CollisionChecker::new(&rig.model, &spec);
    let config = EpisodeConfig::demonstration();
    let mut segments = 0;
    let mut closest = f64::INFINITY;
    for (task, split, seed) in
        [(TaskKind::Pick, Split::Train, 3), (TaskKind::Pull, Split::Train, 4), (TaskKind::Pick, Split::Test, 5)]
    {
        let spec = EnvSpec { task, split, seed };
        let mut expert = ScriptedExpert::new(MotionStyle::robot_expert(), 30);
        let outcome = run_episode(&rig, spec, &mut expert, &config).expect("episode");
        assert_eq!(outcome.refusals, 0, "{spec:?}: {:?}", outcome.reason);
        assert!(outcome.success, "{spec:?}: the expert's episode succeeds");
        assert!(outcome.frames.len() > 30, "{spec:?}: {} frames", outcome.frames.len());
        let mut q_prev = rig.home_q;
        for (k, frame) in outcome.frames.iter().enumerate() {
            let check = checker.check_segment(k, &q_prev, &frame.action_joints).expect("segment is free");
            closest = closest.min(check.min_distance_m);
            segments += 1;
            q_prev = frame.action_joints;
        }
    }
    assert!(segments > 100, "{segments} segments");
    assert!(closest >= spec.config().margin_m, "closest approach {closest} m");
    println!("{segments} expert segments, closest approach {:.1} mm", closest * 1e3);
}
