//! `--joint-units` of `trihands dataset import-robot`; the joint-space conversion itself is
//! `trihands_pipeline::joint_space`.

/// Units of the recorded joint angles.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum JointUnits {
    /// Radians (lerobot's Piper recorders).
    Rad,
    /// Degrees.
    Deg,
}

impl From<JointUnits> for trihands_pipeline::joint_space::JointUnits {
    fn from(u: JointUnits) -> Self {
        match u {
            JointUnits::Rad => Self::Rad,
            JointUnits::Deg => Self::Deg,
        }
    }
}
