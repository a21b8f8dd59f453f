//! Scores the contact estimator on synthetic scenes (`troupe synth` folders) against their ground truth
//! (`scene.json` `contacts`), with the truth bodies or the real pre-processing's initial bodies.
//!
//! ```text
//! cargo run --release -p troupe-contact --example evaluate -- DIR... [--bodies truth|preprocess] [--exact]
//!     [--set key=value]... [--sweep [--sweep-dd LIST] [--sweep-d50 LIST] [--sweep-bonus LIST]
//!     [--sweep-tol LIST] [--sweep-min-adjacent LIST]] [--write-pairs OUT]
//! ```
//! `--write-pairs OUT` (with `--bodies preprocess`): writes the learned estimator's training pairs
//! instead of scoring (`PairWriter`; read by `tools/train_contact.py`).
//! `--bodies truth`: the bodies posed from `scene.json` (camera frame) with the part masks of
//! `parts.png`/`instance.png` (the upper bound of a geometric estimator); `--bodies preprocess`: the
//! bodies and part masks of `troupe_preprocess` run on `rgb.png` with the scene's camera, detections
//! matched to the truth people by mask IoU (>= 0.2, greedy), then what is left by the share of the
//! detection's mask on the truth person (>= 0.3). `--exact` starts from `ContactConfig::exact_bodies()`
//! instead of the defaults (tuned for the pre-processing's bodies); `--set` overrides `ContactConfig` keys (JSON values);
//! `--sweep` scores a grid of `contact_distance_m`, 2D bonus and `depth_discount` instead (for tuning).
//! Run from the repository root.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context as _};
use troupe_body::{BodyModel, BodyParams};
use troupe_contact::{ContactConfig, ContactEstimator, PairContact, PersonInput};
use troupe_geometry::metrics::{
    binary_scores, contact_segmentation_scores, contact_signature_scores, BinaryScores,
};
use troupe_preprocess::{PreprocessConfig, Preprocessor};
use troupe_schemas::{PinholeCamera, REGION_COUNT};

struct Person {
    id: u32,
    positions: Vec<[f32; 3]>,
    part_mask: Vec<u8>,
    /// The detection's box and MoveNet keypoints (preprocess bodies only: the learned estimator's
    /// training pairs).
    detection: Option<([f32; 4], [[f32; 3]; 17])>,
}

struct Scene {
    name: String,
    category: String,
    people: usize,
    width: usize,
    height: usize,
    /// Truth per pair (a < b): region pairs in contact.
    truth: TruthPairs,
    /// Estimator inputs (person id = truth index); people the detector missed are absent.
    inputs: Vec<Person>,
}

fn load_l8(path: &Path) -> anyhow::Result<(Vec<u8>, usize, usize)> {
    let img = image::open(path)
        .with_context(|| format!("{}", path.display()))?
        .to_luma8();
    let (w, h) = (img.width() as usize, img.height() as usize);
    Ok((img.into_raw(), w, h))
}

fn camera_of(s: &serde_json::Value) -> anyhow::Result<(PinholeCamera, [[f64; 4]; 4])> {
    let c = &s["camera"];
    let f = |k: &str| c[k].as_f64().with_context(|| format!("camera.{k}"));
    let cam = PinholeCamera {
        fx: f("fx")? as f32,
        fy: f("fy")? as f32,
        cx: f("cx")? as f32,
        cy: f("cy")? as f32,
        width: f("width")? as u32,
        height: f("height")? as u32,
    };
    let m: Vec<Vec<f64>> = serde_json::from_value(c["camera_from_world"].clone())?;
    let mut out = [[0.0; 4]; 4];
    for r in 0..4 {
        for k in 0..4 {
            out[r][k] = m[r][k];
        }
    }
    Ok((cam, out))
}

/// Truth region pairs per pair of people (a < b).
type TruthPairs = BTreeMap<(u32, u32), Vec<[usize; 2]>>;

fn truth_pairs(s: &serde_json::Value, n: usize) -> anyhow::Result<TruthPairs> {
    let mut truth = BTreeMap::new();
    for a in 0..n as u32 {
        for b in a + 1..n as u32 {
            truth.insert((a, b), Vec::new());
        }
    }
    for c in s["contacts"].as_array().context("contacts")? {
        let ppl: Vec<u32> = serde_json::from_value(c["people"].clone())?;
        let regions: Vec<[usize; 2]> = serde_json::from_value(c["regions"].clone())?;
        let (a, b) = (ppl[0], ppl[1]);
        let entry = if a < b {
            regions
        } else {
            regions.iter().map(|r| [r[1], r[0]]).collect()
        };
        truth.insert((a.min(b), a.max(b)), entry);
    }
    Ok(truth)
}

fn truth_people(
    s: &serde_json::Value,
    model: &BodyModel,
    dir: &Path,
    cam_from_world: &[[f64; 4]; 4],
) -> anyhow::Result<Vec<Person>> {
    let (parts, w, h) = load_l8(&dir.join("parts.png"))?;
    let (inst, _, _) = load_l8(&dir.join("instance.png"))?;
    let mut out = Vec::new();
    for (k, p) in s["people"].as_array().context("people")?.iter().enumerate() {
        let q = &p["params"];
        let params = BodyParams {
            shape: serde_json::from_value(q["shape"].clone())?,
            global_rotation: serde_json::from_value(q["global_rotation"].clone())?,
            body_pose: serde_json::from_value(q["body_pose"].clone())?,
            translation: serde_json::from_value(q["translation"].clone())?,
        };
        let posed = model.pose(&params)?;
        let m = cam_from_world;
        let positions = posed
            .vertices
            .iter()
            .map(|v| {
                let t = |r: usize| m[r][0] * v[0] + m[r][1] * v[1] + m[r][2] * v[2] + m[r][3];
                [t(0) as f32, t(1) as f32, t(2) as f32]
            })
            .collect();
        let part_mask = (0..w * h)
            .map(|i| {
                if inst[i] as usize == k + 1 {
                    parts[i]
                } else {
                    0
                }
            })
            .collect();
        out.push(Person {
            id: k as u32,
            positions,
            part_mask,
            detection: None,
        });
    }
    Ok(out)
}

fn preprocess_people(
    pre: &mut Preprocessor,
    dir: &Path,
    camera: PinholeCamera,
    n: usize,
) -> anyhow::Result<Vec<Person>> {
    let img = image::open(dir.join("rgb.png"))?.to_rgb8();
    let (w, h) = (img.width() as usize, img.height() as usize);
    let result = pre.process(img.as_raw(), w, h, camera)?;
    let (inst, _, _) = load_l8(&dir.join("instance.png"))?;
    // mask IoU between every detection and every truth person; greedy matching
    let mut cand = Vec::new();
    for (d, p) in result.persons.iter().enumerate() {
        for k in 0..n {
            let (mut i, mut u) = (0usize, 0usize);
            for (j, &m) in p.mask.iter().enumerate() {
                let a = m > 0;
                let b = inst[j] as usize == k + 1;
                i += (a && b) as usize;
                u += (a || b) as usize;
            }
            let iou = if u > 0 { i as f64 / u as f64 } else { 0.0 };
            if iou >= 0.2 {
                cand.push((iou, d, k));
            }
        }
    }
    if std::env::var_os("CONTACT_DIAGNOSE").is_some() {
        eprintln!(
            "diagnose {}: {} detections for {n} people; mask IoUs >= 0.2: {:?}",
            dir.display(),
            result.persons.len(),
            cand.iter()
                .map(|c| (c.1, c.2, (c.0 * 100.0).round() / 100.0))
                .collect::<Vec<_>>()
        );
    }
    cand.sort_by(|x, y| y.0.total_cmp(&x.0));
    let (mut used_d, mut used_k) = (vec![false; result.persons.len()], vec![false; n]);
    // second pass for what is left (an occluded person's mask often covers little of its truth
    // silhouette): the share of the detection's mask on the truth person, at least 0.3
    let mut second = Vec::new();
    for (d, p) in result.persons.iter().enumerate() {
        let total = p.mask.iter().filter(|&&m| m > 0).count().max(1);
        for k in 0..n {
            let on = p
                .mask
                .iter()
                .zip(&inst)
                .filter(|(&m, &i)| m > 0 && i as usize == k + 1)
                .count();
            let share = on as f64 / total as f64;
            if share >= 0.3 {
                second.push((share, d, k));
            }
        }
    }
    second.sort_by(|x, y| y.0.total_cmp(&x.0));
    let mut out = Vec::new();
    for (_, d, k) in cand.into_iter().chain(second) {
        if used_d[d] || used_k[k] {
            continue;
        }
        used_d[d] = true;
        used_k[k] = true;
        let p = &result.persons[d];
        let b = &p.bbox;
        out.push(Person {
            id: k as u32,
            positions: p.mesh_vertices.clone(),
            part_mask: p.part_mask.clone(),
            detection: Some(([b.x0, b.y0, b.x1, b.y1], p.keypoints_2d)),
        });
    }
    Ok(out)
}

/// Training pairs of the learned contact estimator, as the stage will build them
/// ([`troupe_contact::learned::pair_input`]): `pairs.bin` holds fixed-size records (layout in
/// `layout.json`), `pairs.jsonl` one line per record (scene, category, truth people, contact).
struct PairWriter {
    dir: PathBuf,
    bin: std::io::BufWriter<std::fs::File>,
    index: std::io::BufWriter<std::fs::File>,
    count: usize,
    touching: usize,
}

impl PairWriter {
    fn create(dir: &Path) -> anyhow::Result<Self> {
        std::fs::create_dir_all(dir).with_context(|| format!("create {}", dir.display()))?;
        let open = |name: &str| -> anyhow::Result<std::io::BufWriter<std::fs::File>> {
            let path = dir.join(format!("{name}.tmp"));
            Ok(std::io::BufWriter::new(
                std::fs::File::create(&path)
                    .with_context(|| format!("create {}", path.display()))?,
            ))
        };
        Ok(Self {
            dir: dir.to_path_buf(),
            bin: open("pairs.bin")?,
            index: open("pairs.jsonl")?,
            count: 0,
            touching: 0,
        })
    }

    /// Every pair of detected people matched to two truth people, in both orders' first (a < b).
    fn write_scene(
        &mut self,
        dir: &Path,
        category: &str,
        people: &[Person],
        truth: &TruthPairs,
    ) -> anyhow::Result<()> {
        use std::io::Write as _;
        use troupe_contact::learned::{pair_input, PersonView};
        let img = image::open(dir.join("rgb.png"))?.to_rgb8();
        let (w, h) = (img.width() as usize, img.height() as usize);
        let mut sorted: Vec<&Person> = people.iter().collect();
        sorted.sort_by_key(|p| p.id);
        for (i, a) in sorted.iter().enumerate() {
            for b in &sorted[i + 1..] {
                let (Some((box_a, kp_a)), Some((box_b, kp_b))) = (&a.detection, &b.detection)
                else {
                    continue;
                };
                let view_a = PersonView {
                    bbox: *box_a,
                    part_mask: &a.part_mask,
                    keypoints: kp_a,
                };
                let view_b = PersonView {
                    bbox: *box_b,
                    part_mask: &b.part_mask,
                    keypoints: kp_b,
                };
                let input = pair_input(img.as_raw(), w, h, &view_a, &view_b);
                let regions = truth.get(&(a.id, b.id)).cloned().unwrap_or_default();
                let mut seg = vec![0u8; 2 * REGION_COUNT];
                let mut sig = vec![0u8; REGION_COUNT * REGION_COUNT];
                for [ra, rb] in &regions {
                    seg[*ra] = 1;
                    seg[REGION_COUNT + rb] = 1;
                    sig[ra * REGION_COUNT + rb] = 1;
                }
                let touching = !regions.is_empty();
                self.bin.write_all(&input.rgb)?;
                self.bin.write_all(&input.parts)?;
                for v in input.keypoints.iter().flatten().flatten() {
                    self.bin.write_all(&v.to_le_bytes())?;
                }
                self.bin.write_all(&[touching as u8])?;
                self.bin.write_all(&seg)?;
                self.bin.write_all(&sig)?;
                writeln!(
                    self.index,
                    "{}",
                    serde_json::json!({
                        "scene": dir.file_name().map(|f| f.to_string_lossy().into_owned()),
                        "category": category,
                        "people": [a.id, b.id],
                        "contact": touching,
                    })
                )?;
                self.count += 1;
                self.touching += touching as usize;
            }
        }
        Ok(())
    }

    fn finish(mut self, seconds: f64) -> anyhow::Result<()> {
        use std::io::Write as _;
        use troupe_contact::learned::INPUT_SIZE;
        self.bin.flush()?;
        self.index.flush()?;
        let s = INPUT_SIZE;
        let layout = serde_json::json!({
            "format": "troupe-contact-pairs",
            "version": 1,
            "count": self.count,
            "input_size": s,
            "regions": REGION_COUNT,
            "fields": [
                ["rgb", "u8", [s, s, 3]],
                ["parts", "u8", [2, s, s]],
                ["keypoints", "f32", [2, 17, 3]],
                ["contact", "u8", [1]],
                ["segmentation", "u8", [2, REGION_COUNT]],
                ["signature", "u8", [REGION_COUNT, REGION_COUNT]],
            ],
        });
        std::fs::write(
            self.dir.join("layout.json"),
            serde_json::to_string_pretty(&layout)?,
        )?;
        for name in ["pairs.bin", "pairs.jsonl"] {
            std::fs::rename(self.dir.join(format!("{name}.tmp")), self.dir.join(name))?;
        }
        eprintln!(
            "wrote {} pairs ({} touching) to {} in {seconds:.1} s",
            self.count,
            self.touching,
            self.dir.display()
        );
        Ok(())
    }
}

#[derive(Default, Clone, Copy)]
struct Sum {
    n: usize,
    iou: f64,
    p: f64,
    r: f64,
    f1: f64,
}

impl Sum {
    fn add(&mut self, s: BinaryScores) {
        self.n += 1;
        self.iou += s.iou;
        self.p += s.precision;
        self.r += s.recall;
        self.f1 += s.f1;
    }
    fn mean(&self) -> [f64; 4] {
        let n = self.n.max(1) as f64;
        [self.iou / n, self.p / n, self.r / n, self.f1 / n]
    }
}

#[derive(Default, Clone)]
struct Scores {
    signature: Sum,
    segmentation: Sum,
    /// The same over pairs in contact whose two people were both detected.
    signature_detected: Sum,
    segmentation_detected: Sum,
    pairs: usize,
    pair_correct: usize,
    pair_pred: Vec<bool>,
    pair_truth: Vec<bool>,
    missing_people: usize,
}

fn score(
    scenes: &[Scene],
    model: &BodyModel,
    config: &ContactConfig,
) -> anyhow::Result<(BTreeMap<String, Scores>, f64, usize)> {
    let est = ContactEstimator::new(config.clone())?;
    let labels: Vec<u16> = model.vertex_regions().iter().map(|&r| r as u16).collect();
    let mut by_cat: BTreeMap<String, Scores> = BTreeMap::new();
    let mut ms = 0.0;
    let mut computed = 0;
    for s in scenes {
        let inputs: Vec<PersonInput> = s
            .inputs
            .iter()
            .map(|p| PersonInput {
                person_id: p.id,
                positions: &p.positions,
                triangles: model.faces(),
                vertex_regions: &labels,
                part_mask: Some(&p.part_mask),
            })
            .collect();
        let t = Instant::now();
        let pred = est.estimate_all(&inputs, (s.width, s.height))?;
        ms += t.elapsed().as_secs_f64() * 1e3;
        computed += pred.len();
        let sc = by_cat.entry(s.category.clone()).or_default();
        sc.missing_people += s.people - s.inputs.len();
        for (&(a, b), regions) in &s.truth {
            let p = pred
                .iter()
                .find(|p| p.person_a == a && p.person_b == b)
                .cloned()
                .unwrap_or_else(|| PairContact::none(a, b));
            let th = config.threshold;
            let truth_touch = !regions.is_empty();
            let pred_touch = p.probability >= th;
            sc.pairs += 1;
            sc.pair_correct += (truth_touch == pred_touch) as usize;
            sc.pair_pred.push(pred_touch);
            sc.pair_truth.push(truth_touch);
            if !truth_touch {
                continue;
            }
            if std::env::var_os("CONTACT_DIAGNOSE").is_some() {
                let closest = p.distance.iter().copied().fold(f32::INFINITY, f32::min);
                let on_truth = regions
                    .iter()
                    .map(|r| p.distance[r[0] * REGION_COUNT + r[1]])
                    .fold(f32::INFINITY, f32::min);
                let adj_truth: u32 = regions
                    .iter()
                    .map(|r| p.adjacency[r[0] * REGION_COUNT + r[1]])
                    .sum();
                let adj_pairs = p.adjacency.iter().filter(|&&x| x > 0).count();
                eprintln!(
                    "diagnose {} pair {a}-{b}: detected {}, closest {closest:.3} m, closest truth pair {on_truth:.3} m, adjacency on truth pairs {adj_truth} px, region pairs adjacent {adj_pairs}, truth pairs {}",
                    s.name,
                    s.inputs.iter().any(|q| q.id == a) && s.inputs.iter().any(|q| q.id == b),
                    regions.len()
                );
            }
            let mut gs = vec![false; REGION_COUNT * REGION_COUNT];
            let (mut ga, mut gb) = (vec![false; REGION_COUNT], vec![false; REGION_COUNT]);
            for r in regions {
                gs[r[0] * REGION_COUNT + r[1]] = true;
                ga[r[0]] = true;
                gb[r[1]] = true;
            }
            let ps: Vec<bool> = p.signature.iter().map(|&x| x >= th).collect();
            let sig = contact_signature_scores(&ps, &gs)?;
            sc.signature.add(sig);
            let pa: Vec<bool> = p.segmentation_a.iter().map(|&x| x >= th).collect();
            let pb: Vec<bool> = p.segmentation_b.iter().map(|&x| x >= th).collect();
            let (sa, sb) = (
                contact_segmentation_scores(&pa, &ga)?,
                contact_segmentation_scores(&pb, &gb)?,
            );
            sc.segmentation.add(sa);
            sc.segmentation.add(sb);
            let detected = |k: u32| s.inputs.iter().any(|q| q.id == k);
            if detected(a) && detected(b) {
                sc.signature_detected.add(sig);
                sc.segmentation_detected.add(sa);
                sc.segmentation_detected.add(sb);
            }
        }
    }
    Ok((by_cat, ms, computed))
}

fn print_scores(label: &str, by_cat: &BTreeMap<String, Scores>) -> anyhow::Result<()> {
    println!("{label}");
    println!(
        "| category | pairs (in contact) | missed people | signature IoU / P / R / F1 | segmentation IoU / P / R / F1 | pair accuracy | pair P / R | in-contact pairs detected: n, signature IoU, segmentation IoU |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    let mut all = Scores::default();
    let mut rows: Vec<(String, Scores)> =
        by_cat.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
    for (_, v) in &rows {
        let add = |a: &mut Sum, b: &Sum| {
            a.n += b.n;
            a.iou += b.iou;
            a.p += b.p;
            a.r += b.r;
            a.f1 += b.f1;
        };
        add(&mut all.signature, &v.signature);
        add(&mut all.segmentation, &v.segmentation);
        add(&mut all.signature_detected, &v.signature_detected);
        add(&mut all.segmentation_detected, &v.segmentation_detected);
        all.pairs += v.pairs;
        all.pair_correct += v.pair_correct;
        all.missing_people += v.missing_people;
        all.pair_pred.extend(&v.pair_pred);
        all.pair_truth.extend(&v.pair_truth);
    }
    rows.push(("all".into(), all));
    for (k, v) in rows {
        let s = v.signature.mean();
        let g = v.segmentation.mean();
        let pair = binary_scores(&v.pair_pred, &v.pair_truth)?;
        println!(
            "| {k} | {} ({}) | {} | {:.3} / {:.3} / {:.3} / {:.3} | {:.3} / {:.3} / {:.3} / {:.3} | {:.3} | {:.3} / {:.3} | {}, {:.3}, {:.3} |",
            v.pairs,
            v.signature.n,
            v.missing_people,
            s[0], s[1], s[2], s[3], g[0], g[1], g[2], g[3],
            v.pair_correct as f64 / v.pairs.max(1) as f64,
            pair.precision,
            pair.recall,
            v.signature_detected.n,
            v.signature_detected.mean()[0],
            v.segmentation_detected.mean()[0]
        );
    }
    Ok(())
}

fn main() -> anyhow::Result<()> {
    let mut dirs = Vec::new();
    let mut bodies = "truth".to_string();
    let mut sets: Vec<(String, String)> = Vec::new();
    let mut sweep = false;
    let mut exact = false;
    let mut grid_dd = vec![1.0f32, 2.0, 4.0, 8.0];
    let mut grid_d50 = vec![0.01f32, 0.015, 0.02, 0.04, 0.08, 0.16];
    let mut grid_bonus = vec![0.0f32, 0.01, 0.04, 0.08, 0.16, 0.3];
    let mut grid_tol = vec![0.0f32];
    let mut grid_adj = vec![0.0f32];
    let mut write_pairs: Option<PathBuf> = None;
    let list = |s: Option<String>| -> anyhow::Result<Vec<f32>> {
        let s = s.context("a comma-separated list of numbers")?;
        s.split(',')
            .map(|x| {
                x.trim()
                    .parse::<f32>()
                    .with_context(|| format!("{x}: not a number"))
            })
            .collect()
    };
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--bodies" => bodies = args.next().context("--bodies truth|preprocess")?,
            "--set" => {
                let kv = args.next().context("--set key=value")?;
                let (k, v) = kv.split_once('=').context("--set key=value")?;
                sets.push((k.into(), v.into()));
            }
            "--sweep" => sweep = true,
            "--exact" => exact = true,
            "--sweep-dd" => grid_dd = list(args.next())?,
            "--sweep-d50" => grid_d50 = list(args.next())?,
            "--sweep-bonus" => grid_bonus = list(args.next())?,
            "--sweep-tol" => grid_tol = list(args.next())?,
            "--sweep-min-adjacent" => grid_adj = list(args.next())?,
            "--write-pairs" => write_pairs = Some(args.next().context("--write-pairs OUT")?.into()),
            _ => dirs.push(PathBuf::from(a)),
        }
    }
    if dirs.is_empty() {
        bail!("usage: evaluate DIR... [--bodies truth|preprocess] [--set key=value]... [--sweep]");
    }
    let mut config = serde_json::to_value(if exact {
        ContactConfig::exact_bodies()
    } else {
        ContactConfig::default()
    })?;
    for (k, v) in &sets {
        config[k] = serde_json::from_str(v).with_context(|| format!("--set {k}={v}: not JSON"))?;
    }
    let config: ContactConfig = serde_json::from_value(config)?;
    let root = std::env::current_dir()?;
    let model = BodyModel::load(root.join("models/body/anny_notoes.safetensors"))?;
    if write_pairs.is_some() && bodies != "preprocess" {
        bail!("--write-pairs writes what the pipeline feeds the learned estimator: use it with --bodies preprocess");
    }
    let mut writer = write_pairs.as_deref().map(PairWriter::create).transpose()?;
    let mut pre = if bodies == "preprocess" {
        Some(Preprocessor::load(PreprocessConfig::default(), &root)?)
    } else if bodies == "truth" {
        None
    } else {
        bail!("--bodies {bodies}: use truth or preprocess");
    };
    let mut scene_dirs = Vec::new();
    for d in &dirs {
        for e in std::fs::read_dir(d).with_context(|| format!("{}", d.display()))? {
            let p = e?.path();
            if p.join("scene.json").exists() {
                scene_dirs.push(p);
            }
        }
    }
    scene_dirs.sort();
    let t = Instant::now();
    let mut scenes = Vec::new();
    for dir in &scene_dirs {
        let s: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("scene.json"))?)?;
        let n = s["people"].as_array().map_or(0, |a| a.len());
        if n < 2 {
            continue;
        }
        let (camera, cam_from_world) = camera_of(&s)?;
        let inputs = match &mut pre {
            None => truth_people(&s, &model, dir, &cam_from_world)?,
            Some(pre) => preprocess_people(pre, dir, camera, n)?,
        };
        let truth = truth_pairs(&s, n)?;
        if let Some(w) = writer.as_mut() {
            let category = s["category"].as_str().unwrap_or("?");
            w.write_scene(dir, category, &inputs, &truth)?;
            continue;
        }
        scenes.push(Scene {
            name: dir
                .file_name()
                .map(|f| f.to_string_lossy().into_owned())
                .unwrap_or_default(),
            category: s["category"].as_str().unwrap_or("?").to_string(),
            people: n,
            width: camera.width as usize,
            height: camera.height as usize,
            truth,
            inputs,
        });
    }
    if let Some(w) = writer {
        return w.finish(t.elapsed().as_secs_f64());
    }
    eprintln!(
        "{} scenes with 2+ people loaded ({} bodies) in {:.1} s",
        scenes.len(),
        bodies,
        t.elapsed().as_secs_f64()
    );
    if scenes.is_empty() {
        bail!("no scenes with two or more people under {dirs:?}");
    }
    let _ = &scenes[0].name;
    if sweep {
        println!("| min_adjacent_pixels | offset_tolerance_m | contact_distance_m | 2D bonus (m) | depth_discount | signature IoU | segmentation IoU | pair accuracy | pair F1 | signature IoU, detected | segmentation IoU, detected |");
        println!("|---|---|---|---|---|---|---|---|---|---|---|");
        for &min_adj in &grid_adj {
            for &tol in &grid_tol {
                for &dd in &grid_dd {
                    for &d50 in &grid_d50 {
                        for &bonus in &grid_bonus {
                            let c = ContactConfig {
                                contact_distance_m: d50,
                                depth_discount: dd,
                                offset_tolerance_m: tol,
                                min_adjacent_pixels: min_adj as u32,
                                adjacency_weight: bonus / config.distance_scale_m,
                                max_distance_m: config.max_distance_m.max(d50 + bonus + 0.02),
                                ..config.clone()
                            };
                            let (by_cat, _, _) = score(&scenes, &model, &c)?;
                            let mut sig = Sum::default();
                            let mut seg = Sum::default();
                            let (mut sig_d, mut seg_d) = (Sum::default(), Sum::default());
                            let (mut pairs, mut ok) = (0, 0);
                            let (mut pp, mut pt) = (Vec::new(), Vec::new());
                            for v in by_cat.values() {
                                sig.n += v.signature.n;
                                sig.iou += v.signature.iou;
                                seg.n += v.segmentation.n;
                                seg.iou += v.segmentation.iou;
                                sig_d.n += v.signature_detected.n;
                                sig_d.iou += v.signature_detected.iou;
                                seg_d.n += v.segmentation_detected.n;
                                seg_d.iou += v.segmentation_detected.iou;
                                pairs += v.pairs;
                                ok += v.pair_correct;
                                pp.extend(&v.pair_pred);
                                pt.extend(&v.pair_truth);
                            }
                            let pair = binary_scores(&pp, &pt)?;
                            println!(
                        "| {min_adj} | {tol} | {d50} | {bonus} | {dd} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} |",
                        sig.mean()[0],
                        seg.mean()[0],
                        ok as f64 / pairs as f64,
                        pair.f1,
                        sig_d.mean()[0],
                        seg_d.mean()[0]
                    );
                        }
                    }
                }
            }
        }
        return Ok(());
    }
    let (by_cat, ms, pairs) = score(&scenes, &model, &config)?;
    print_scores(
        &format!(
            "{} bodies, {} scenes, config {}",
            bodies,
            scenes.len(),
            serde_json::to_string(&config)?
        ),
        &by_cat,
    )?;
    println!(
        "estimator: {pairs} pairs in {ms:.1} ms, {:.2} ms per pair",
        ms / pairs.max(1) as f64
    );
    Ok(())
}
