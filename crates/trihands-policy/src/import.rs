//! Loading HuggingFace `SiglipVisionModel` safetensors into [`crate::siglip::SiglipVision`].

use std::path::Path;

use burn::module::Module;
use burn::store::{ModuleSnapshot, PyTorchToBurnAdapter, SafetensorsStore};

use crate::error::{PolicyError, Result};
use crate::siglip::SiglipVision;

/// Loads HF weights (names `vision_model.…` or without that prefix; PyTorch `[out, in]` linear
/// layout, LayerNorm `weight/bias`) into `tower`. Every tower tensor must be present; extra
/// tensors (e.g. a pooling head) are ignored. Returns the number of tensors applied.
pub fn load_siglip_safetensors(tower: &mut SiglipVision, path: &Path) -> Result<usize> {
    if !path.is_file() {
        return Err(PolicyError::io(path, std::io::Error::new(std::io::ErrorKind::NotFound, "no such file")));
    }
    let mut store = SafetensorsStore::from_file(path)
        .with_from_adapter(PyTorchToBurnAdapter)
        .with_key_remapping(r"^vision_model\.", "")
        .allow_partial(true);
    let res = tower
        .load_from(&mut store)
        .map_err(|e| PolicyError::Weights { path: path.into(), message: format!("{e:?}") })?;
    if !res.missing.is_empty() || !res.errors.is_empty() {
        return Err(PolicyError::Weights {
            path: path.into(),
            message: format!("missing tensors {:?}, errors {:?}", res.missing, res.errors),
        });
    }
    let _ = tower.num_params();
    Ok(res.applied.len())
}
