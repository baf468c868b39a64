//! What lerobot 0.4.4 saw when it loaded a dataset trihands wrote (fixtures/dataset/lerobot_load_check.json,
//! made by fixtures/dataset/check_lerobot_load.py from fixtures/dataset/trihands-robot-tiny) equals trihands'
//! own reading of that dataset: every tensor bit-identical, task strings intact, and lerobot's own
//! `delta_timestamps` action chunks (with `action_is_pad`) identical to trihands' `action.chunk`.

use std::path::Path;

use serde_json::Value;
use trihands_dataset::lerobot::Column;
use trihands_dataset::trainset::{TrainSet, keys};

fn floats(v: &Value) -> Vec<f32> {
    fn walk(v: &Value, out: &mut Vec<f32>) {
        match v {
            Value::Array(a) => a.iter().for_each(|x| walk(x, out)),
            Value::Number(n) => out.push(n.as_f64().unwrap_or(f64::NAN) as f32),
            _ => out.push(f32::NAN),
        }
    }
    let mut out = Vec::new();
    walk(v, &mut out);
    out
}

#[test]
fn lerobot_sees_what_trihands_wrote() {
    let dir = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../fixtures/dataset"));
    let record: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("lerobot_load_check.json")).unwrap()).unwrap();
    let set = TrainSet::open(&dir.join("trihands-robot-tiny")).unwrap();
    assert_eq!(record["lerobot_version"], "0.4.4");
    assert_eq!(record["num_frames"].as_u64().unwrap() as usize, set.len());
    assert_eq!(record["num_episodes"].as_u64().unwrap() as usize, set.dataset.episodes.len());
    let cols = &set.dataset.frames.columns;
    let items = record["items"].as_array().unwrap();
    assert_eq!(items.len(), 7);
    for item in items {
        let i = item["index"].as_u64().unwrap() as usize;
        let task = set.dataset.tasks[set.dataset.frames.task_index[i] as usize].as_str();
        assert_eq!(item["task"], task, "item {i}");
        assert_eq!(item["episode_index"].as_i64().unwrap(), set.dataset.frames.episode_index[i]);
        assert_eq!(item["frame_index"].as_i64().unwrap(), set.dataset.frames.frame_index[i]);
        assert_eq!(item["timestamp"].as_f64().unwrap() as f32, set.dataset.frames.timestamp[i]);
        for key in [keys::STATE, keys::ACTION, keys::CHUNK] {
            let Some(Column::F32 { dim, values }) = cols.get(key) else { panic!("{key}") };
            assert_eq!(floats(&item[key]), values[i * dim..(i + 1) * dim].to_vec(), "item {i} {key}");
        }
        let (chunk, pad) = set.chunk(i).unwrap();
        let lerobot_pad: Vec<bool> =
            item[keys::CHUNK_PAD].as_array().unwrap().iter().map(|b| b.as_bool().unwrap()).collect();
        assert_eq!(lerobot_pad, pad);
        // lerobot's own chunking of the per-frame action matches trihands' stored chunk (fixed camera).
        assert_eq!(floats(&item["delta_action"]), chunk.to_vec(), "item {i} delta_timestamps chunk");
        let delta_pad: Vec<bool> =
            item["delta_action_is_pad"].as_array().unwrap().iter().map(|b| b.as_bool().unwrap()).collect();
        assert_eq!(delta_pad, pad);
        // The wrist image: same pixels (lerobot gives float C×H×W in [0, 1]).
        let Some(Column::Image(cells)) = cols.get("observation.images.wrist") else { panic!("wrist") };
        let img = trihands_dataset::image::decode_image(&cells[i].bytes, "wrist").unwrap();
        let sum: f64 = img.pixels().flat_map(|p| p.0).map(|v| f64::from(v) / 255.0).sum();
        assert_eq!(item["wrist_shape"], serde_json::json!([3, img.height(), img.width()]));
        assert!((sum - item["wrist_sum"].as_f64().unwrap()).abs() < 1e-3, "item {i} wrist");
    }
}
