//! Speed of the contact estimator per pair, on the truth bodies of generated close scenes (touching
//! people: the most work for the 3D search) at 512 x 512, and on the same pairs moved 2 m apart.
//!
//! ```text
//! cargo run --release -p troupe-contact --example bench_contact -- [SCENES [REPEATS]]
//! ```
//! Run from the repository root. Prints ms per pair (mean and median) with the default config and
//! with `vertex_stride = 2`, and of the learned estimator (`models/contact/contact_net.onnx`, 1 and
//! 2 ONNX Runtime threads) on the same images and part masks, one pair per call and the three pairs
//! of three people in one batch. The network's time does not depend on what the window shows, so
//! its keypoints are left unseen (score 0) there.

use std::path::Path;
use std::time::Instant;

use anyhow::Context as _;
use troupe_body::BodyModel;
use troupe_contact::learned::{LearnedEstimator, PersonView};
use troupe_contact::{ContactConfig, ContactEstimator, PersonInput};
use troupe_synth::scene::{Category, Generator, SynthOptions};
use troupe_synth::truth::SceneTruth;

struct Pair {
    positions: [Vec<[f32; 3]>; 2],
    masks: [Vec<u8>; 2],
    rgb: Vec<u8>,
}

/// The box of the non-zero pixels of a `width`-wide mask.
fn bbox_of(mask: &[u8], width: usize) -> [f32; 4] {
    let mut b = [f32::MAX, f32::MAX, f32::MIN, f32::MIN];
    for (i, _) in mask.iter().enumerate().filter(|(_, &v)| v > 0) {
        let (x, y) = ((i % width) as f32, (i / width) as f32);
        b = [
            b[0].min(x),
            b[1].min(y),
            b[2].max(x + 1.0),
            b[3].max(y + 1.0),
        ];
    }
    b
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
        let rgb = image::open(out.join("rgb.png"))
            .with_context(|| format!("{}", out.display()))?
            .to_rgb8()
            .into_raw();
        pairs.push(Pair {
            positions: [body(0)?, body(1)?],
            masks: [mask(0), mask(1)],
            rgb,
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
    let model = root.join("models/contact/contact_net.onnx");
    let unseen = [[0.0f32; 3]; 17];
    for threads in [1, 2] {
        let mut net = LearnedEstimator::load(&model, threads)?;
        for (case, people) in [("1 pair", 2usize), ("3 people", 3)] {
            let mut times = Vec::new();
            for (k, p) in pairs.iter().enumerate() {
                // three people: this pair and the first person of the next pair's image
                let other = &pairs[(k + 1) % pairs.len()].masks[0];
                let masks = [&p.masks[0], &p.masks[1], other];
                let views: Vec<(u32, PersonView)> = masks[..people]
                    .iter()
                    .enumerate()
                    .map(|(i, m)| {
                        (
                            i as u32,
                            PersonView {
                                bbox: bbox_of(m, size.0),
                                part_mask: m,
                                keypoints: &unseen,
                            },
                        )
                    })
                    .collect();
                for _ in 0..repeats {
                    let t = Instant::now();
                    let r = net.estimate_all(&p.rgb, size.0, size.1, &views)?;
                    times.push(t.elapsed().as_secs_f64() * 1e3 / r.len() as f64);
                }
            }
            times.sort_by(f64::total_cmp);
            let mean = times.iter().sum::<f64>() / times.len() as f64;
            println!(
                "{:>16} | {case:>9} | {} images x {repeats}: mean {mean:.2} ms, median {:.2} ms, max {:.2} ms per pair",
                format!("learned, {threads} thr"),
                pairs.len(),
                times[times.len() / 2],
                times[times.len() - 1],
            );
        }
    }
    Ok(())
}
