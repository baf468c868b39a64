//! `trihands demo`: the pipeline on bundled synthetic data, stage by stage, into an output folder with a
//! markdown report. Every stage uses the crates' public APIs only, so each step can be reproduced from
//! the library (see `examples/`).

use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use image::{Rgb, RgbImage};
use nalgebra::{Rotation3, Vector2, Vector3};
use trihands_geometry::extent::{self, Axis};
use trihands_geometry::undistort::{Interpolation, RemapTable};
use trihands_geometry::{CameraModel, Fisheye624, ImageSize, Pinhole};
use trihands_sim::rollout::SuccessTable;

use crate::cmd::world::{self, save_png};

/// Arguments of `trihands demo`.
#[derive(clap::Args, Debug)]
pub struct DemoArgs {
    /// Output folder (created; files in it are replaced).
    #[arg(long, default_value = "demo-out")]
    pub out: PathBuf,
    /// A faster, smaller run (used by CI).
    #[arg(long)]
    pub quick: bool,
    /// Run only these stages (repeatable: geometry, robot, human, policy, eval); each reads what the
    /// earlier stages wrote under --out. Default: all.
    #[arg(long = "stage", value_parser = ["geometry", "robot", "human", "policy", "eval"])]
    pub stages: Vec<String>,
    /// How evaluation samples each chunk: `zero-noise` integrates the flow from zero noise (its
    /// deterministic sample; the default, measured better on the training environments), `seeded-noise`
    /// from Gaussian noise seeded per episode and call.
    #[arg(long, default_value = "zero-noise", value_parser = ["zero-noise", "seeded-noise"])]
    pub sampling: String,
    /// Blend the first N steps of every chunk from the arm's measured pose before the executor checks
    /// them (0: execute chunks as predicted; the safety envelope still checks every step).
    #[arg(long, default_value_t = 0)]
    pub blend_steps: usize,
    /// Training seeds per arm (every seed is evaluated on the same episodes; the table pools them).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=16))]
    pub seeds: u64,
    /// Override the number of optimisation steps per policy.
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=1_000_000))]
    pub train_steps: Option<u64>,
    /// Your own MANO right-hand model (`MANO_RIGHT.pkl` or `.npz`) instead of the bundled synthetic one.
    #[arg(long)]
    pub mano: Option<PathBuf>,
}

/// Runs `trihands demo`.
pub fn run(args: &DemoArgs) -> Result<()> {
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    // One demo per --out at a time (its stages replace folders under it).
    let _run_lock = trihands_geometry::output::OutputLock::acquire(&args.out, "run")
        .with_context(|| format!("--out {}", args.out.display()))?;
    let mut report = String::from("# trihands demo report\n\n");
    let start = Instant::now();
    let mut scale = world::Scale::new(args.quick);
    if let Some(steps) = args.train_steps {
        scale.train_steps = steps as usize;
    }
    writeln!(
        report,
        "Everything below was produced by this run on a synthetic tabletop world (`trihands-sim`), with {} \
         (`{}`). Scale: `{}`.\n",
        if args.quick { "the `--quick` settings" } else { "the default settings" },
        std::env::args().collect::<Vec<_>>().join(" "),
        serde_json::to_string(&scale)?,
    )?;
    let mut state = DemoState { world: world::World::new(scale)?, table: None };
    state.world.zero_noise = args.sampling == "zero-noise";
    state.world.blend_steps = args.blend_steps;
    state.world.seeds = args.seeds as usize;
    let all: [(&str, &str, StageFn); 5] = [
        ("geometry", "geometry: fisheye → extent-matched pinhole", geometry_stage),
        ("robot", "robot: scripted expert demonstrations on the simulated CAN arm → LeRobot v3.0", robot_stage),
        ("human", "human: MANO hand demonstrations → triangulation → MANO fit → human dataset", human_stage),
        ("policy", "policy: cotraining vs robot-only flow matching", train_stage),
        ("eval", "evaluation: closed loop in unseen and training environments", eval_stage),
    ];
    let stages: Vec<(&str, StageFn)> = all
        .iter()
        .filter(|(key, _, _)| args.stages.is_empty() || args.stages.iter().any(|s| s == key))
        .map(|(_, name, f)| (*name, *f))
        .collect();
    for (index, (name, stage)) in stages.iter().enumerate() {
        eprintln!("[{}/{}] {name}", index + 1, stages.len());
        let t = Instant::now();
        let section = stage(args, &mut state).with_context(|| format!("demo stage `{name}`"))?;
        writeln!(report, "## {}. {name}\n\n{section}\n_{:.1} s_\n", index + 1, t.elapsed().as_secs_f64())?;
    }
    if let Some(table) = &state.table {
        writeln!(report, "## Results\n\n{}\n\n{}", table.to_markdown(), conclusion(table))?;
    }
    writeln!(report, "Total: {:.1} s", start.elapsed().as_secs_f64())?;
    let report_path = if args.stages.is_empty() {
        args.out.join("report.md")
    } else {
        args.out.join(format!("report-{}.md", args.stages.join("-")))
    };
    crate::cmd::write_atomic(&report_path, report.as_bytes())?;
    println!("{report}");
    println!("report written to {}", report_path.display());
    Ok(())
}

type StageFn = fn(&DemoArgs, &mut DemoState) -> Result<String>;

/// What one stage hands to the next.
struct DemoState {
    world: world::World,
    table: Option<SuccessTable>,
}

fn robot_stage(args: &DemoArgs, state: &mut DemoState) -> Result<String> {
    world::robot_stage(&args.out, &mut state.world)
}

fn human_stage(args: &DemoArgs, state: &mut DemoState) -> Result<String> {
    let dir = args.out.join("mano");
    std::fs::create_dir_all(&dir)?;
    let model_path = match &args.mano {
        Some(p) => p.clone(),
        None => {
            let p = dir.join("synthetic_mano_right.npz");
            crate::cmd::write_atomic(&p, SYNTHETIC_MANO_NPZ)?;
            p
        }
    };
    world::human_stage(&args.out, &mut state.world, &model_path)
}

fn train_stage(args: &DemoArgs, state: &mut DemoState) -> Result<String> {
    world::train_stage(&args.out, &mut state.world)
}

fn eval_stage(args: &DemoArgs, state: &mut DemoState) -> Result<String> {
    let (text, table) = world::eval_stage(&args.out, &mut state.world)?;
    state.table = Some(table);
    Ok(text)
}

/// What the numbers say, stated from the intervals alone (nothing here is tuned to a result).
fn conclusion(table: &SuccessTable) -> String {
    let mut out = String::from("### What this run shows\n\n");
    for split in &table.splits {
        let get = |name: &str| split.rows.iter().find(|r| r.policy == name).map(|r| &r.mean);
        let (Some(co), Some(ro)) = (get("cotrained"), get("robot-only")) else { continue };
        let (a, b) = (co.pooled_clopper_pearson, ro.pooled_clopper_pearson);
        let verdict = if a.lower > b.upper {
            "cotraining **helps**: the pooled 95% Clopper–Pearson intervals do not overlap"
        } else if b.lower > a.upper {
            "cotraining **hurts**: the pooled 95% Clopper–Pearson intervals do not overlap"
        } else {
            "the comparison is **inconclusive** at this scale: the pooled 95% Clopper–Pearson intervals overlap"
        };
        out.push_str(&format!(
            "* {} environments: cotrained {}/{} ({:.0}% [{:.0}, {:.0}]) vs robot-only {}/{} ({:.0}% [{:.0}, {:.0}]); {verdict}.\n",
            split.environment,
            co.pooled_successes,
            co.pooled_episodes,
            a.estimate * 100.0,
            a.lower * 100.0,
            a.upper * 100.0,
            ro.pooled_successes,
            ro.pooled_episodes,
            b.estimate * 100.0,
            b.lower * 100.0,
            b.upper * 100.0,
        ));
    }
    // The convergence check (rung c): robot-only on the environments it was trained on, per task, with
    // the new layouts of the training palette beside it.
    let rates = |env: &str| -> Vec<(String, u64, u64)> {
        table
            .splits
            .iter()
            .filter(|s| s.environment == env)
            .flat_map(|s| &s.rows)
            .filter(|r| r.policy == "robot-only")
            .flat_map(|r| r.tasks.iter().flatten().map(|c| (c.task.clone(), c.successes, c.episodes)))
            .collect()
    };
    let seen = rates("seen");
    if !seen.is_empty() {
        let fmt =
            |v: &[(String, u64, u64)]| v.iter().map(|(t, k, n)| format!("{t} {k}/{n}")).collect::<Vec<_>>().join(", ");
        let passed = seen.iter().all(|(_, k, n)| *k * 5 >= *n * 4);
        out.push_str(&format!(
            "\n**Convergence check {}:** robot-only on the demonstrations' own environments: {} (the bar is 80% \
             per task); on new layouts of the training palette: {}.{}\n",
            if passed { "passed" } else { "not passed" },
            fmt(&seen),
            fmt(&rates("train")),
            if passed { "" } else { " The unseen-environment rows do not measure transfer yet." },
        ));
    }
    let any_success = table.splits.iter().flat_map(|s| &s.rows).any(|r| r.mean.pooled_successes > 0);
    if !any_success {
        out.push_str(
            "\n**Neither policy completed a task in this run.** Their chunks were refused by the safety envelope or \
             ran out of time (reasons in the evaluation stage and in `eval/rollouts.jsonl`), so this run says \
             nothing about the effect of cotraining; only the pipeline around the policies is demonstrated.\n",
        );
    }
    out.push_str(
        "\nThese are small policies trained for minutes on a few demonstrations; the paper's finding that \
         cotraining needs many more steps than robot-only training applies. Read the training-environment row as \
         the convergence check before reading the unseen-environment row as transfer.\n",
    );
    out
}

/// The synthetic MANO model (MANO's layout, made-up values) bundled for the demo; users pass their own.
pub const SYNTHETIC_MANO_NPZ: &[u8] = include_bytes!("../../../../fixtures/mano/synthetic_mano_right.npz");

/// The Aria RGB camera of the MPS sample at 1408² (cameras.md §4.1), the human's head-mounted fisheye.
pub fn aria_rgb_1408() -> Result<Fisheye624> {
    Ok(trihands_geometry::calib::aria::mps_sample_rgb_1408()?)
}

/// A RealSense-D435i-like robot head camera (640×480, f = 616 px).
pub fn robot_head_camera() -> Result<Pinhole> {
    Ok(Pinhole::new(616.0, 616.0, 319.5, 239.5, ImageSize::new(640, 480))?)
}

/// Renders a tabletop plane `depth_m` in front of a camera: 5 cm checker tiles with three coloured discs.
pub fn render_tabletop(camera: &dyn CameraModel, depth_m: f64) -> RgbImage {
    let size = camera.image_size();
    let discs = [
        (Vector2::new(0.08, 0.03), 0.04, [220u8, 60, 40]),
        (Vector2::new(-0.12, -0.06), 0.05, [40, 160, 70]),
        (Vector2::new(0.0, 0.12), 0.03, [50, 80, 220]),
    ];
    let mut image = RgbImage::new(size.width, size.height);
    for (x, y, pixel) in image.enumerate_pixels_mut() {
        let Some(ray) = camera.unproject(&Vector2::new(f64::from(x), f64::from(y))) else { continue };
        let hit = ray * depth_m;
        let p = Vector2::new(hit.x, hit.y);
        let colour = discs.iter().find(|(c, r, _)| (p - c).norm() < *r).map(|d| d.2).unwrap_or_else(|| {
            let tile = ((p.x / 0.05).floor() as i64 + (p.y / 0.05).floor() as i64).rem_euclid(2);
            if tile == 0 { [235, 225, 200] } else { [90, 70, 60] }
        });
        *pixel = Rgb(colour);
    }
    image
}

fn geometry_stage(args: &DemoArgs, _state: &mut DemoState) -> Result<String> {
    let human = aria_rgb_1408()?;
    let robot = robot_head_camera()?;
    let depth_human = 0.45;
    let fisheye = render_tabletop(&human, depth_human);
    let out = args.out.join("geometry");
    std::fs::create_dir_all(&out)?;
    save_png(&fisheye, &out.join("human_fisheye.png"))?;

    // The human view undistorted into a pinhole with the robot camera's field of view (extent matching).
    let size = if args.quick { ImageSize::new(320, 240) } else { ImageSize::new(640, 480) };
    let matched = extent::extent_matched_pinhole(&robot, size)?;
    let t = Instant::now();
    let table = RemapTable::build(&human, &matched, &Rotation3::identity());
    let prepared = table.prepare(human.image_size(), Interpolation::OpenCvLinear);
    let build_ms = t.elapsed().as_secs_f64() * 1e3;
    let t = Instant::now();
    let undistorted = prepared.apply(&fisheye)?;
    let apply_ms = t.elapsed().as_secs_f64() * 1e3;
    save_png(&undistorted, &out.join("human_extent_matched.png"))?;

    // A wide pinhole view of the same frame, for comparison.
    let wide = extent::pinhole_for_fov_along(size, 100f64.to_radians(), Axis::Horizontal)?;
    let wide_view =
        RemapTable::build(&human, &wide, &Rotation3::identity()).apply(&fisheye, Interpolation::Bilinear)?;
    save_png(&wide_view, &out.join("human_pinhole_100deg.png"))?;

    // Where the robot must see the scene so that objects fill the same fraction of its image as in the
    // human's undistorted 100° view: z_robot = z_human·(H_c/f_c)·(f_s/H_s).
    let depth_robot = extent::extent_matched_depth(depth_human, &wide, &robot, Axis::Vertical);
    let robot_view = render_tabletop(&robot, depth_robot);
    save_png(&robot_view, &out.join("robot_at_matched_depth.png"))?;

    let centre_ray = human.unproject(&Vector2::new(714.494, 705.405)).unwrap_or_else(Vector3::z);
    let (hfov, vfov) = robot.field_of_view();
    Ok(format!(
        "Human camera: Aria RGB Fisheye624 1408×1408 (valid up to {:.1}° off axis; centre ray {:.3?}).  \n\
         Robot camera: pinhole 640×480, f = 616 px ({:.1}° × {:.1}°).  \n\
         Extent-matched human pinhole {}×{}: fx = {:.1}, fy = {:.1}; map built in {build_ms:.1} ms, applied in {apply_ms:.1} ms.  \n\
         A table {depth_human} m from the human camera, seen in its 100° undistorted view (f = {:.1} px), fills the same \
         image fraction as the same table {depth_robot:.3} m from the robot camera (extent-matched depth).  \n\
         Images: `geometry/human_fisheye.png`, `geometry/human_extent_matched.png`, `geometry/human_pinhole_100deg.png`, \
         `geometry/robot_at_matched_depth.png`.\n",
        human.max_valid_angle().to_degrees(),
        centre_ray.as_slice(),
        hfov.to_degrees(),
        vfov.to_degrees(),
        matched.size.width,
        matched.size.height,
        matched.fx,
        matched.fy,
        wide.fy,
    ))
}
