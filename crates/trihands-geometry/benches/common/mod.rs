//! Calibrations shared by the geometry benches.

use trihands_geometry::camera::{Fisheye624, ImageSize};

/// The MPS sample's factory RGB calibration rescaled 2880 → 1408 (fixtures/geometry/fisheye624_golden.json).
pub fn aria_rgb_1408() -> Fisheye624 {
    Fisheye624::new(
        [
            610.009719411475,
            714.2956248395055,
            707.293_603_993_677,
            0.411035882200732,
            -0.456468282322496,
            0.038303075146701,
            1.298336637403988,
            -1.770471163632234,
            0.654993502244781,
            -0.000079203062637,
            0.000044207001233,
            -0.000587384169463,
            0.00056439365081,
            0.000515794638327,
            0.000235027249453,
        ],
        ImageSize::new(1408, 1408),
        1.0,
        Some(707.5),
    )
    .expect("Aria RGB 1408")
}
