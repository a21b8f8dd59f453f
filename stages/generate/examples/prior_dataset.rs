//! Training data of the displacement prior (`tools/train_generate.py --make-data` runs this):
//! for every person of every `troupe synth` scene folder under DATASET, the network's input
//! (`troupe_generate::prior::person_input`, the function the stage calls) and the target
//! (`true_displacement`: the clothed truth's distance along each body vertex normal).
//!
//! ```sh
//! cargo run --release -p troupe-generate --example prior_dataset -- DATASET OUT [--jitter M] [--seed S]
//! ```
//! Writes `OUT/inputs.npy` (people x channels x 128 x 128, uint8), `OUT/targets.npy` (people x
//! body vertices, float32, metres) and `OUT/index.json` (scene folder, person, loose, category per
//! row). The inputs are made from the true bodies and the true (clothed) instance masks; with
//! `--jitter M` (metres, 0.03 by default) the person of every other scene is moved by a random
//! offset (normal, that standard deviation per axis) before the bodies are rendered, as the
//! pipeline's refined bodies are off by a few centimetres from the person the mask shows.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use rayon::prelude::*;
use troupe_generate::prior::{person_input, true_displacement, INPUT_CHANNELS, INPUT_SIZE};
use troupe_generate::Image;
use troupe_geometry::TriMesh;
use troupe_synth::truth::SceneTruth;

/// Largest target, metres (the stage's `max_displacement_m`).
const MAX_DISPLACEMENT_M: f32 = 0.2;

struct Row {
    scene: String,
    person: usize,
    loose: bool,
    category: String,
    input: Vec<u8>,
    target: Vec<f32>,
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() < 2 {
        bail!("usage: prior_dataset DATASET OUT [--jitter METRES (0.03)] [--seed S (0)]");
    }
    let (dataset, out) = (PathBuf::from(&args[0]), PathBuf::from(&args[1]));
    let mut jitter = 0.03f32;
    let mut seed = 0u64;
    let mut rest = args[2..].iter();
    while let Some(a) = rest.next() {
        let v = rest.next().with_context(|| format!("{a} needs a value"))?;
        match a.as_str() {
            "--jitter" => jitter = v.parse().context("--jitter")?,
            "--seed" => seed = v.parse().context("--seed")?,
            _ => bail!("unknown option {a}"),
        }
    }
    let scenes = troupe_synth::truth::scene_dirs(&dataset)
        .with_context(|| format!("cannot read {}", dataset.display()))?;
    if scenes.is_empty() {
        bail!(
            "{} holds no scene folder (make one with `troupe synth`)",
            dataset.display()
        );
    }
    let start = std::time::Instant::now();
    let rows: Vec<Vec<Row>> = scenes
        .par_iter()
        .enumerate()
        .map(|(s, dir)| scene_rows(dir, jitter, seed.wrapping_mul(1_000_003) + s as u64))
        .collect::<Result<_>>()?;
    let rows: Vec<Row> = rows.into_iter().flatten().collect();
    let vertices = rows.first().map_or(0, |r| r.target.len());
    std::fs::create_dir_all(&out)?;
    let n = INPUT_SIZE;
    write_npy(
        &out.join("inputs.npy"),
        "|u1",
        &[rows.len(), INPUT_CHANNELS, n, n],
        rows.iter().map(|r| r.input.as_slice()),
    )?;
    let targets: Vec<Vec<u8>> = rows
        .iter()
        .map(|r| r.target.iter().flat_map(|x| x.to_le_bytes()).collect())
        .collect();
    write_npy(
        &out.join("targets.npy"),
        "<f4",
        &[rows.len(), vertices],
        targets.iter().map(Vec::as_slice),
    )?;
    let index: Vec<serde_json::Value> = rows
        .iter()
        .map(|r| {
            serde_json::json!({"scene": r.scene, "person": r.person, "loose": r.loose, "category": r.category})
        })
        .collect();
    std::fs::write(
        out.join("index.json"),
        serde_json::to_string_pretty(&index)?,
    )?;
    println!(
        "{} people from {} scenes in {:.1} s -> {}",
        rows.len(),
        scenes.len(),
        start.elapsed().as_secs_f64(),
        out.display()
    );
    Ok(())
}

fn scene_rows(dir: &Path, jitter: f32, seed: u64) -> Result<Vec<Row>> {
    let truth = SceneTruth::load(dir)?;
    let camera = truth.camera;
    let rgb = image::open(dir.join("rgb.png"))
        .with_context(|| format!("{}/rgb.png", dir.display()))?
        .to_rgb8();
    let instance = image::open(dir.join("instance.png"))
        .with_context(|| format!("{}/instance.png", dir.display()))?
        .to_luma8();
    let people = truth.people.len();
    let masks: Vec<Vec<u8>> = (0..people)
        .map(|k| {
            instance
                .as_raw()
                .iter()
                .map(|&v| u8::from(v as usize == k + 1) * 255)
                .collect()
        })
        .collect();
    let mask_refs: Vec<Option<&[u8]>> = masks
        .iter()
        .map(|m| Some(m.as_slice()).filter(|m| m.iter().any(|&v| v != 0)))
        .collect();
    let mut bodies: Vec<TriMesh> = Vec::with_capacity(people);
    let mut targets = Vec::with_capacity(people);
    for k in 0..people {
        let body = truth.body_mesh_camera(k, None)?;
        let clothed = truth.clothed_mesh_camera(k)?;
        targets.push(true_displacement(&body, &clothed, MAX_DISPLACEMENT_M)?);
        bodies.push(body);
    }
    let image = Image {
        width: rgb.width(),
        height: rgb.height(),
        rgb: rgb.as_raw(),
    };
    let mut rng = seed ^ 0x9e37_79b9_7f4a_7c15;
    let mut rows = Vec::new();
    for (k, target) in targets.into_iter().enumerate() {
        // every other scene's people are moved a little, as refined bodies are
        let mut shown = bodies.clone();
        if seed % 2 == 1 && jitter > 0.0 {
            let offset = [0, 1, 2].map(|_| jitter * gaussian(&mut rng));
            shown[k] = shown[k].translated(offset);
        }
        let Some(input) = person_input(&camera, Some(image), &mask_refs, &shown, k)? else {
            continue;
        };
        rows.push(Row {
            scene: dir
                .file_name()
                .map_or_else(String::new, |n| n.to_string_lossy().into_owned()),
            person: k,
            loose: truth.people[k].loose,
            category: truth.category.clone(),
            input,
            target,
        });
    }
    Ok(rows)
}

/// A standard normal draw (Box-Muller over a splitmix64 stream).
fn gaussian(state: &mut u64) -> f32 {
    let mut next = || {
        *state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = *state;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    };
    let (u, v) = (next().max(1e-12), next());
    ((-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()) as f32
}

/// A NumPy `.npy` file (format 1.0) from row-major rows.
fn write_npy<'a>(
    path: &Path,
    dtype: &str,
    shape: &[usize],
    rows: impl Iterator<Item = &'a [u8]>,
) -> Result<()> {
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let mut header = format!(
        "{{'descr': '{dtype}', 'fortran_order': False, 'shape': ({},), }}",
        dims.join(", ")
    );
    // magic (6) + version (2) + length (2) + header + '\n', padded to a multiple of 64
    let total = 10 + header.len() + 1;
    header.push_str(&" ".repeat(total.div_ceil(64) * 64 - total));
    header.push('\n');
    let tmp = path.with_extension("npy.tmp");
    let mut f = std::io::BufWriter::new(std::fs::File::create(&tmp)?);
    f.write_all(b"\x93NUMPY\x01\x00")?;
    f.write_all(&(header.len() as u16).to_le_bytes())?;
    f.write_all(header.as_bytes())?;
    for r in rows {
        f.write_all(r)?;
    }
    f.into_inner()?.sync_all()?;
    std::fs::rename(&tmp, path)?;
    Ok(())
}
