//! HF `SiglipVisionModel` safetensors import against golden outputs from transformers.

use serde::Deserialize;
use trihands_policy::burn::prelude::*;
use trihands_policy::config::SiglipConfig;
use trihands_policy::import::load_siglip_safetensors;
use trihands_policy::siglip::SiglipVision;

use crate::common::{dev, host, max_abs_diff};

const DIR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../fixtures/policy/siglip_tiny");

#[derive(Deserialize)]
struct Case {
    input_shape: Vec<usize>,
    input: Vec<f32>,
    output_shape: Vec<usize>,
    output: Vec<f32>,
}

#[derive(Deserialize)]
struct Golden {
    full: Case,
    interp: Case,
}

fn tiny_hf_config() -> SiglipConfig {
    SiglipConfig {
        hidden_size: 32,
        intermediate_size: 48,
        num_hidden_layers: 2,
        num_attention_heads: 4,
        num_channels: 3,
        image_size: 16,
        patch_size: 4,
        layer_norm_eps: 1e-6,
    }
}

fn run(tower: &SiglipVision, case: &Case) -> Vec<f32> {
    let s = &case.input_shape;
    let x = Tensor::<1>::from_floats(case.input.as_slice(), &dev()).reshape([s[0], s[1], s[2], s[3]]);
    let y = tower.forward(x);
    assert_eq!(y.dims().to_vec(), case.output_shape);
    host(y)
}

#[test]
fn hf_siglip_weights_reproduce_last_hidden_state() {
    let golden: Golden =
        serde_json::from_str(&std::fs::read_to_string(format!("{DIR}/golden.json")).expect("golden.json"))
            .expect("golden json");
    let mut tower = SiglipVision::new(&tiny_hf_config(), &dev());
    let path = std::path::PathBuf::from(format!("{DIR}/model.safetensors"));
    let applied = load_siglip_safetensors(&mut tower, &path).expect("load");
    // patch conv w+b, pos emb, 2 × (2 LN × 2 + 4 linear × 2 + 2 fc × 2), post LN × 2
    assert_eq!(applied, 3 + 2 * 16 + 2);
    let full = run(&tower, &golden.full);
    let err = max_abs_diff(&full, &golden.full.output);
    assert!(err < 1e-4, "native grid max |Δ| = {err}");
    // 8×8 input: bicubically interpolated 2×2 position grid (HF interpolate_pos_encoding)
    let small = run(&tower, &golden.interp);
    let err = max_abs_diff(&small, &golden.interp.output);
    assert!(err < 1e-4, "interpolated grid max |Δ| = {err}");
}

#[test]
fn missing_weight_file_is_an_error() {
    let mut tower = SiglipVision::new(&tiny_hf_config(), &dev());
    let r = load_siglip_safetensors(&mut tower, std::path::Path::new("does-not-exist.safetensors"));
    assert!(r.is_err());
}
