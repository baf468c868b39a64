//! `trihands`: the command-line tool of the trihands toolkit.

mod cmd;

use clap::{Parser, Subcommand};

/// Turn everyday human videos into robot training data, and train and deploy cotrained robot policies.
#[derive(Parser, Debug)]
#[command(name = "trihands", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run the pipeline end to end on bundled synthetic data and write a report.
    Demo(cmd::demo::DemoArgs),
    /// Inspect camera calibration files (gopro_calibs.csv, Aria calibration JSON / online_calibration.jsonl).
    Calib(cmd::calib::CalibArgs),
    /// Undistort images from a calibrated camera into an extent-matched pinhole.
    Undistort(cmd::undistort::UndistortArgs),
    /// Detect hands and estimate 2-D joints and MANO parameters in every frame of a take's cameras (ONNX models).
    Detect(cmd::detect::DetectArgs),
    /// Triangulate multi-view 2-D hand keypoints into 3-D joints.
    Triangulate(cmd::triangulate::TriangulateArgs),
    /// Hand front end helpers: the box translation model between detectors' box conventions.
    Hands(cmd::hands::HandsArgs),
    /// MANO hand model: fit to triangulated joints.
    Mano(cmd::mano::ManoArgs),
    /// Build, import, inspect and plot human and robot datasets.
    Dataset(cmd::dataset::DatasetArgs),
    /// Train and run the cotrained flow-matching policy.
    Policy(cmd::policy::PolicyArgs),
    /// AgileX Piper: kinematics, replay on the simulated or real arm, monitoring.
    Robot(cmd::robot::RobotArgs),
    /// Evaluation statistics: success rates with Clopper–Pearson, Wilson and Gaussian intervals, from rollout logs.
    Eval(cmd::eval::EvalArgs),
    /// Experiments: the cotraining comparison with several seeds, paired episodes and bootstrap intervals.
    Experiment(cmd::experiment::ExperimentArgs),
    /// Write the synthetic world in the layouts of real data (a raw Ego-Exo4D take, a joint-space Piper dataset).
    Fixture(cmd::fixture::FixtureArgs),
    /// One training run of a comparison (started by `demo` and `experiment`, one process per run).
    #[command(hide = true)]
    TrainWorker(cmd::worker::WorkerArgs),
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    match &cli.command {
        Command::Demo(args) => cmd::demo::run(args),
        Command::Calib(args) => cmd::calib::run(args),
        Command::Undistort(args) => cmd::undistort::run(args),
        Command::Detect(args) => cmd::detect::run(args),
        Command::Triangulate(args) => cmd::triangulate::run(args),
        Command::Hands(args) => cmd::hands::run(args),
        Command::Mano(args) => cmd::mano::run(args),
        Command::Dataset(args) => cmd::dataset::run(args),
        Command::Policy(args) => cmd::policy::run(args),
        Command::Robot(args) => cmd::robot::run(args),
        Command::Eval(args) => cmd::eval::run(args),
        Command::Experiment(args) => cmd::experiment::run(args),
        Command::Fixture(args) => cmd::fixture::run(args),
        Command::TrainWorker(args) => cmd::worker::run(args),
    }
}
