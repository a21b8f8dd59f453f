//! The true COCO-17 keypoints of every person of a `troupe synth` data set, in pixels, for
//! training and probing detectors outside Rust (`tools/train_hidden.py`).
//!
//! `cargo run --release -p troupe-synth --example truth_keypoints -- DATASET OUT.json`
//!
//! Writes one JSON object: scene name -> per person (in `scene.json`'s order, the instance
//! mask's value minus one) 17 rows `[x, y, depth_m]`, pixel (0, 0) the top-left corner of the
//! top-left pixel, the camera frame's depth. Keypoints behind or beside the camera are kept as
//! they project: the reader decides what is usable.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{bail, Context, Result};
use troupe_body::{BodyModel, COCO17_FROM_ANNY};
use troupe_synth::truth::{scene_dirs, SceneTruth};

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [dataset, out] = args.as_slice() else {
        bail!("usage: truth_keypoints DATASET OUT.json (DATASET: a folder made by `troupe synth`)");
    };
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let model_path = root.join("models/body/anny_notoes.safetensors");
    let model = BodyModel::load(&model_path)
        .with_context(|| format!("loading {}", model_path.display()))?;
    let scenes = scene_dirs(Path::new(dataset)).with_context(|| format!("reading {dataset}"))?;
    if scenes.is_empty() {
        bail!(
            "{dataset} holds no scene folder (one with a scene.json): make one with `troupe synth`"
        );
    }
    let mut all = BTreeMap::new();
    for dir in &scenes {
        let truth = SceneTruth::load(dir).with_context(|| format!("reading {}", dir.display()))?;
        let c = &truth.camera;
        let mut people = Vec::new();
        for person in &truth.people {
            let joints = model.keypoints(&person.params_camera)?;
            let rows: Vec<[f64; 3]> = COCO17_FROM_ANNY
                .iter()
                .map(|&j| {
                    let p = joints[j];
                    [
                        c.fx as f64 * p[0] / p[2] + c.cx as f64,
                        c.fy as f64 * p[1] / p[2] + c.cy as f64,
                        p[2],
                    ]
                })
                .collect();
            people.push(rows);
        }
        let name = dir
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        all.insert(name, people);
    }
    let tmp = format!("{out}.part");
    std::fs::write(&tmp, serde_json::to_vec(&all)?).with_context(|| format!("writing {tmp}"))?;
    std::fs::rename(&tmp, out).with_context(|| format!("writing {out}"))?;
    eprintln!("wrote the keypoints of {} scenes to {out}", all.len());
    Ok(())
}
