//! `trihands hands …`: the hand front end's helpers.
//!
//! * `trihands hands train-box-translation --pairs pairs.jsonl --out box.bpk [--epochs N] [--held-out 0.1]`:
//!   trains the box translation MLP (`trihands_hands::box_translation`) on box pairs where both detectors
//!   fired, reports the error on a held-out share of the pairs, and writes the checkpoint (`box.bpk` and
//!   `box.bpk.json`).
//! * `trihands hands translate-boxes --model box.bpk --boxes in.jsonl --out out.jsonl`: translates boxes, one
//!   JSON object a line with `image_size`, `hand` and `box` (`[x0, y0, x1, y1]`); every other field is kept,
//!   `box` becomes the translated box and `source_box` the original. With a box-pair file (`from`/`to`) as
//!   `--boxes`, `from` is translated and the error against `to` is printed.

use std::io::BufRead;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use serde_json::Value;
use trihands_geometry::ImageSize;
use trihands_hands::box_translation::{BoxTranslationConfig, BoxTranslator, read_box_pairs, split_pairs};
use trihands_hands::{BoundingBox, Chirality};

/// Arguments of `trihands hands`.
#[derive(clap::Args, Debug)]
pub struct HandsArgs {
    #[command(subcommand)]
    command: HandsCommand,
}

#[derive(clap::Subcommand, Debug)]
enum HandsCommand {
    /// Train the box translation model (one detector's boxes → another's convention) on box pairs.
    #[command(
        after_help = "Pair file: one JSON object a line, {\"image_size\": [w, h], \"hand\": \"left\"|\"right\", \"from\": [x0, y0, x1, y1], \"to\": [x0, y0, x1, y1]} (pixels). The checkpoint is the burn record at --out and its header <out>.json; an existing checkpoint is replaced only when trihands wrote it."
    )]
    TrainBoxTranslation {
        /// Box pairs (JSONL).
        #[arg(long)]
        pairs: PathBuf,
        /// Output weights file (the header goes to OUT.json).
        #[arg(long)]
        out: PathBuf,
        /// Passes over the training pairs (default 200).
        #[arg(long, value_parser = super::limits::usize_in(1, 1_000_000))]
        epochs: Option<usize>,
        /// Hidden units per layer (default 64).
        #[arg(long, value_parser = super::limits::usize_in(1, 4096))]
        hidden: Option<usize>,
        /// Hidden layers (default 2).
        #[arg(long, value_parser = super::limits::usize_in(1, 16))]
        layers: Option<usize>,
        /// Pairs per Adam step (default 64).
        #[arg(long, value_parser = super::limits::usize_in(1, 1_000_000))]
        batch_size: Option<usize>,
        /// Initial learning rate (default 3e-3, decayed linearly to 10 %).
        #[arg(long, value_parser = super::limits::f64_in(0.0, true, 10.0))]
        learning_rate: Option<f64>,
        /// Seed of the weights, the minibatch order and the held-out split.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Share of the pairs held out of training to report the error on (0 trains on all of them).
        #[arg(long, default_value_t = 0.1, value_parser = super::limits::f64_in(0.0, false, 0.9))]
        held_out: f64,
    },
    /// Translate boxes with a trained box translation model.
    TranslateBoxes {
        /// The weights file written by train-box-translation (its header MODEL.json beside it).
        #[arg(long)]
        model: PathBuf,
        /// Boxes (JSONL: image_size, hand, box; or a pair file: image_size, hand, from, to).
        #[arg(long)]
        boxes: PathBuf,
        /// Output JSONL (written atomically).
        #[arg(long)]
        out: PathBuf,
    },
}

/// Runs `trihands hands`.
pub fn run(args: &HandsArgs) -> anyhow::Result<()> {
    match &args.command {
        HandsCommand::TrainBoxTranslation {
            pairs,
            out,
            epochs,
            hidden,
            layers,
            batch_size,
            learning_rate,
            seed,
            held_out,
        } => {
            let all = read_box_pairs(pairs)?;
            let (train, test) = split_pairs(&all, *held_out, *seed)?;
            let d = BoxTranslationConfig::default();
            let config = BoxTranslationConfig {
                hidden: hidden.unwrap_or(d.hidden),
                layers: layers.unwrap_or(d.layers),
                epochs: epochs.unwrap_or(d.epochs),
                batch_size: batch_size.unwrap_or(d.batch_size),
                learning_rate: learning_rate.unwrap_or(d.learning_rate),
                seed: *seed,
            };
            let mut model = BoxTranslator::train(&train, &config)?;
            let h = model.header().training.clone();
            println!(
                "box translation: {} training pairs, {} steps, final loss {:.3e}",
                train.len(),
                h.steps,
                h.final_loss
            );
            if !test.is_empty() {
                let e = model.evaluate(&test)?;
                println!(
                    "held out ({} pairs): mean corner error {:.2} % of the box diagonal (p95 {:.2} %, untranslated \
                     {:.2} %), mean IoU {:.3}",
                    e.pairs,
                    100.0 * e.mean,
                    100.0 * e.p95,
                    100.0 * e.identity_mean,
                    e.mean_iou
                );
            }
            model.save(out)?;
            println!("→ {} (+ {})", out.display(), trihands_hands::box_translation::header_path(out).display());
            Ok(())
        }
        HandsCommand::TranslateBoxes { model, boxes, out } => {
            let model = BoxTranslator::load(model)?;
            let lines = read_box_lines(boxes)?;
            let inputs: Vec<_> = lines.iter().map(|l| (l.hand, l.bbox, l.image_size)).collect();
            let translated = model.translate_boxes(&inputs)?;
            let mut text = String::new();
            let mut pair_errors = Vec::new();
            for (line, b) in lines.into_iter().zip(&translated) {
                let mut obj = line.object;
                if let Some(to) = line.to {
                    pair_errors.push(trihands_hands::box_translation::relative_corner_error(b, &to));
                }
                obj.insert("source_box".into(), corners(&line.bbox));
                obj.insert("box".into(), corners(b));
                text.push_str(&serde_json::to_string(&Value::Object(obj))?);
                text.push('\n');
            }
            super::write_atomic(out, text.as_bytes())?;
            if !pair_errors.is_empty() {
                let mean = pair_errors.iter().sum::<f64>() / pair_errors.len() as f64;
                println!(
                    "{} pairs: mean corner error {:.2} % of the target box diagonal",
                    pair_errors.len(),
                    100.0 * mean
                );
            }
            println!("{} boxes → {}", translated.len(), out.display());
            Ok(())
        }
    }
}

fn corners(b: &BoundingBox) -> Value {
    serde_json::json!([b.x0, b.y0, b.x1, b.y1])
}

struct BoxLine {
    object: serde_json::Map<String, Value>,
    image_size: ImageSize,
    hand: Chirality,
    bbox: BoundingBox,
    to: Option<BoundingBox>,
}

fn read_box_lines(path: &Path) -> anyhow::Result<Vec<BoxLine>> {
    let file = std::fs::File::open(path).with_context(|| format!("opening {}", path.display()))?;
    let mut out = Vec::new();
    for (i, line) in std::io::BufReader::new(file).lines().enumerate() {
        let at = || format!("{}, line {}", path.display(), i + 1);
        let line = line.with_context(at)?;
        if line.trim().is_empty() {
            continue;
        }
        let Value::Object(object) = serde_json::from_str::<Value>(&line).with_context(at)? else {
            bail!("{}: not a JSON object", at());
        };
        let field = |name: &str| object.get(name).cloned().unwrap_or(Value::Null);
        let size: [u32; 2] =
            serde_json::from_value(field("image_size")).with_context(|| format!("{}: image_size", at()))?;
        anyhow::ensure!(size[0] > 0 && size[1] > 0, "{}: image_size {size:?} is empty", at());
        let hand: Chirality = serde_json::from_value(field("hand")).with_context(|| format!("{}: hand", at()))?;
        let corners = |name: &str| -> anyhow::Result<BoundingBox> {
            let c: [f64; 4] = serde_json::from_value(field(name)).with_context(|| format!("{}: {name}", at()))?;
            BoundingBox::new(c[0], c[1], c[2], c[3]).with_context(|| format!("{}: {name}", at()))
        };
        let (bbox, to) = if object.contains_key("box") {
            (corners("box")?, None)
        } else if object.contains_key("from") {
            (corners("from")?, if object.contains_key("to") { Some(corners("to")?) } else { None })
        } else {
            bail!("{}: no \"box\" (or \"from\") field", at());
        };
        out.push(BoxLine { object, image_size: ImageSize::new(size[0], size[1]), hand, bbox, to });
    }
    anyhow::ensure!(!out.is_empty(), "{}: no boxes", path.display());
    Ok(out)
}
