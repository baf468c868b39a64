//! The tasks, their environments, grasp attachment and success checks.
//!
//! Two of the paper's tasks, with success metrics mirroring the paper's:
//! * **Pick** ("pick up the cube"): success when the cube ends the episode held at least
//!   [`PICK_LIFT_M`] above its resting height.
//! * **Pull** ("pull the box towards the robot"): a box with a handle bar on top; success when the box
//!   has slid at least [`PULL_DISTANCE_M`] towards the robot base (−x).
//!
//! Train and test environments differ in object colour, tablecloth and distractor, as in the paper:
//! [`Split::Train`] draws from one palette, [`Split::Test`] from a disjoint one, so a test environment is
//! never seen in training.

use nalgebra::{Point3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use trihands_geometry::Pose;

use crate::motion::{KeyPose, MotionStyle, ToolTrajectory, sample_path, top_down};
use crate::scene::{Body, Material, Rgb8, Scene, Shape, Table, Texture};

/// How high the cube must end up above its resting height for a Pick success (m).
pub const PICK_LIFT_M: f64 = 0.05;
/// How far the box must slide towards the robot for a Pull success (m).
pub const PULL_DISTANCE_M: f64 = 0.08;
/// A closed grasp captures a grasp point within this distance of the tool centre (m).
pub const CAPTURE_RADIUS_M: f64 = 0.02;
/// Closure above which the grasp counts as closed.
pub const CLOSED: f64 = 0.5;

/// A task.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TaskKind {
    /// Pick up the cube.
    Pick,
    /// Pull the box towards the robot.
    Pull,
}

impl TaskKind {
    /// Both tasks.
    pub const ALL: [TaskKind; 2] = [TaskKind::Pick, TaskKind::Pull];

    /// Short name (`pick`, `pull`).
    pub fn name(self) -> &'static str {
        match self {
            TaskKind::Pick => "pick",
            TaskKind::Pull => "pull",
        }
    }

    /// The language instruction stored with demonstrations.
    pub fn instruction(self) -> &'static str {
        match self {
            TaskKind::Pick => "pick up the cube",
            TaskKind::Pull => "pull the box towards the robot",
        }
    }

    /// Parses a short name.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|t| t.name() == name)
    }
}

/// Which environment distribution.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Split {
    /// Environments seen in training.
    Train,
    /// Unseen environments (other object colours, tablecloths and distractors).
    Test,
    /// Where the human demonstrations happen: a broader palette (five object colours, four tablecloths,
    /// checker or stripe textures) disjoint from both the training and the test palettes, as everyday
    /// human video comes from kitchens unrelated to the robot's test scenes.
    Human,
}

impl Split {
    /// Short name (`train`, `test`).
    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Test => "test",
            Split::Human => "human",
        }
    }
}

/// One environment: a task, a split and the seed that draws everything else.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct EnvSpec {
    /// The task.
    pub task: TaskKind,
    /// Train or test distribution.
    pub split: Split,
    /// Seed of the layout, colours and textures.
    pub seed: u64,
}

const HUMAN_OBJECT_COLOURS: [Rgb8; 5] =
    [[30, 170, 170], [210, 90, 140], [130, 130, 40], [110, 60, 30], [235, 235, 235]];
const HUMAN_CLOTHS: [(Rgb8, Rgb8); 4] = [
    ([240, 240, 225], [200, 200, 185]),
    ([180, 160, 200], [130, 110, 150]),
    ([200, 225, 235], [150, 175, 190]),
    ([120, 120, 120], [80, 80, 80]),
];
const TRAIN_OBJECT_COLOURS: [Rgb8; 3] = [[200, 40, 40], [40, 90, 200], [40, 160, 70]];
const TEST_OBJECT_COLOURS: [Rgb8; 3] = [[230, 200, 30], [150, 60, 180], [240, 130, 30]];
const TRAIN_CLOTHS: [(Rgb8, Rgb8); 3] =
    [([225, 215, 190], [190, 175, 150]), ([200, 205, 210], [160, 165, 175]), ([210, 190, 170], [120, 100, 90])];
const TEST_CLOTHS: [(Rgb8, Rgb8); 3] =
    [([170, 200, 170], [110, 150, 110]), ([230, 180, 180], [200, 120, 120]), ([150, 170, 210], [90, 110, 170])];

/// The names of a task's bodies: what the tool grasps and what must move.
const CUBE: &str = "cube";
const BOX: &str = "box";
const HANDLE: &str = "box_handle";
const DISTRACTOR: &str = "distractor";

/// A grasped object: the bodies moving with the tool, and each one's pose in the tool frame at capture.
#[derive(Debug, Clone, PartialEq)]
struct Attachment {
    tool_from_bodies: Vec<(usize, Pose)>,
    /// Tool position at capture (Pull moves the box by the tool's horizontal displacement).
    tool_at_capture: Vector3<f64>,
    bodies_at_capture: Vec<(usize, Pose)>,
}

/// The state of one environment while a demonstrator acts in it.
#[derive(Debug, Clone, PartialEq)]
pub struct TaskWorld {
    /// What was drawn.
    pub spec: EnvSpec,
    /// The world now.
    pub scene: Scene,
    /// Where the task object started (its centre).
    pub start: Point3<f64>,
    attachment: Option<Attachment>,
}

impl TaskWorld {
    /// Draws the environment of `spec`.
    pub fn new(spec: EnvSpec) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(spec.seed ^ 0x5eed_7a5c_0000_0000 ^ ((spec.task as u64) << 8));
        let (colours, cloths): (&[Rgb8], &[(Rgb8, Rgb8)]) = match spec.split {
            Split::Train => (&TRAIN_OBJECT_COLOURS, &TRAIN_CLOTHS),
            Split::Test => (&TEST_OBJECT_COLOURS, &TEST_CLOTHS),
            Split::Human => (&HUMAN_OBJECT_COLOURS, &HUMAN_CLOTHS),
        };
        let colour = colours[rng.random_range(0..colours.len())];
        let (cloth_a, cloth_b) = cloths[rng.random_range(0..cloths.len())];
        let checker = match spec.split {
            Split::Train => true,
            Split::Test => false,
            Split::Human => rng.random_bool(0.5),
        };
        let cloth_texture = if checker {
            Texture::Checker { tile_m: rng.random_range(0.04..0.07), other: cloth_b }
        } else {
            Texture::Stripes { period_m: rng.random_range(0.03..0.06), other: cloth_b }
        };
        let table = Table {
            half_extent_m: [0.45, 0.6],
            centre_xy_m: [0.25, 0.0],
            cloth: Material { colour: cloth_a, texture: cloth_texture },
            floor: [70, 70, 80],
        };
        let x = rng.random_range(0.28..0.36);
        let y = rng.random_range(-0.08..0.08);
        let yaw = rng.random_range(-0.3..0.3);
        let mut bodies = Vec::new();
        match spec.task {
            TaskKind::Pick => {
                let h = 0.02;
                bodies.push(Body {
                    name: CUBE.into(),
                    shape: Shape::Cuboid { half_extents: [h, h, h] },
                    world_from_body: Pose::from_parts(
                        Translation3::new(x, y, h),
                        UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
                    ),
                    material: Material::solid(colour),
                });
            }
            TaskKind::Pull => {
                let half = [0.05, 0.07, 0.025];
                let centre = Vector3::new(x + 0.07, y, half[2]);
                let rot = UnitQuaternion::from_euler_angles(0.0, 0.0, yaw * 0.3);
                bodies.push(Body {
                    name: BOX.into(),
                    shape: Shape::Cuboid { half_extents: half },
                    world_from_body: Pose::from_parts(Translation3::from(centre), rot),
                    material: Material { colour, texture: Texture::Stripes { period_m: 0.04, other: darker(colour) } },
                });
                bodies.push(Body {
                    name: HANDLE.into(),
                    shape: Shape::Capsule { a: [0.0, -0.04, 0.0], b: [0.0, 0.04, 0.0], radius: 0.008 },
                    world_from_body: Pose::from_parts(
                        Translation3::from(centre + Vector3::new(0.0, 0.0, half[2] + 0.012)),
                        rot,
                    ),
                    material: Material::solid([60, 60, 60]),
                });
            }
        }
        // A distractor the policy must ignore: a sphere away from the task object.
        let side = if y > 0.0 { -1.0 } else { 1.0 };
        let r = rng.random_range(0.015..0.025);
        let distractor_colour = colours[(colours.iter().position(|c| *c == colour).unwrap_or(0) + 1) % colours.len()];
        bodies.push(Body {
            name: DISTRACTOR.into(),
            shape: Shape::Sphere { radius: r },
            world_from_body: Pose::translation(rng.random_range(0.18..0.38), side * rng.random_range(0.13..0.2), r),
            material: Material::solid(distractor_colour),
        });
        let scene = Scene { table, bodies, light_towards: [0.3, -0.4, 1.0], sky: [150, 170, 190] };
        let start = scene.body(task_body(spec.task)).map_or(Point3::origin(), Body::centre);
        Self { spec, scene, start, attachment: None }
    }

    /// The point a grasp must close on (world).
    pub fn grasp_point(&self) -> Point3<f64> {
        match self.spec.task {
            TaskKind::Pick => self.scene.body(CUBE).map_or(self.start, Body::centre),
            TaskKind::Pull => self.scene.body(HANDLE).map_or(self.start, Body::centre),
        }
    }

    /// Whether an object is held.
    pub fn holding(&self) -> bool {
        self.attachment.is_some()
    }

    /// Advances the world to a new tool pose and closure: a closing grasp near the grasp point captures
    /// the object, an opening one releases it (a released cube falls back onto the table); a held object
    /// follows the tool (the Pull box only slides, keeping its height and orientation).
    pub fn step(&mut self, world_from_tool: &Pose, closure: f64) {
        let tool = world_from_tool.translation.vector;
        if closure < CLOSED {
            if self.attachment.take().is_some()
                && self.spec.task == TaskKind::Pick
                && let Some(cube) = self.scene.body_mut(CUBE)
            {
                cube.world_from_body.translation.vector.z = 0.02;
            }
            return;
        }
        if self.attachment.is_none() {
            if (self.grasp_point().coords - tool).norm() > CAPTURE_RADIUS_M {
                return;
            }
            let names: &[&str] = match self.spec.task {
                TaskKind::Pick => &[CUBE],
                TaskKind::Pull => &[BOX, HANDLE],
            };
            let idx: Vec<usize> =
                names.iter().filter_map(|n| self.scene.bodies.iter().position(|b| b.name == *n)).collect();
            self.attachment = Some(Attachment {
                tool_from_bodies: idx
                    .iter()
                    .map(|&i| (i, world_from_tool.inverse() * self.scene.bodies[i].world_from_body))
                    .collect(),
                tool_at_capture: tool,
                bodies_at_capture: idx.iter().map(|&i| (i, self.scene.bodies[i].world_from_body)).collect(),
            });
        }
        let Some(att) = &self.attachment else { return };
        match self.spec.task {
            TaskKind::Pick => {
                for (i, tool_from_body) in &att.tool_from_bodies {
                    let mut p = world_from_tool * tool_from_body;
                    // The cube cannot go through the table.
                    p.translation.vector.z = p.translation.vector.z.max(0.02);
                    self.scene.bodies[*i].world_from_body = p;
                }
            }
            TaskKind::Pull => {
                let mut delta = tool - att.tool_at_capture;
                delta.z = 0.0;
                for (i, start) in &att.bodies_at_capture {
                    let mut p = *start;
                    p.translation.vector += delta;
                    self.scene.bodies[*i].world_from_body = p;
                }
            }
        }
    }

    /// How far the task has progressed: lift height (Pick) or pull distance towards the robot (Pull), m.
    pub fn progress_m(&self) -> f64 {
        let now = self.scene.body(task_body(self.spec.task)).map_or(self.start, Body::centre);
        match self.spec.task {
            TaskKind::Pick => now.z - self.start.z,
            TaskKind::Pull => self.start.x - now.x,
        }
    }

    /// The task's success check (see the module docs).
    pub fn success(&self) -> bool {
        match self.spec.task {
            TaskKind::Pick => self.holding() && self.progress_m() >= PICK_LIFT_M,
            TaskKind::Pull => self.progress_m() >= PULL_DISTANCE_M,
        }
    }

    /// The scripted key poses that solve the task in this environment with `style`.
    pub fn solution_keys(&self, style: &MotionStyle) -> Vec<KeyPose> {
        let g = self.grasp_point().coords;
        let q = top_down(style.tilt_rad);
        let at = |p: Vector3<f64>, closure: f64, dwell_s: f64| KeyPose {
            world_from_tool: Pose::from_parts(Translation3::from(p), q),
            closure,
            dwell_s,
        };
        let rise = if self.spec.task == TaskKind::Pick { 0.08 } else { 0.06 };
        let pre = g + Vector3::new(0.0, style.approach_side_m, rise);
        match self.spec.task {
            TaskKind::Pick => vec![
                at(pre, 0.0, 0.0),
                at(g, 0.0, 0.0),
                at(g, 1.0, 0.3),
                at(g + Vector3::new(0.0, 0.0, 0.09), 1.0, 0.5),
            ],
            TaskKind::Pull => {
                let pulled = g - Vector3::new(0.12, 0.0, 0.0);
                vec![
                    at(pre, 0.0, 0.0),
                    at(g, 0.0, 0.0),
                    at(g, 1.0, 0.3),
                    at(pulled, 1.0, 0.0),
                    at(pulled, 0.0, 0.0),
                    at(pulled + Vector3::new(0.0, 0.0, 0.05), 0.0, 0.3),
                ]
            }
        }
    }

    /// The scripted demonstration from `start` (tool pose) with `style`, and the world at every frame
    /// (the world ends in its final state).
    pub fn demonstrate(
        &mut self,
        start: &Pose,
        style: &MotionStyle,
        fps: u32,
    ) -> crate::Result<(ToolTrajectory, Vec<Scene>)> {
        let keys = self.solution_keys(style);
        let traj = sample_path(start, 0.0, &keys, style, fps)?;
        let mut scenes = Vec::with_capacity(traj.len());
        for (p, &c) in traj.world_from_tool.iter().zip(&traj.closure) {
            self.step(p, c);
            scenes.push(self.scene.clone());
        }
        Ok((traj, scenes))
    }
}

fn task_body(task: TaskKind) -> &'static str {
    match task {
        TaskKind::Pick => CUBE,
        TaskKind::Pull => BOX,
    }
}

fn darker(c: Rgb8) -> Rgb8 {
    c.map(|v| (f64::from(v) * 0.6) as u8)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn start_pose() -> Pose {
        Pose::from_parts(Translation3::new(0.2, 0.0, 0.2), top_down(0.0))
    }

    #[test]
    fn scripted_solutions_succeed_in_every_environment_kind() {
        for task in TaskKind::ALL {
            for split in [Split::Train, Split::Test] {
                for seed in 0..5 {
                    let mut w = TaskWorld::new(EnvSpec { task, split, seed });
                    assert!(!w.success());
                    let (traj, scenes) = w.demonstrate(&start_pose(), &MotionStyle::robot_expert(), 30).unwrap();
                    assert_eq!(traj.len(), scenes.len());
                    assert!(w.success(), "{task:?} {split:?} {seed}: progress {}", w.progress_m());
                }
            }
        }
    }

    #[test]
    fn closing_away_from_the_object_grasps_nothing() {
        let mut w = TaskWorld::new(EnvSpec { task: TaskKind::Pick, split: Split::Train, seed: 3 });
        let far =
            Pose::from_parts(Translation3::from(w.grasp_point().coords + Vector3::new(0.05, 0.0, 0.0)), top_down(0.0));
        w.step(&far, 1.0);
        assert!(!w.holding());
        let lifted =
            Pose::from_parts(Translation3::from(far.translation.vector + Vector3::new(0.0, 0.0, 0.1)), top_down(0.0));
        w.step(&lifted, 1.0);
        assert!(!w.success());
        assert!(w.progress_m().abs() < 1e-12);
    }

    #[test]
    fn released_cube_falls_back() {
        let mut w = TaskWorld::new(EnvSpec { task: TaskKind::Pick, split: Split::Test, seed: 1 });
        let g = Pose::from_parts(Translation3::from(w.grasp_point().coords), top_down(0.0));
        w.step(&g, 1.0);
        assert!(w.holding());
        let up =
            Pose::from_parts(Translation3::from(g.translation.vector + Vector3::new(0.0, 0.0, 0.1)), top_down(0.0));
        w.step(&up, 1.0);
        assert!(w.success());
        w.step(&up, 0.0);
        assert!(!w.holding() && !w.success());
    }

    #[test]
    fn human_palette_is_disjoint_from_train_and_test() {
        for c in HUMAN_OBJECT_COLOURS {
            assert!(!TRAIN_OBJECT_COLOURS.contains(&c) && !TEST_OBJECT_COLOURS.contains(&c));
        }
        for c in HUMAN_CLOTHS {
            assert!(!TRAIN_CLOTHS.contains(&c) && !TEST_CLOTHS.contains(&c));
        }
        for seed in 0..10 {
            let w = TaskWorld::new(EnvSpec { task: TaskKind::Pull, split: Split::Human, seed });
            assert!(HUMAN_OBJECT_COLOURS.contains(&w.scene.body(BOX).unwrap().material.colour));
        }
    }

    #[test]
    fn train_and_test_palettes_are_disjoint() {
        for seed in 0..10 {
            let a = TaskWorld::new(EnvSpec { task: TaskKind::Pick, split: Split::Train, seed });
            let b = TaskWorld::new(EnvSpec { task: TaskKind::Pick, split: Split::Test, seed });
            let ca = a.scene.body(CUBE).unwrap().material.colour;
            let cb = b.scene.body(CUBE).unwrap().material.colour;
            assert!(TRAIN_OBJECT_COLOURS.contains(&ca) && TEST_OBJECT_COLOURS.contains(&cb));
            assert_ne!(a.scene.table.cloth, b.scene.table.cloth);
        }
    }
}
