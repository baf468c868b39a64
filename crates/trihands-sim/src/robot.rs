//! The robot side of the world: the Piper with a head ("ego") camera and a wrist camera, a scripted
//! expert, closed-loop episodes on the simulated CAN arm, and demonstrations in LeRobot v3.0 format.
//!
//! Every executed step goes through the real stack: [`ChunkExecutor`] (IK, safety envelope, the 200 Hz
//! loop) → [`PiperDriver`] (the Piper's CAN protocol) → an in-memory bus → [`SimulatedPiper`], stepped in
//! lock-step with simulated time. The world then follows the arm's *measured* TCP and gripper feedback:
//! a closed gripper at the grasp point captures the object (see [`TaskWorld::step`]).
//!
//! The arm's links are not drawn; the gripper (palm and two fingers) is, in both cameras.

use std::collections::BTreeMap;
use std::path::Path;

use image::RgbImage;
use nalgebra::{Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use trihands_dataset::lerobot::{Column, DatasetBuilder, FeatureInfo, ImageCell, write_v30};
use trihands_dataset::{ActionSpace, LeRobotDataset, RotationRepr};
use trihands_geometry::{ImageSize, Pinhole, Pose};
use trihands_robot::clock::SimClock;
use trihands_robot::sim::{LockstepArm, SimConfig, SimulatedPiper};
use trihands_robot::{
    ActionChunk, ActionStep, ArmModel, ChunkExecutor, DriverConfig, ExecutorConfig, Grasp, IkConfig, Joints,
    PiperDriver, SafetyEnvelope, StreamConfig, ZeroConvention, clamp_to_workspace, solve_tcp, stream_chunk,
};

use crate::motion::{MotionStyle, ROBOT_TILT_RAD, ToolTrajectory, top_down};
use crate::render::render;
use crate::scene::{Body, Material, Scene, Shape};
use crate::task::{EnvSpec, TaskWorld};
use crate::{Result, SimError};

/// Feature keys of the demonstrations written by [`write_demonstrations`].
pub mod keys {
    /// Commanded TCP pose in the ego camera frame and commanded gripper opening (m):
    /// `[x, y, z, r00, r10, r20, r01, r11, r21, gripper]`.
    pub const ACTION: &str = "action";
    /// Measured TCP pose in the ego camera frame and measured gripper opening, same layout.
    pub const STATE: &str = "observation.state";
    /// Measured gripper opening as a fraction of fully open (1 open … 0 closed).
    pub const GRIPPER: &str = "observation.gripper";
    /// Ego (head) camera image.
    pub const EGO: &str = "observation.images.head";
    /// Wrist camera image.
    pub const WRIST: &str = "observation.images.wrist";
}

/// Cameras and placement of the robot.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RigConfig {
    /// Ego image side (px; square).
    pub ego_size: u32,
    /// Ego camera's field of view (deg, both axes).
    pub ego_fov_deg: f64,
    /// Wrist image side (px; square).
    pub wrist_size: u32,
    /// Wrist camera's field of view (deg).
    pub wrist_fov_deg: f64,
    /// Ego camera position (world, m); it looks at `ego_target_m`.
    pub ego_position_m: [f64; 3],
    /// What the ego camera looks at (world, m).
    pub ego_target_m: [f64; 3],
}

impl Default for RigConfig {
    fn default() -> Self {
        Self {
            ego_size: 32,
            // Narrow enough that a 4 cm cube covers about 3 px at 32² from the head position (1.3 cm per
            // pixel on the table), wide enough for the whole task workspace (±0.2 m around its centre).
            ego_fov_deg: 28.0,
            wrist_size: 16,
            wrist_fov_deg: 90.0,
            ego_position_m: [-0.25, 0.0, 0.55],
            ego_target_m: [0.3, 0.0, 0.0],
        }
    }
}

/// The robot: arm model, cameras, start pose and the executor's settings.
#[derive(Debug, Clone)]
pub struct RobotRig {
    /// Piper kinematics (firmware ≥ 1.6-3 zero convention).
    pub model: ArmModel,
    /// The head camera.
    pub ego: Pinhole,
    /// Head camera pose; the base is the world origin, so this is also `base_from_camera`.
    pub world_from_ego: Pose,
    /// The wrist camera.
    pub wrist: Pinhole,
    /// Wrist camera pose in the TCP frame.
    pub tcp_from_wrist: Pose,
    /// Where every episode starts: TCP above the workspace, pointing down.
    pub home_tcp: Pose,
    /// Joints of `home_tcp`.
    pub home_q: Joints,
    /// Executor settings (open-loop steps per chunk, rates, gripper widths).
    pub executor: ExecutorConfig,
    /// Safety envelope.
    pub envelope: SafetyEnvelope,
}

/// A square pinhole with this field of view.
pub fn square_pinhole(size: u32, fov_deg: f64) -> Result<Pinhole> {
    if size == 0 || !(fov_deg > 1.0 && fov_deg < 170.0) {
        return Err(SimError::InvalidConfig(format!("camera {size} px, {fov_deg}°")));
    }
    let f = 0.5 * f64::from(size) / (0.5 * fov_deg.to_radians()).tan();
    let c = 0.5 * (f64::from(size) - 1.0);
    Ok(Pinhole::new(f, f, c, c, ImageSize::new(size, size))?)
}

/// A camera pose at `eye` looking at `target` (z forward, y down, x right; world z up).
pub fn look_at(eye: &Vector3<f64>, target: &Vector3<f64>) -> Pose {
    trihands_triangulation::synthetic::look_at(eye, target, 0.0)
}

impl RobotRig {
    /// Builds the rig.
    pub fn new(config: &RigConfig) -> Result<Self> {
        let model = ArmModel::piper(ZeroConvention::V1_6_3)?;
        let ego = square_pinhole(config.ego_size, config.ego_fov_deg)?;
        let wrist = square_pinhole(config.wrist_size, config.wrist_fov_deg)?;
        let world_from_ego = look_at(&Vector3::from(config.ego_position_m), &Vector3::from(config.ego_target_m));
        // Behind and above the fingers, looking along the approach axis and slightly forward.
        let tcp_from_wrist = Pose::from_parts(
            Translation3::new(-0.05, 0.0, -0.09),
            UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 0.35),
        );
        let home_tcp = Pose::from_parts(Translation3::new(0.25, 0.0, 0.12), top_down(ROBOT_TILT_RAD));
        let seed = trihands_robot::kinematics::READY;
        let ik = IkConfig { restarts: 60, ..IkConfig::default() };
        let sol = solve_tcp(&model, &home_tcp, &seed, &ik);
        if !sol.reachable {
            return Err(SimError::InvalidConfig(format!(
                "home TCP unreachable ({:.1} mm, {:.3} rad)",
                sol.position_error_m * 1e3,
                sol.orientation_error_rad
            )));
        }
        // Closed loop, IK is warm-started from the previous step without random restarts: a target just
        // outside the reachable set then lands on the nearest reachable pose instead of jumping to another
        // arm configuration (which the joint-speed check would refuse anyway).
        // A step that needs more than a joint's speed limit is slowed to 90 % of it in joint space
        // (rate limiting, as deployed arms do) instead of refusing the chunk.
        let executor = ExecutorConfig {
            execute_steps: 15,
            ik: IkConfig { restarts: 0, ..IkConfig::default() },
            joint_speed_fraction: Some(0.9),
            ..ExecutorConfig::default()
        };
        Ok(Self {
            model,
            ego,
            world_from_ego,
            wrist,
            tcp_from_wrist,
            home_tcp,
            home_q: sol.q,
            executor,
            // The policy's poses are resolved to about a centimetre; the arm goes to the nearest reachable
            // pose within that (joint limits, speeds, the workspace box and per-step jumps stay strict).
            // The workspace floor sits 1 cm above the table: the Pick grasp point (the cube's centre) is 2 cm
            // up, and a floor at exactly that height refused the expert's own grasp on rounding.
            envelope: SafetyEnvelope {
                ik_position_tolerance_m: 1e-2,
                ik_orientation_tolerance_rad: 0.1,
                workspace_min_m: [0.05, -0.5, 0.01],
                ..SafetyEnvelope::default()
            },
        })
    }

    /// The gripper opening when fully open (m).
    pub fn open_m(&self) -> f64 {
        self.executor.gripper_open_m
    }

    /// Renders the ego and wrist views of `scene` with the gripper at `world_from_tcp`, `opening_m` open.
    pub fn render_views(&self, scene: &Scene, world_from_tcp: &Pose, opening_m: f64) -> (RgbImage, RgbImage) {
        let mut s = scene.clone();
        s.bodies.extend(gripper_bodies(world_from_tcp, opening_m));
        let ego = render(&s, &self.ego, &self.world_from_ego);
        let wrist = render(&s, &self.wrist, &(world_from_tcp * self.tcp_from_wrist));
        (ego, wrist)
    }
}

/// The gripper as bodies: a palm block behind the TCP and two fingers `opening_m` apart along the TCP's
/// x axis (the jaws' closing direction).
pub fn gripper_bodies(world_from_tcp: &Pose, opening_m: f64) -> Vec<Body> {
    let grey = Material::solid([90, 90, 100]);
    let half_gap = 0.5 * opening_m.clamp(0.0, 0.1) + 0.004;
    let at = |x: f64, z: f64| world_from_tcp * Pose::translation(x, 0.0, z);
    vec![
        Body {
            name: "gripper_palm".into(),
            shape: Shape::Cuboid { half_extents: [0.045, 0.02, 0.015] },
            world_from_body: at(0.0, -0.06),
            material: grey,
        },
        Body {
            name: "gripper_finger_a".into(),
            shape: Shape::Cuboid { half_extents: [0.004, 0.01, 0.025] },
            world_from_body: at(half_gap, -0.02),
            material: Material::solid([40, 40, 45]),
        },
        Body {
            name: "gripper_finger_b".into(),
            shape: Shape::Cuboid { half_extents: [0.004, 0.01, 0.025] },
            world_from_body: at(-half_gap, -0.02),
            material: Material::solid([40, 40, 45]),
        },
    ]
}

/// What a controller sees at each policy step.
#[derive(Debug, Clone)]
pub struct RobotObservation {
    /// Policy step (30 Hz frames since the episode started).
    pub step: usize,
    /// Ego image.
    pub ego: RgbImage,
    /// Wrist image.
    pub wrist: RgbImage,
    /// Measured TCP in the ego camera frame: `world_from_ego⁻¹ · base_from_tcp(joints)`.
    pub camera_from_tcp: Pose,
    /// Measured joints (rad, J1 first) the TCP was computed from (the arm's feedback).
    pub joints: Joints,
    /// Measured gripper opening (m).
    pub gripper_m: f64,
    /// Gripper opening as a fraction of fully open.
    pub gripper_fraction: f64,
}

/// Anything that drives the robot: the scripted expert, or a policy (wired by the caller).
pub trait Controller {
    /// Called once at the start of an episode, before the first observation.
    fn reset(&mut self, world: &TaskWorld, rig: &RobotRig) -> Result<()>;
    /// The next action chunk (camera-frame TCP poses and grasp commands), or `None` when done. The
    /// episode executes the first `execute_steps` of it open loop.
    fn act(&mut self, obs: &RobotObservation) -> Result<Option<Vec<ActionStep>>>;
}

/// The scripted expert: plans the task's key poses from the home pose and replays the plan.
#[derive(Debug, Clone)]
pub struct ScriptedExpert {
    /// The motion style of the current episode.
    pub style: MotionStyle,
    plan: Option<ToolTrajectory>,
    /// The plan's latched grasp commands, computed once per episode.
    grasps: Vec<Grasp>,
    camera_from_world: Pose,
    horizon: usize,
}

impl ScriptedExpert {
    /// An expert with a fixed style that outputs `horizon`-step chunks.
    pub fn new(style: MotionStyle, horizon: usize) -> Self {
        Self { style, plan: None, grasps: Vec::new(), camera_from_world: Pose::identity(), horizon: horizon.max(1) }
    }
}

/// Ternary grasp commands latched from a trajectory's grasp events (the gripper stays commanded).
pub fn latched_grasps(traj: &ToolTrajectory) -> Vec<Grasp> {
    let mut state = Grasp::Open;
    traj.grasp
        .iter()
        .map(|g| {
            match g {
                trihands_dataset::Grasp::Close => state = Grasp::Close,
                trihands_dataset::Grasp::Open => state = Grasp::Open,
                trihands_dataset::Grasp::NoOp => {}
            }
            state
        })
        .collect()
}

impl Controller for ScriptedExpert {
    fn reset(&mut self, world: &TaskWorld, rig: &RobotRig) -> Result<()> {
        let mut w = world.clone();
        let (traj, _) = w.demonstrate(&rig.home_tcp, &self.style, rig.executor.policy_rate_hz.round() as u32)?;
        self.grasps = latched_grasps(&traj);
        self.plan = Some(traj);
        self.camera_from_world = rig.world_from_ego.inverse();
        Ok(())
    }

    fn act(&mut self, obs: &RobotObservation) -> Result<Option<Vec<ActionStep>>> {
        let Some(plan) = &self.plan else { return Err(SimError::InvalidConfig("expert not reset".into())) };
        if obs.step >= plan.len() {
            return Ok(None);
        }
        let steps = (obs.step..(obs.step + self.horizon))
            .map(|t| {
                let t = t.min(plan.len() - 1);
                ActionStep { camera_from_tcp: self.camera_from_world * plan.world_from_tool[t], grasp: self.grasps[t] }
            })
            .collect();
        Ok(Some(steps))
    }
}

/// How an episode runs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EpisodeConfig {
    /// Give up after this many 30 Hz steps.
    pub max_steps: usize,
    /// Steps of each chunk executed open loop before asking the controller again (15 for the policy;
    /// 1 when recording demonstrations, so that every frame has its own observation).
    pub execute_steps: usize,
    /// Keep every frame (observation and executed action) for a dataset.
    pub record: bool,
    /// End as soon as the success check passes.
    pub stop_on_success: bool,
    /// How many refused chunks an episode survives: a refused chunk sends nothing, the arm holds, one step
    /// passes and the controller is asked again. 0 ends the episode at the first refusal.
    pub max_refusals: usize,
    /// Stream every chunk from the last command ([`trihands_robot::stream`]: positions moved into the
    /// workspace box, optional blending, then a per-step rate limit), so that a chunk whose start is a centimetre or two off is caught up instead of
    /// refused. A deployment-side filter, not part of the policy; the safety envelope still checks every
    /// streamed step. `None`: execute the chunk as given (the scripted expert's recordings).
    pub stream: Option<StreamConfig>,
}

impl EpisodeConfig {
    /// How a scripted-expert demonstration is recorded: one step per call, every frame kept, up to 600 steps,
    /// the whole motion even after success, no refusal tolerated.
    pub fn demonstration() -> Self {
        Self { max_steps: 600, execute_steps: 1, record: true, stop_on_success: false, max_refusals: 0, stream: None }
    }
}

/// One recorded frame: what was observed, and what was then commanded.
#[derive(Debug, Clone)]
pub struct RecordedFrame {
    /// The observation.
    pub observation: RobotObservation,
    /// Commanded TCP in the ego camera frame (the chunk's step, before IK).
    pub action_camera_from_tcp: Pose,
    /// Commanded joints (rad): the IK solution of that step sent to the arm.
    pub action_joints: Joints,
    /// Commanded gripper opening (m) after the grasp command.
    pub action_gripper_m: f64,
}

/// The outcome of an episode.
#[derive(Debug, Clone)]
pub struct EpisodeOutcome {
    /// The environment.
    pub spec: EnvSpec,
    /// Whether the task's success check passed at the end.
    pub success: bool,
    /// Steps executed.
    pub steps: usize,
    /// Task progress at the end (m; see [`TaskWorld::progress_m`]).
    pub progress_m: f64,
    /// Why the episode ended early, or the last refusal it survived.
    pub reason: Option<String>,
    /// Chunks the safety envelope refused.
    pub refusals: usize,
    /// Tool centre minus grasp point (world x, y, z; m) when the gripper first closed after being open, if
    /// it did: how far
    /// a grasp missed (a capture needs it within [`crate::task::CAPTURE_RADIUS_M`]).
    pub grasp_offset_m: Option<[f64; 3]>,
    /// Recorded frames (when asked).
    pub frames: Vec<RecordedFrame>,
    /// The first and last observation (for reports).
    pub first_last: Option<(RobotObservation, RobotObservation)>,
}

fn observe<B: trihands_robot::CanBus, C: trihands_robot::Clock>(
    rig: &RobotRig,
    world: &TaskWorld,
    driver: &PiperDriver<B, C>,
    step: usize,
) -> Result<(RobotObservation, Pose)> {
    let q = driver.state().joints().ok_or_else(|| SimError::InvalidConfig("no joint feedback from the arm".into()))?;
    let world_from_tcp = rig.model.base_from_tcp(&q.value);
    let gripper_m = driver.state().gripper.map_or(rig.open_m(), |g| g.value.0);
    let (ego, wrist) = rig.render_views(&world.scene, &world_from_tcp, gripper_m);
    let obs = RobotObservation {
        step,
        ego,
        wrist,
        camera_from_tcp: rig.world_from_ego.inverse() * world_from_tcp,
        joints: q.value,
        gripper_m,
        gripper_fraction: (gripper_m / rig.open_m()).clamp(0.0, 1.0),
    };
    Ok((obs, world_from_tcp))
}

/// Runs one episode of `spec` with `controller` on the simulated CAN arm.
pub fn run_episode(
    rig: &RobotRig,
    spec: EnvSpec,
    controller: &mut dyn Controller,
    config: &EpisodeConfig,
) -> Result<EpisodeOutcome> {
    let mut world = TaskWorld::new(spec);
    let sim = SimConfig { initial_joints: rig.home_q, gripper_speed_m_s: 0.25, ..SimConfig::default() };
    let clock = SimClock::new();
    let bus = LockstepArm::new(SimulatedPiper::new(rig.model.clone(), sim), clock.clone());
    let driver_cfg = DriverConfig { expected_zero: Some(ZeroConvention::V1_6_3), ..DriverConfig::default() };
    let mut driver = PiperDriver::new(bus, clock, driver_cfg);
    driver.bring_up()?;
    let mut executor =
        ChunkExecutor::new(rig.model.clone(), rig.world_from_ego, rig.executor.clone(), rig.envelope.clone());
    controller.reset(&world, rig)?;
    let mut step = 0;
    let mut refusals = 0usize;
    let mut reason = None;
    let mut frames = Vec::new();
    let mut first = None;
    let mut grasp_offset = None;
    let mut was_open = false;
    'episode: while step < config.max_steps {
        let (obs, _) = observe(rig, &world, &driver, step)?;
        if first.is_none() {
            first = Some(obs.clone());
        }
        let Some(chunk) = controller.act(&obs)? else { break };
        let chunk = match &config.stream {
            Some(stream) => {
                let mut chunk = chunk;
                clamp_to_workspace(&mut chunk, &rig.world_from_ego, &rig.envelope);
                let start = driver
                    .last_command()
                    .map_or(obs.camera_from_tcp, |(q, _)| rig.world_from_ego.inverse() * rig.model.base_from_tcp(&q));
                stream_chunk(&start, &chunk, stream)?
            }
            None => chunk,
        };
        let mut obs = Some(obs);
        for s in chunk.iter().take(config.execute_steps.max(1)) {
            if step >= config.max_steps {
                break;
            }
            if let Err(e) = executor.execute_chunk(&mut driver, &ActionChunk { steps: vec![*s] }) {
                let refused = matches!(e, trihands_robot::RobotError::Safety(_));
                reason = Some(e.to_string());
                refusals += 1;
                if !refused || refusals > config.max_refusals {
                    break 'episode;
                }
                // Hold for one policy step, then ask again.
                step += 1;
                break;
            }
            driver.poll()?;
            let (now, world_from_tcp) = observe_state(rig, &driver)?;
            let closure = 1.0 - now / rig.open_m();
            // The first closing after the gripper was open (the arm may start closed).
            was_open |= closure < crate::task::CLOSED;
            if grasp_offset.is_none() && was_open && closure >= crate::task::CLOSED {
                let offset = world_from_tcp.translation.vector - world.grasp_point().coords;
                grasp_offset = Some([offset.x, offset.y, offset.z]);
            }
            world.step(&world_from_tcp, closure);
            if config.record {
                let observation = match obs.take() {
                    Some(o) => o,
                    None => observe(rig, &world, &driver, step)?.0,
                };
                let (action_joints, commanded) = driver.last_command().unwrap_or((observation.joints, rig.open_m()));
                frames.push(RecordedFrame {
                    observation,
                    action_camera_from_tcp: s.camera_from_tcp,
                    action_joints,
                    action_gripper_m: commanded,
                });
            }
            step += 1;
            if config.stop_on_success && world.success() {
                break 'episode;
            }
        }
    }
    let final_obs = observe(rig, &world, &driver, step)?.0;
    let _ = driver.shutdown();
    let success = world.success();
    Ok(EpisodeOutcome {
        spec,
        success,
        refusals,
        steps: step,
        progress_m: world.progress_m(),
        reason,
        grasp_offset_m: grasp_offset,
        frames,
        first_last: first.map(|f| (f, final_obs)),
    })
}

fn observe_state<B: trihands_robot::CanBus, C: trihands_robot::Clock>(
    rig: &RobotRig,
    driver: &PiperDriver<B, C>,
) -> Result<(f64, Pose)> {
    let q = driver.state().joints().ok_or_else(|| SimError::InvalidConfig("no joint feedback from the arm".into()))?;
    let gripper_m = driver.state().gripper.map_or(rig.open_m(), |g| g.value.0);
    Ok((gripper_m, rig.model.base_from_tcp(&q.value)))
}

/// Encodes a camera-frame TCP pose and a gripper opening as `[x, y, z, r00, r10, r20, r01, r11, r21, g]`
/// (the layout `trihands_dataset::trainset::import_robot` reads).
pub fn encode_pose_gripper(camera_from_tcp: &Pose, gripper_m: f64) -> Vec<f32> {
    let space = ActionSpace { rotation: RotationRepr::SixD };
    let mut v = space.encode(camera_from_tcp, trihands_dataset::Grasp::NoOp);
    if let Some(last) = v.last_mut() {
        *last = gripper_m;
    }
    v.into_iter().map(|x| x as f32).collect()
}

/// Writes recorded episodes as a LeRobot v3.0 dataset at `out` (must not exist) and returns it.
pub fn write_demonstrations(episodes: &[EpisodeOutcome], fps: u32, out: &Path) -> Result<LeRobotDataset> {
    let names: Vec<String> =
        ["x", "y", "z", "r00", "r10", "r20", "r01", "r11", "r21", "gripper"].iter().map(|s| s.to_string()).collect();
    let image = |size: u32| FeatureInfo {
        dtype: "image".into(),
        shape: vec![size as usize, size as usize, 3],
        names: serde_json::json!(["height", "width", "channels"]),
        info: None,
    };
    let Some(sample) = episodes.iter().flat_map(|e| e.frames.first()).next() else {
        return Err(SimError::InvalidConfig("no recorded frames to write".into()));
    };
    let features = vec![
        (keys::ACTION.to_string(), FeatureInfo::float32(&names)),
        (keys::STATE.to_string(), FeatureInfo::float32(&names)),
        (keys::GRIPPER.to_string(), FeatureInfo::float32(&["fraction_open".to_string()])),
        (keys::EGO.to_string(), image(sample.observation.ego.width())),
        (keys::WRIST.to_string(), image(sample.observation.wrist.width())),
    ];
    let mut builder = DatasetBuilder::new(fps, Some("piper"), features)?;
    for ep in episodes.iter().filter(|e| !e.frames.is_empty()) {
        let mut action = Vec::new();
        let mut state = Vec::new();
        let mut gripper = Vec::new();
        let mut ego = Vec::new();
        let mut wrist = Vec::new();
        for (t, f) in ep.frames.iter().enumerate() {
            action.extend(encode_pose_gripper(&f.action_camera_from_tcp, f.action_gripper_m));
            state.extend(encode_pose_gripper(&f.observation.camera_from_tcp, f.observation.gripper_m));
            gripper.push(f.observation.gripper_fraction as f32);
            let png = |img: &RgbImage| trihands_dataset::image::encode_png(img);
            ego.push(ImageCell { bytes: png(&f.observation.ego)?, path: format!("ego_{t:06}.png") });
            wrist.push(ImageCell { bytes: png(&f.observation.wrist)?, path: format!("wrist_{t:06}.png") });
        }
        let mut cols = BTreeMap::new();
        cols.insert(keys::ACTION.to_string(), Column::F32 { dim: 10, values: action });
        cols.insert(keys::STATE.to_string(), Column::F32 { dim: 10, values: state });
        cols.insert(keys::GRIPPER.to_string(), Column::F32 { dim: 1, values: gripper });
        cols.insert(keys::EGO.to_string(), Column::Image(ego));
        cols.insert(keys::WRIST.to_string(), Column::Image(wrist));
        builder.add_episode(ep.spec.task.instruction(), ep.frames.len(), cols)?;
    }
    let ds = builder.finish();
    write_v30(&ds, out, &[])?;
    Ok(LeRobotDataset::open(out)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::task::{Split, TaskKind};

    #[test]
    fn expert_solves_both_tasks_through_the_can_stack() {
        let rig = RobotRig::new(&RigConfig::default()).unwrap();
        for task in TaskKind::ALL {
            let spec = EnvSpec { task, split: Split::Train, seed: 2 };
            let mut expert = ScriptedExpert::new(MotionStyle::robot_expert(), 30);
            let cfg = EpisodeConfig {
                max_steps: 400,
                execute_steps: 1,
                record: true,
                stop_on_success: false,
                max_refusals: 0,
                stream: None,
            };
            let out = run_episode(&rig, spec, &mut expert, &cfg).unwrap();
            assert_eq!(out.reason, None, "{task:?} after {} steps", out.steps);
            assert!(out.success, "{task:?}: progress {:.3} m after {} steps", out.progress_m, out.steps);
            assert_eq!(out.frames.len(), out.steps);
            assert_eq!(out.frames[0].observation.ego.dimensions(), (32, 32));
        }
    }

    #[test]
    fn demonstrations_round_trip_through_lerobot_v30() {
        let rig = RobotRig::new(&RigConfig::default()).unwrap();
        let spec = EnvSpec { task: TaskKind::Pick, split: Split::Train, seed: 5 };
        let mut expert = ScriptedExpert::new(MotionStyle::robot_expert(), 30);
        let cfg = EpisodeConfig {
            max_steps: 60,
            execute_steps: 1,
            record: true,
            stop_on_success: false,
            max_refusals: 0,
            stream: None,
        };
        let out = run_episode(&rig, spec, &mut expert, &cfg).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let ds = write_demonstrations(std::slice::from_ref(&out), 30, &dir.path().join("demos")).unwrap();
        assert_eq!(ds.frames.len(), out.frames.len());
        assert_eq!(ds.tasks, vec![TaskKind::Pick.instruction().to_string()]);
        let row = ds.row_f64(keys::ACTION, 3).unwrap();
        let want = encode_pose_gripper(&out.frames[3].action_camera_from_tcp, out.frames[3].action_gripper_m);
        for (a, b) in row.iter().zip(&want) {
            assert!((a - f64::from(*b)).abs() < 1e-6);
        }
    }

    /// The expert's own success on each split, through the evaluation path (15 of 30 steps per chunk,
    /// streamed): what a policy is measured against.
    #[test]
    fn expert_success_on_each_split_through_the_streamed_path() {
        let rig = RobotRig::new(&RigConfig::default()).unwrap();
        let cfg = EpisodeConfig {
            max_steps: 400,
            execute_steps: 15,
            record: false,
            stop_on_success: true,
            max_refusals: 0,
            stream: Some(StreamConfig::default()),
        };
        for split in [Split::Train, Split::Test] {
            for task in TaskKind::ALL {
                let seeds = 0..6u64;
                let mut ok = 0;
                for seed in seeds.clone() {
                    let mut expert = ScriptedExpert::new(MotionStyle::robot_expert(), 30);
                    let out = run_episode(&rig, EnvSpec { task, split, seed: 500 + seed }, &mut expert, &cfg).unwrap();
                    assert_eq!(out.refusals, 0, "{task:?} {split:?} {seed}: {:?}", out.reason);
                    ok += usize::from(out.success);
                }
                println!("expert {task:?} {split:?}: {ok}/{}", seeds.count());
                assert_eq!(ok, 6, "{task:?} {split:?}");
            }
        }
    }

    #[test]
    fn a_wild_chunk_is_refused_and_ends_the_episode() {
        struct Wild;
        impl Controller for Wild {
            fn reset(&mut self, _: &TaskWorld, _: &RobotRig) -> Result<()> {
                Ok(())
            }
            fn act(&mut self, obs: &RobotObservation) -> Result<Option<Vec<ActionStep>>> {
                let far = obs.camera_from_tcp * Pose::translation(0.0, 0.0, 0.5);
                Ok(Some(vec![ActionStep { camera_from_tcp: far, grasp: Grasp::Open }; 30]))
            }
        }
        let rig = RobotRig::new(&RigConfig::default()).unwrap();
        let spec = EnvSpec { task: TaskKind::Pick, split: Split::Test, seed: 0 };
        let cfg = EpisodeConfig {
            max_steps: 60,
            execute_steps: 15,
            record: false,
            stop_on_success: true,
            max_refusals: 0,
            stream: None,
        };
        let out = run_episode(&rig, spec, &mut Wild, &cfg).unwrap();
        assert!(!out.success);
        assert!(out.reason.is_some());
        assert_eq!(out.steps, 0);
    }
}
