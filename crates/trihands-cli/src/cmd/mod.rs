//! One module per subcommand; each exposes `…Args` and `run`.

pub mod calib;
pub mod dataset;
pub mod mano;
pub mod policy;
pub mod robot;
pub mod triangulate;
pub mod undistort;
