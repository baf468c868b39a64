//! Device selection by name (`--device`).

use burn::prelude::Device;

use crate::error::{PolicyError, Result};

/// Parses a device name: `flex` (default CPU backend), `ndarray` (feature `ndarray`), `wgpu`
/// (feature `wgpu`, any graphics API), `cuda` / `cuda:N` (feature `cuda`). The returned device has
/// no autodiff; training code calls `.autodiff()` on it.
pub fn parse_device(name: &str) -> Result<Device> {
    let lower = name.trim().to_ascii_lowercase();
    match lower.as_str() {
        "flex" | "cpu" | "" => Ok(Device::flex()),
        #[cfg(feature = "ndarray")]
        "ndarray" => {
            #[allow(deprecated)]
            let d = Device::ndarray();
            Ok(d)
        }
        #[cfg(feature = "wgpu")]
        "wgpu" => Ok(Device::wgpu(Default::default())),
        #[cfg(feature = "cuda")]
        s if s == "cuda" || s.starts_with("cuda:") => {
            let index: usize =
                s.strip_prefix("cuda:").map_or(Ok(0), str::parse).map_err(|_| PolicyError::Device(name.to_string()))?;
            Ok(Device::cuda(index))
        }
        _ => Err(PolicyError::Device(name.to_string())),
    }
}
