//! Speed of the contact estimator per pair, on the truth bodies of generated close scenes (touching
//! people: the most work for the 3D search) at 512 x 512, and on the same pairs moved 2 m apart.
//!
//! ```text
//! cargo run --release -p troupe-contact --example bench_contact -- [SCENES [REPEATS]]
//! ```
//! Run from the repository root. Prints ms per pair (mean and median) with the default config and
//! with `vertex_stride = 2`.

use std::path::Path;
use std::time::Instant;

use anyhow::Context as _;
use troupe_body::BodyModel;
use troupe_contact::{ContactConfig, ContactEstimator, PersonInput};
use troupe_synth::scene::{Category, Generator, SynthOptions};
use troupe_synth::truth::SceneTruth;

struct Pair {
    positions: [Vec<[f32; 3]>; 2],
    masks: [Vec<u8>; 2],
}

fn l8(path: &Path) -> anyhow::Result<Vec<u8>> {
    Ok(image::open(path)
        .with_context(|| format!("{}", path.display()))?
        .to_luma8()
        .into_raw())
}

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let scenes: u64 = args.next().map(|s| s.parse()).transpose()?.unwrap_or(10);
    let repeats: usize = args.next().map(|s| s.parse()).transpose()?.unwrap_or(5);
    let root = std::env::current_dir()?;
    let model_path = root.join("models/body/anny_notoes.safetensors");
    let generator = Generator::load(&model_path, &root.join("assets/makehuman"))?;
    let model = BodyModel::load(&model_path)?;
    let labels: Vec<u16> = model.vertex_regions().iter().map(|&r| r as u16).collect();
    let dir = tempfile::tempdir()?;
    let mut pairs = Vec::new();
    for index in 0..scenes {
        let scene = generator.generate(Category::Close, 5, index, &SynthOptions::default())?;
        let out = dir.path().join(format!("close_{index:05}"));
        troupe_synth::output::write_scene(&generator, &scene, &out, 5, index)?;
        let truth = SceneTruth::load(&out)?;
        let parts = l8(&out.join("parts.png"))?;
        let inst = l8(&out.join("instance.png"))?;
        let body = |k: usize| -> anyhow::Result<Vec<[f32; 3]>> {
            let posed = model.pose(&truth.people[k].params_camera)?;
            Ok(posed.vertices.iter().map(|v| v.map(|x| x as f32)).collect())
        };
        let mask = |k: usize| -> Vec<u8> {
            parts
                .iter()
                .zip(&inst)
                .map(|(&r, &i)| if i as usize == k + 1 { r } else { 0 })
                .collect()
        };
        pairs.push(Pair {
            positions: [body(0)?, body(1)?],
            masks: [mask(0), mask(1)],
        });
    }
    let size = (512, 512);
    for (label, config) in [
        ("default", ContactConfig::default()),
        (
            "vertex_stride 2",
            ContactConfig {
                vertex_stride: 2,
                ..ContactConfig::default()
            },
        ),
    ] {
        let est = ContactEstimator::new(config)?;
        for (case, shift) in [("touching", 0.0f32), ("2 m apart", 2.0)] {
            let mut times = Vec::new();
            let mut touching = 0;
            for p in &pairs {
                let moved: Vec<[f32; 3]> = p.positions[1]
                    .iter()
                    .map(|v| [v[0] + shift, v[1], v[2]])
                    .collect();
                let people = [
                    PersonInput {
                        person_id: 0,
                        positions: &p.positions[0],
                        triangles: model.faces(),
                        vertex_regions: &labels,
                        part_mask: Some(&p.masks[0]),
                    },
                    PersonInput {
                        person_id: 1,
                        positions: &moved,
                        triangles: model.faces(),
                        vertex_regions: &labels,
                        part_mask: Some(&p.masks[1]),
                    },
                ];
                for _ in 0..repeats {
                    let t = Instant::now();
                    let r = est.estimate_all(&people, size)?;
                    times.push(t.elapsed().as_secs_f64() * 1e3);
                    touching += (r[0].probability >= 0.5) as usize;
                }
            }
            times.sort_by(f64::total_cmp);
            let mean = times.iter().sum::<f64>() / times.len() as f64;
            println!(
                "{label:>16} | {case:>9} | {} pairs x {repeats}: mean {mean:.2} ms, median {:.2} ms, max {:.2} ms per pair ({} of {} estimated touching)",
                pairs.len(),
                times[times.len() / 2],
                times[times.len() - 1],
                touching,
                times.len()
            );
        }
    }
    Ok(())
}
