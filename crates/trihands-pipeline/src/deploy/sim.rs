//! The simulated path of `robot run --can sim`: the same loop against the simulated Piper on wall time (its
//! own thread, serving the CAN bus every 0.5 ms) and the synthetic world's renderer as the cameras.

use std::time::Instant;

use trihands_robot::sim::{SimConfig, SimulatedPiper, spawn_realtime};
use trihands_robot::{ChunkExecutor, DriverConfig, EStop, PiperDriver, SystemClock, ZeroConvention};
use trihands_sim::robot::{RobotRig, latched_grasps};
use trihands_sim::task::{EnvSpec, TaskWorld};

use super::{
    ArmFeedback, CameraImages, ChunkPolicy, DeployConfig, Deployment, EpisodeLog, InferenceThread, StepIndex, Workcell,
    run_episode,
};
use crate::act::{ChunkStep, RobotFrame};
use crate::error::{PipelineError, Result};

/// The oracle of the deploy loop: the simulator's scripted expert, planned for each episode's environment
/// from the home pose, replayed by step index through the same thread, filter and executor as a checkpoint.
/// It completes the tasks when the loop is right (`robot run --policy expert`).
pub struct ExpertPolicy {
    plans: Vec<Vec<ChunkStep>>,
    horizon: usize,
    execute: usize,
}

impl ExpertPolicy {
    /// Plans the expert (the demonstrations' motion style) for every environment of `specs`.
    pub fn new(rig: &RobotRig, specs: &[EnvSpec], horizon: usize, execute: usize) -> Result<Self> {
        let camera_from_world = rig.world_from_ego.inverse();
        let fps = rig.executor.policy_rate_hz.round() as u32;
        let mut plans = Vec::with_capacity(specs.len());
        for spec in specs {
            let mut world = TaskWorld::new(*spec);
            let style = trihands_sim::motion::MotionStyle::robot_expert();
            let (traj, _) = world.demonstrate(&rig.home_tcp, &style, fps).map_err(sim_error)?;
            let grasps = latched_grasps(&traj);
            let plan = traj
                .world_from_tool
                .iter()
                .zip(grasps)
                .map(|(p, g)| ChunkStep {
                    camera_from_tcp: camera_from_world * p,
                    grasp: match g {
                        trihands_robot::Grasp::Open => trihands_dataset::Grasp::Open,
                        trihands_robot::Grasp::Close => trihands_dataset::Grasp::Close,
                        trihands_robot::Grasp::NoOp => trihands_dataset::Grasp::NoOp,
                    },
                })
                .collect();
            plans.push(plan);
        }
        Ok(Self { plans, horizon: horizon.max(1), execute: execute.max(1) })
    }
}

fn sim_error(e: trihands_sim::SimError) -> PipelineError {
    PipelineError::InvalidConfig(format!("simulator: {e}"))
}

impl ChunkPolicy for ExpertPolicy {
    fn execute(&self) -> usize {
        self.execute
    }

    fn act(&mut self, _frame: &RobotFrame, at: StepIndex) -> Result<Vec<ChunkStep>> {
        let plan = self.plans.get(at.episode).filter(|p| !p.is_empty()).ok_or_else(|| {
            PipelineError::InvalidConfig(format!("the expert has no plan for episode {}", at.episode))
        })?;
        // Past its end the plan holds its last pose.
        Ok((at.step..at.step + self.horizon).map(|t| plan[t.min(plan.len() - 1)].clone()).collect())
    }
}

/// The synthetic world around the simulated arm: its head and wrist cameras render the task scene, and its
/// task advances with the measured TCP and gripper.
pub struct SimCell {
    rig: RobotRig,
    world: TaskWorld,
}

impl SimCell {
    /// The world of `spec`, seen through `rig`'s cameras.
    pub fn new(rig: RobotRig, spec: EnvSpec) -> Self {
        Self { rig, world: TaskWorld::new(spec) }
    }
}

impl Workcell for SimCell {
    fn observe(&mut self, arm: &ArmFeedback) -> Result<CameraImages> {
        // The sim's base frame is its world frame.
        let (ego, wrist) = self.rig.render_views(&self.world.scene, &arm.base_from_tcp, arm.gripper_m);
        Ok(CameraImages { ego, wrist: Some(wrist), captured_at: Instant::now() })
    }

    fn after_step(&mut self, arm: &ArmFeedback) -> Result<()> {
        let closure = 1.0 - arm.gripper_m / self.rig.open_m();
        self.world.step(&arm.base_from_tcp, closure);
        Ok(())
    }

    fn success(&self) -> Option<bool> {
        Some(self.world.success())
    }
}

/// What the simulated runs share.
pub struct SimDeployment<'a> {
    /// The robot rig (cameras, placement, envelope, executor settings).
    pub rig: &'a RobotRig,
    /// The e-stop every episode's executor obeys (a key press: the arm's quick stop).
    pub estop: EStop,
    /// The clean stop (Ctrl-C): the episode ends holding the arm, and no further episode starts.
    pub stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
}

/// The workcell of each simulated episode: the synthetic world of its environment ([`SimCell`]), or (for
/// replays through the real-camera path) anything else.
pub type CellFactory<'a> = dyn FnMut(usize, &EnvSpec) -> Result<Box<dyn Workcell>> + 'a;

/// [`SimCell`]s of `rig`.
pub fn sim_cells(rig: &RobotRig) -> impl FnMut(usize, &EnvSpec) -> Result<Box<dyn Workcell>> + '_ {
    move |_, spec| Ok(Box::new(SimCell::new(rig.clone(), *spec)))
}

/// Runs one episode per environment of `specs` with `policy` on the simulated arm, in the workcells `cells`
/// makes; `on_episode` is told each finished one. An e-stop ends the run with
/// [`trihands_robot::RobotError::EmergencyStop`]; a clean stop ends it after the stopped episode.
pub fn run_sim_episodes(
    policy: Box<dyn ChunkPolicy>,
    sim: &SimDeployment<'_>,
    specs: &[EnvSpec],
    config: &DeployConfig,
    cells: &mut CellFactory<'_>,
    on_episode: &mut dyn FnMut(usize, &EpisodeLog),
) -> Result<Vec<EpisodeLog>> {
    let rig = sim.rig;
    let mut inference = InferenceThread::spawn(policy)?;
    let mut logs = Vec::with_capacity(specs.len());
    let execute = config.execute_steps.unwrap_or(inference.execute());
    for (i, spec) in specs.iter().enumerate() {
        let arm = SimulatedPiper::new(
            rig.model.clone(),
            SimConfig { initial_joints: rig.home_q, gripper_speed_m_s: 0.25, ..SimConfig::default() },
        );
        let (handle, bus) = spawn_realtime(arm);
        let driver_cfg = DriverConfig { expected_zero: Some(ZeroConvention::V1_6_3), ..DriverConfig::default() };
        let mut driver = PiperDriver::new(bus, SystemClock::new(), driver_cfg);
        driver.bring_up()?;
        let exec_cfg = trihands_robot::ExecutorConfig { execute_steps: execute, ..rig.executor.clone() };
        let mut executor = ChunkExecutor::new(rig.model.clone(), rig.world_from_ego, exec_cfg, rig.envelope.clone())
            .with_estop(sim.estop.clone());
        let mut cell = cells(i, spec)?;
        let mut deployment = Deployment {
            driver: &mut driver,
            executor: &mut executor,
            base_from_camera: rig.world_from_ego,
            gripper_open_m: rig.open_m(),
            stop: sim.stop.clone(),
        };
        let log = run_episode(&mut deployment, &mut inference, cell.as_mut(), config, i);
        let _ = driver.shutdown();
        drop(handle);
        let log = log?;
        on_episode(i, &log);
        let stopped = log.reason.as_deref() == Some(super::STOPPED);
        logs.push(log);
        if stopped {
            break;
        }
    }
    Ok(logs)
}

#[cfg(test)]
mod tests {
    use trihands_sim::robot::RigConfig;
    use trihands_sim::task::{Split, TaskKind};

    use super::*;
    use crate::deploy::{RolloutEpisode, write_rollout_dataset};
    use crate::robot_import::{RobotImportStageConfig, import_robot_set};

    /// The oracle through the whole deploy path (inference thread, skip of the steps that passed since the
    /// observation, deployment filter, executor on the wall-time arm) completes both tasks, and its recorded
    /// rollout imports as a robot training set.
    #[test]
    fn the_expert_completes_both_tasks_through_the_deploy_loop_and_its_rollout_is_training_data() {
        let rig = RobotRig::new(&RigConfig::default()).unwrap();
        let specs: Vec<EnvSpec> =
            TaskKind::ALL.iter().map(|&task| EnvSpec { task, split: Split::Test, seed: 3 }).collect();
        let policy = ExpertPolicy::new(&rig, &specs, 30, 15).unwrap();
        let config = DeployConfig { max_steps: 240, record: true, ..DeployConfig::default() };
        let sim = SimDeployment { rig: &rig, estop: trihands_robot::EStop::new(), stop: Default::default() };
        let logs =
            run_sim_episodes(Box::new(policy), &sim, &specs, &config, &mut sim_cells(&rig), &mut |_, _| {}).unwrap();
        for (log, spec) in logs.iter().zip(&specs) {
            assert_eq!(log.success, Some(true), "{spec:?}: {log:?}");
            assert!(log.chunks >= 2 && log.refusals == 0, "{log:?}");
            assert_eq!(log.frames.len(), log.steps, "every executed step is recorded");
            assert_eq!(log.latencies_s.len(), log.chunks);
        }

        let tmp = tempfile::tempdir().unwrap();
        let out = tmp.path().join("rollouts");
        let episodes: Vec<RolloutEpisode> = logs
            .into_iter()
            .zip(&specs)
            .map(|(log, spec)| RolloutEpisode {
                task: spec.task.instruction().into(),
                success: true,
                frames: log.frames,
            })
            .collect();
        let steps: usize = episodes.iter().map(|e| e.frames.len()).sum();
        write_rollout_dataset(&episodes, 30, &out).unwrap();
        assert!(write_rollout_dataset(&episodes, 30, &out).is_err(), "an existing folder is never replaced");
        let mut import = RobotImportStageConfig::default();
        import.import.carry.push("observation.images.head".into());
        let (set, report) = import_robot_set(&out, &import).unwrap();
        assert_eq!((report.episodes, report.samples), (2, steps));
        assert!(set.dataset.feature("observation.images.head").is_some());
    }
}
