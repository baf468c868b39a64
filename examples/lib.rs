//! Runnable examples of trihands (`cargo run -p trihands-examples --example <name>`), and the stages they
//! share. Every example runs alone on files you give it, or, without arguments, on the bundled data: the
//! synthetic world written in the layouts of real data ([`write_fixture`]: a raw Ego-Exo4D take and a
//! joint-space Piper dataset in LeRobot v3.0), with the stages before it run first by [`prepare`].
//!
//! | example | stage | reads | writes |
//! |---|---|---|---|
//! | `triangulate_take` | [`triangulate`] | a raw Ego-Exo4D take | `<take>.parquet` (3-D joints per hand-frame) |
//! | `fit_hands` | [`fit_hands`] | triangulation parquet | MANO fit parquet (tool poses) |
//! | `build_human_set` | [`build_human_set`] | fit parquet + take + ego frames | human training set |
//! | `import_robot_set` | [`import_robot_set`] | joint-space LeRobot dataset | robot training set |
//! | `train_policy` | [`train_policy`] | both training sets | run folder (`last/`, `best/`) |
//! | `act_on_observation` | [`act_on_observation`] | checkpoint + observation file | 30-step chunk |
//! | `real_data_chain` | all of them | the bundled data | everything above |
//! | `undistort_aria` | geometry only | a synthetic Aria frame | extent-matched pinholes |
//!
//! The functions here are what a downstream crate writes: public `trihands-pipeline` calls with a config
//! each; the settings are the bundled world's (its head camera's 28° field of view, 32² images, a few
//! training steps).
#![warn(missing_docs)]

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, ensure};
use trihands_dataset::trainset::{TrainSet, keys};
use trihands_pipeline::act::{ActConfig, ChunkFile, ObservationFile, act_on_file};
use trihands_pipeline::fit::{FitModels, FitStageConfig, FitStageReport, fit_stage};
use trihands_pipeline::human::{
    EgoFrames, HumanBuildConfig, HumanInputs, HumanStageReport, RobotCamera, build_human_stage,
};
use trihands_pipeline::pose_file::PoseFile;
use trihands_pipeline::robot_import::{
    JointSpaceImport, RobotImportReport, RobotImportStageConfig, import_robot_stage,
};
use trihands_pipeline::train::{Existing, TrainReport, TrainStageConfig, ValidationConfig, train};
use trihands_pipeline::triangulate::{RunOptions, TakeConfig, TakeStatus};
use trihands_robot::ZeroConvention;
use trihands_sim::real_layout::{RealLayout, RealLayoutConfig, write_real_layout};

/// The bundled synthetic MANO model (right hand; the fixtures load it for the left hand too).
pub const SYNTHETIC_MANO: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../fixtures/mano/synthetic_mano_right.npz");

/// The bundled world's head camera: a square 28° field of view.
pub const ROBOT_FOV_DEG: f64 = 28.0;

/// Image side of the training sets (the demo policy's input).
pub const IMAGE_SIDE: u32 = 32;

/// Where each stage writes, under one folder.
#[derive(Clone, Debug)]
pub struct Workspace {
    /// The folder.
    pub root: PathBuf,
}

/// Marks a folder an example wrote, so that a rerun may replace it (and nothing else).
const MARKER: &str = ".trihands-example";

impl Workspace {
    /// A workspace under `root` (created when a stage writes).
    pub fn new(root: impl Into<PathBuf>) -> Self {
        Self { root: root.into() }
    }

    /// The workspace of an example run without arguments: `example-out/<name>`, emptied first when an earlier
    /// run of an example wrote it; a folder of that name that an example did not write is refused.
    pub fn fresh(name: &str) -> Result<Self> {
        let root = Path::new("example-out").join(name);
        if root.exists() {
            ensure!(
                root.join(MARKER).is_file(),
                "{} exists and was not written by an example: move it away or pass your own paths",
                root.display()
            );
            std::fs::remove_dir_all(&root).with_context(|| format!("emptying {}", root.display()))?;
        }
        std::fs::create_dir_all(&root)?;
        std::fs::write(root.join(MARKER), "written by a trihands example; a rerun replaces this folder\n")?;
        Ok(Self { root })
    }
    /// The bundled data ([`write_fixture`]).
    pub fn fixture(&self) -> PathBuf {
        self.root.join("fixture")
    }
    /// Triangulation parquets.
    pub fn triangulated(&self) -> PathBuf {
        self.root.join("triangulated")
    }
    /// The MANO fit of the take.
    pub fn fit(&self) -> PathBuf {
        self.root.join("fit.parquet")
    }
    /// The human training set.
    pub fn human_set(&self) -> PathBuf {
        self.root.join("human_set")
    }
    /// The robot training set.
    pub fn robot_set(&self) -> PathBuf {
        self.root.join("robot_set")
    }
    /// The training run.
    pub fn run(&self) -> PathBuf {
        self.root.join("run")
    }
    /// The observation file (and its image) `act_on_observation` reads.
    pub fn observation(&self) -> PathBuf {
        self.root.join("observation/obs.json")
    }
}

/// Writes the bundled data into `ws.fixture()`: a 60-frame raw take (ego frames as PNG, or mp4 with the
/// `video` feature) and two joint-space robot demonstrations of 90 frames, with the camera's `base_from_camera`.
/// The returned paths are absolute.
pub fn write_fixture(ws: &Workspace) -> Result<RealLayout> {
    let model = trihands_mano::ManoModel::load(Path::new(SYNTHETIC_MANO))?;
    let config = RealLayoutConfig {
        human_frames: 60,
        robot_episodes: 2,
        robot_frames: 90,
        video: trihands_dataset::video::VIDEO_SUPPORTED,
        ..RealLayoutConfig::default()
    };
    let dir = ws.fixture();
    let mut layout = write_real_layout(&dir, &model, &config)?;
    for p in [&mut layout.take, &mut layout.ego_video, &mut layout.robot, &mut layout.base_from_camera] {
        *p = dir.join(&*p);
    }
    Ok(layout)
}

/// Stage 1: triangulates the raw take into `out` and returns the take's parquet.
pub fn triangulate(take: &Path, out: &Path) -> Result<PathBuf> {
    let summary = trihands_pipeline::triangulate::triangulate(
        take,
        out,
        None,
        &TakeConfig::default(),
        RunOptions::default(),
        &|_| {},
    )?;
    let run = summary.takes.first().context("the take produced no run")?;
    ensure!(
        matches!(run.status, TakeStatus::Done { .. } | TakeStatus::Skipped),
        "{}: {:?}",
        take.display(),
        run.status
    );
    Ok(out.join(format!("{}.parquet", run.name)))
}

/// Stage 2: fits MANO to both hands of the triangulated take (per frame, then one sequence fit per hand).
pub fn fit_hands(triangulated: &Path, out: &Path) -> Result<FitStageReport> {
    let models = FitModels { right: SYNTHETIC_MANO.into(), left: Some(SYNTHETIC_MANO.into()) };
    let config = FitStageConfig { sequence: Some(Default::default()), ..FitStageConfig::default() };
    Ok(fit_stage(triangulated, &models, &config, out)?)
}

/// Stage 3: the take's tool poses and ego frames → a human training set (extent-matched to the robot camera).
pub fn build_human_set(fit: &Path, layout: &RealLayout, triangulated: &Path, out: &Path) -> Result<HumanStageReport> {
    let inputs = HumanInputs {
        poses: fit.into(),
        take: layout.take.clone(),
        ego: if layout.ego_is_mp4 {
            EgoFrames::Video(layout.ego_video.clone())
        } else {
            EgoFrames::Folder(layout.ego_video.clone())
        },
        joints: Some(triangulated.into()),
    };
    let config = HumanBuildConfig {
        image_width: IMAGE_SIDE,
        image_height: IMAGE_SIDE,
        robot_camera: RobotCamera::FieldOfView { horizontal_deg: ROBOT_FOV_DEG, vertical_deg: ROBOT_FOV_DEG },
        min_episode_frames: 10,
        task: "pick up the cube".into(),
        ..HumanBuildConfig::default()
    };
    Ok(build_human_stage(&inputs, &config, out, &mut |_| {})?)
}

/// Stage 4: the joint-space Piper dataset → a robot training set (forward kinematics into the head camera).
pub fn import_robot_set(dataset: &Path, base_from_camera: &Path, out: &Path) -> Result<RobotImportReport> {
    let mut config = RobotImportStageConfig {
        joint_space: Some(JointSpaceImport {
            joints_key: "action".into(),
            joint_state_key: Some("observation.state".into()),
            base_from_camera: base_from_camera.into(),
            zero: ZeroConvention::V1_6_3,
            units: Default::default(),
            tcp_offset_m: trihands_robot::kinematics::DEFAULT_TCP_OFFSET_M,
        }),
        ..RobotImportStageConfig::default()
    };
    config.import.carry.push("observation.images.head".into());
    Ok(import_robot_stage(dataset, &config, out)?)
}

/// Stage 5: cotrains the demo policy on both sets for `steps` steps (every other robot episode held out to
/// select `best/`).
pub fn train_policy(human: &Path, robot: &Path, out: &Path, steps: usize) -> Result<TrainReport> {
    let mut config = TrainStageConfig {
        robot: vec![robot.into()],
        human: vec![human.into()],
        validation: ValidationConfig {
            every_nth_episode: 2,
            every_steps: steps.div_ceil(2).max(1),
            ..Default::default()
        },
        checkpoint_every: 0,
        ..TrainStageConfig::default()
    };
    config.train.steps = steps;
    config.train.batch_size = 4;
    Ok(train(&config, out, Existing::Refuse, &mut |_| {})?)
}

/// Writes an observation file from frame `row` of a robot training set (its head image and measured TCP).
pub fn observation_from_robot_set(robot: &Path, row: usize, out: &Path) -> Result<()> {
    let mut set = TrainSet::open(robot)?;
    let key = "observation.images.head";
    if set.dataset.feature(key).is_some_and(|f| f.dtype == "video") {
        set.dataset.decode_video_column(key, trihands_dataset::video::DEFAULT_TOLERANCE_S)?;
    }
    let trihands_dataset::lerobot::Column::Image(cells) = &set.dataset.frames.columns[key] else {
        anyhow::bail!("{key} is not an image column");
    };
    let cell = cells.get(row).with_context(|| format!("the set has {} frames", cells.len()))?;
    let image = trihands_dataset::image::decode_image(&cell.bytes, &cell.path)?;
    let trihands_dataset::lerobot::Column::F32 { dim, values } = &set.dataset.frames.columns[keys::STATE] else {
        anyhow::bail!("{} is not a float column", keys::STATE);
    };
    let state: Vec<f64> = values[row * dim..(row + 1) * dim].iter().map(|&x| f64::from(x)).collect();
    let space = set.meta.config.space;
    let (camera_from_tcp, _) = space.decode(&state)?;
    let dir = out.parent().context("the observation file needs a folder")?;
    std::fs::create_dir_all(dir)?;
    image.save(dir.join("ego.png"))?;
    let file = ObservationFile {
        ego_image: "ego.png".into(),
        wrist_image: None,
        camera_from_tcp: PoseFile::from_pose(&camera_from_tcp),
        gripper_fraction: None,
    };
    std::fs::write(out, serde_json::to_string_pretty(&file)?)?;
    Ok(())
}

/// Stage 6: the run's `best/` checkpoint acts on one observation file.
pub fn act_on_observation(run: &Path, observation: &Path) -> Result<ChunkFile> {
    Ok(act_on_file(run, observation, &ActConfig { zero_noise: true, ..ActConfig::default() })?)
}

/// A stage, in chain order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Stage {
    /// [`triangulate`].
    Triangulate,
    /// [`fit_hands`].
    Fit,
    /// [`build_human_set`].
    BuildHuman,
    /// [`import_robot_set`].
    ImportRobot,
    /// [`train_policy`].
    Train,
    /// [`act_on_observation`].
    Act,
}

/// The bundled data, and the triangulation of its take when a stage needs it.
#[derive(Clone, Debug)]
pub struct Prepared {
    /// The bundled data's files.
    pub layout: RealLayout,
    /// The take's triangulation parquet (for the stages after [`Stage::Triangulate`]).
    pub triangulated: Option<PathBuf>,
}

/// Writes the bundled data into `ws` and runs every stage before `stage` on it, so that `stage`'s inputs exist.
pub fn prepare(ws: &Workspace, stage: Stage) -> Result<Prepared> {
    let layout = write_fixture(ws)?;
    let mut triangulated = None;
    if stage > Stage::Triangulate {
        let parquet = triangulate(&layout.take, &ws.triangulated())?;
        if stage > Stage::Fit {
            fit_hands(&parquet, &ws.fit())?;
        }
        if stage > Stage::BuildHuman {
            build_human_set(&ws.fit(), &layout, &parquet, &ws.human_set())?;
        }
        triangulated = Some(parquet);
    }
    if stage > Stage::ImportRobot {
        import_robot_set(&layout.robot, &layout.base_from_camera, &ws.robot_set())?;
    }
    if stage > Stage::Train {
        train_policy(&ws.human_set(), &ws.robot_set(), &ws.run(), 4)?;
        observation_from_robot_set(&ws.robot_set(), 0, &ws.observation())?;
    }
    Ok(Prepared { layout, triangulated })
}
