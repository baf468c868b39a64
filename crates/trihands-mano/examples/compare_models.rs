//! Loads two or more MANO model files and checks that they hold the same model (same forward output on a
//! fixed pose), e.g. an `.npz` and its `.pkl`: `cargo run -p trihands-mano --example compare_models -- A B…`.

use nalgebra::Vector3;
use trihands_mano::{HandPose, ManoModel, ManoParams};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let paths: Vec<String> = std::env::args().skip(1).collect();
    let params = ManoParams {
        global_orient: Vector3::new(0.3, -0.2, 0.5),
        hand_pose: HandPose::AxisAngle((0..45).map(|i| 0.02 * f64::from(i % 7) - 0.05).collect()),
        betas: [0.5, -0.3, 0.2, 0.0, 0.1, 0.0, -0.1, 0.0, 0.0, 0.3],
        transl: Vector3::new(0.01, 0.02, 0.3),
        flat_hand_mean: false,
    };
    let mut first: Option<Vec<Vector3<f64>>> = None;
    for p in &paths {
        let m = ManoModel::load(p)?;
        let out = m.forward(&params)?;
        let diff = first.as_ref().map(|f| f.iter().zip(&out.vertices).map(|(a, b)| (a - b).norm()).fold(0.0, f64::max));
        println!(
            "{p}: {:?}, {} vertices, max vertex difference to the first file: {diff:?} m",
            m.side,
            m.v_template.len()
        );
        if first.is_none() {
            first = Some(out.vertices);
        }
    }
    Ok(())
}
