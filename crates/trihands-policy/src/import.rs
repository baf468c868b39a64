//! Loading HuggingFace `SiglipVisionModel` safetensors into [`crate::siglip::SiglipVision`].

use std::collections::BTreeMap;
use std::io::Read;
use std::path::Path;

use burn::module::Module;
use burn::store::{ModuleSnapshot, PyTorchToBurnAdapter, SafetensorsStore};

use crate::config::SiglipConfig;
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

/// The HF names and shapes (PyTorch layout, without the `vision_model.` prefix) of every tensor of a
/// SigLIP vision tower of config `c` (no pooling head).
pub fn siglip_tensor_shapes(c: &SiglipConfig) -> Vec<(String, Vec<usize>)> {
    let (d, i, p, ch) = (c.hidden_size, c.intermediate_size, c.patch_size, c.num_channels);
    let mut out = vec![
        ("embeddings.patch_embedding.weight".to_string(), vec![d, ch, p, p]),
        ("embeddings.patch_embedding.bias".to_string(), vec![d]),
        ("embeddings.position_embedding.weight".to_string(), vec![c.grid() * c.grid(), d]),
    ];
    for l in 0..c.num_hidden_layers {
        let n = |s: &str| format!("encoder.layers.{l}.{s}");
        for ln in ["layer_norm1", "layer_norm2"] {
            out.push((n(&format!("{ln}.weight")), vec![d]));
            out.push((n(&format!("{ln}.bias")), vec![d]));
        }
        for proj in ["q_proj", "k_proj", "v_proj", "out_proj"] {
            out.push((n(&format!("self_attn.{proj}.weight")), vec![d, d]));
            out.push((n(&format!("self_attn.{proj}.bias")), vec![d]));
        }
        out.push((n("mlp.fc1.weight"), vec![i, d]));
        out.push((n("mlp.fc1.bias"), vec![i]));
        out.push((n("mlp.fc2.weight"), vec![d, i]));
        out.push((n("mlp.fc2.bias"), vec![d]));
    }
    out.push(("post_layernorm.weight".into(), vec![d]));
    out.push(("post_layernorm.bias".into(), vec![d]));
    out
}

/// The tensor names and shapes in a safetensors file's header (names as stored).
pub fn safetensors_shapes(path: &Path) -> Result<BTreeMap<String, Vec<usize>>> {
    let bad = |m: String| PolicyError::Weights { path: path.into(), message: m };
    let mut f = std::fs::File::open(path).map_err(|e| PolicyError::io(path, e))?;
    let mut len = [0u8; 8];
    f.read_exact(&mut len).map_err(|e| PolicyError::io(path, e))?;
    let len = u64::from_le_bytes(len);
    let file_len = f.metadata().map_err(|e| PolicyError::io(path, e))?.len();
    if len > 100_000_000 || len + 8 > file_len {
        return Err(bad(format!("header length {len} does not fit a {file_len}-byte safetensors file")));
    }
    let mut header = vec![0u8; len as usize];
    f.read_exact(&mut header).map_err(|e| PolicyError::io(path, e))?;
    let v: serde_json::Value =
        serde_json::from_slice(&header).map_err(|e| PolicyError::Json { path: path.into(), source: e })?;
    let obj = v.as_object().ok_or_else(|| bad("header is not a JSON object".into()))?;
    let mut out = BTreeMap::new();
    for (name, t) in obj.iter().filter(|(k, _)| k.as_str() != "__metadata__") {
        let shape = t
            .get("shape")
            .and_then(|s| s.as_array())
            .and_then(|a| a.iter().map(|x| x.as_u64().map(|u| u as usize)).collect::<Option<Vec<_>>>())
            .ok_or_else(|| bad(format!("tensor `{name}` has no shape")))?;
        out.insert(name.clone(), shape);
    }
    Ok(out)
}

/// Loads an HF SigLIP `model.safetensors` into `tower` (built from `config`) after checking every tensor's
/// shape against the file's: a tensor the file lacks or holds with another shape is a
/// [`PolicyError::WeightShape`] naming it (and nothing is loaded). Returns the number of tensors applied.
pub fn init_vision_tower(tower: &mut SiglipVision, config: &SiglipConfig, path: &Path) -> Result<usize> {
    let file = safetensors_shapes(path)?;
    for (name, expected) in siglip_tensor_shapes(config) {
        let found = file.get(&format!("vision_model.{name}")).or_else(|| file.get(&name));
        match found {
            Some(shape) if *shape == expected => {}
            other => {
                return Err(PolicyError::WeightShape {
                    path: path.into(),
                    tensor: name,
                    expected,
                    found: other.map_or_else(|| "missing".to_string(), |s| format!("{s:?}")),
                });
            }
        }
    }
    load_siglip_safetensors(tower, path)
}

impl SiglipConfig {
    /// The tower of an HF `SiglipVisionConfig` `config.json` (`model_type` `siglip_vision_model`, or a
    /// full `siglip` config's `vision_config`); only the `gelu_pytorch_tanh` activation is supported.
    pub fn from_hf_config(path: &Path) -> Result<Self> {
        let v: serde_json::Value = crate::train::read_json(path)?;
        let v = if v.get("model_type").and_then(|m| m.as_str()) == Some("siglip") {
            v.get("vision_config").cloned().unwrap_or(serde_json::Value::Null)
        } else {
            v
        };
        let bad = |m: String| PolicyError::Config(format!("{}: {m}", path.display()));
        let get = |k: &str| -> Result<usize> {
            v.get(k).and_then(|x| x.as_u64()).map(|x| x as usize).ok_or_else(|| bad(format!("no integer `{k}`")))
        };
        if let Some(act) = v.get("hidden_act").and_then(|a| a.as_str())
            && act != "gelu_pytorch_tanh"
        {
            return Err(bad(format!("hidden_act {act:?} (the tower implements gelu_pytorch_tanh)")));
        }
        let c = Self {
            hidden_size: get("hidden_size")?,
            intermediate_size: get("intermediate_size")?,
            num_hidden_layers: get("num_hidden_layers")?,
            num_attention_heads: get("num_attention_heads")?,
            num_channels: v.get("num_channels").and_then(|x| x.as_u64()).map_or(3, |x| x as usize),
            image_size: get("image_size")?,
            patch_size: get("patch_size")?,
            layer_norm_eps: v.get("layer_norm_eps").and_then(|x| x.as_f64()).unwrap_or(1e-6),
        };
        c.validate()?;
        Ok(c)
    }
}
