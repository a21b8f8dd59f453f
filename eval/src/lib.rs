//! `troupe eval`: runs a graph over a data set of `troupe synth` scenes (or plain images) and scores
//! every export stage of the graph against the ground truth, in the paper's form (docs/eval.md).
//!
//! - [`Dataset::open`] lists the scenes (folders with `scene.json` and `rgb.png`) or the images.
//! - [`GraphPlan::new`] finds the graph's `troupe-source` and `troupe-export` stages;
//!   [`run_graph`] runs it once over every scene with `troupe run ... --set ...`.
//! - [`evaluate_export`] reads one export stage's files back (glTF axes undone), matches predicted
//!   to ground-truth people and computes the figures per scene; [`summarise`] aggregates them per
//!   category; [`tables`] prints them; [`write_outputs`] writes `eval.json` and `eval.csv`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

pub mod joints;

use troupe_body::{BodyModel, COCO17_FROM_ANNY};
use troupe_geometry::metrics::{self, BinaryScores, Penetration, SamplingOptions};
use troupe_geometry::raster::{self, PinholeCamera};
use troupe_geometry::TriMesh;
use troupe_schemas::scene_file::{ContactEntry, SCENE_FILE_FORMAT};
use troupe_schemas::SceneFile;
use troupe_synth::truth::{region_contacts, signature_of, ContactTruth, SceneTruth, REGIONS};

/// Why an evaluation could not run.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// Bad command line.
    #[error("{0}")]
    Usage(String),
    /// The data set folder is missing or has nothing to evaluate.
    #[error("{path}: {why}")]
    Dataset {
        /// The folder.
        path: PathBuf,
        /// What is wrong and what is expected.
        why: String,
    },
    /// The graph file is unusable for evaluation.
    #[error("{path}: {why}")]
    Graph {
        /// The graph file.
        path: PathBuf,
        /// What is wrong.
        why: String,
    },
    /// `troupe run` failed.
    #[error("running {graph} failed ({status}); its output ends with:\n{tail}")]
    Run {
        /// The graph file.
        graph: PathBuf,
        /// Exit status.
        status: String,
        /// The last lines of its output.
        tail: String,
    },
    /// A file could not be read or written.
    #[error("{path}: {why}")]
    File {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        why: String,
    },
    /// Ground truth could not be read.
    #[error("{0}")]
    Truth(#[from] troupe_synth::SynthError),
    /// A metric failed.
    #[error("{scene}: {why}")]
    Metric {
        /// The scene.
        scene: String,
        /// What failed.
        why: String,
    },
}

fn file_error(path: &Path) -> impl Fn(String) -> EvalError + '_ {
    move |why| EvalError::File {
        path: path.to_path_buf(),
        why,
    }
}

// ------------------------------------------------------------------------------------------ data set

/// One item of a data set.
#[derive(Debug, Clone)]
pub struct Item {
    /// The image the graph reads.
    pub image: PathBuf,
    /// Name for tables (the scene folder's or image's name).
    pub name: String,
    /// `troupe synth` scene folder, when the item has ground truth.
    pub scene: Option<PathBuf>,
}

/// The scenes or images to evaluate.
#[derive(Debug, Clone)]
pub struct Dataset {
    pub dir: PathBuf,
    pub items: Vec<Item>,
    /// Whether the items are synth scenes with ground truth.
    pub has_truth: bool,
}

impl Dataset {
    /// Lists `dir`: its sub-folders holding `scene.json` and `rgb.png` (in name order), else its
    /// PNG and JPEG images.
    pub fn open(dir: &Path) -> Result<Self, EvalError> {
        let fail = |why: String| EvalError::Dataset {
            path: dir.to_path_buf(),
            why,
        };
        let entries = std::fs::read_dir(dir).map_err(|e| {
            fail(format!(
                "cannot read the data set folder: {e} (make one with `troupe synth --category all --count 10 --seed 1 --out DIR`)"
            ))
        })?;
        let mut paths: Vec<PathBuf> = entries.flatten().map(|e| e.path()).collect();
        paths.sort();
        let scenes: Vec<Item> = paths
            .iter()
            .filter(|p| p.join("scene.json").is_file() && p.join("rgb.png").is_file())
            .map(|p| Item {
                image: p.join("rgb.png"),
                name: p
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default(),
                scene: Some(p.clone()),
            })
            .collect();
        if !scenes.is_empty() {
            return Ok(Self {
                dir: dir.to_path_buf(),
                items: scenes,
                has_truth: true,
            });
        }
        let images: Vec<Item> = paths
            .iter()
            .filter(|p| {
                p.is_file()
                    && p.extension().is_some_and(|x| {
                        matches!(
                            x.to_string_lossy().to_lowercase().as_str(),
                            "png" | "jpg" | "jpeg"
                        )
                    })
            })
            .map(|p| Item {
                image: p.clone(),
                name: p
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default(),
                scene: None,
            })
            .collect();
        if images.is_empty() {
            return Err(fail(
                "no scene folders (with scene.json and rgb.png) and no PNG/JPEG images in it: nothing to evaluate; make scenes with `troupe synth --category all --count 10 --seed 1 --out DIR`".into(),
            ));
        }
        Ok(Self {
            dir: dir.to_path_buf(),
            items: images,
            has_truth: false,
        })
    }
}

// -------------------------------------------------------------------------------------------- graph

/// The stages of a graph that evaluation drives.
#[derive(Debug, Clone)]
pub struct GraphPlan {
    pub file: PathBuf,
    /// The `troupe-source` stage's id.
    pub source: String,
    /// The `troupe-export` stages' ids, in graph order.
    pub exports: Vec<String>,
}

fn exec_name(p: &Path) -> String {
    p.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default()
}

impl GraphPlan {
    /// Loads and checks `file` (as `troupe check` does) and finds its source and export stages.
    pub fn new(file: &Path) -> Result<Self, EvalError> {
        let fail = |why: String| EvalError::Graph {
            path: file.to_path_buf(),
            why,
        };
        if !file.is_file() {
            return Err(fail("no such graph file".into()));
        }
        let graph = troupe_graph::load_graph(file, &[]).map_err(|e| {
            fail(format!(
                "the graph does not check:\n{e}\n(build the stages first: `cargo build --bins`)"
            ))
        })?;
        let sources: Vec<String> = graph
            .stages
            .iter()
            .filter(|s| exec_name(&s.exec) == "troupe-source")
            .map(|s| s.id.clone())
            .collect();
        let exports: Vec<String> = graph
            .stages
            .iter()
            .filter(|s| exec_name(&s.exec) == "troupe-export")
            .map(|s| s.id.clone())
            .collect();
        if sources.len() != 1 {
            return Err(fail(format!(
                "evaluation needs exactly one `troupe-source` stage (its `paths` are set to the data set); found {}",
                sources.len()
            )));
        }
        if exports.is_empty() {
            return Err(fail(
                "no `troupe-export` stage: nothing to evaluate (export the meshes to evaluate)"
                    .into(),
            ));
        }
        Ok(Self {
            file: file.to_path_buf(),
            source: sources[0].clone(),
            exports,
        })
    }
}

/// A TOML basic string.
fn toml_string(s: &str) -> String {
    let mut out = String::from("\"");
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            c if (c as u32) < 0x20 => out.push_str(&format!("\\u{:04x}", c as u32)),
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

/// Folder (under the run's output folder) of export stage `id`'s frames.
pub fn export_dir(run_dir: &Path, id: &str) -> PathBuf {
    run_dir.join("exports").join(id)
}

/// The `troupe` launcher: beside this executable, else on `PATH`.
pub fn troupe_executable() -> PathBuf {
    std::env::current_exe()
        .ok()
        .and_then(|e| e.parent().map(|d| d.join("troupe")))
        .filter(|p| p.is_file())
        .unwrap_or_else(|| PathBuf::from("troupe"))
}

/// Runs the graph once over every item: the source reads the items' images (and, for synth
/// scenes, each camera from its `scene.json`); every export stage writes into its own folder
/// [`export_dir`] and computes keypoints with `body_model` (the model the truth's keypoints come
/// from, so that the same parameters give the same joints). `extra` are more `--set` overrides;
/// `rerun` is `troupe run`'s `--rerun`.
pub fn run_graph(
    plan: &GraphPlan,
    dataset: &Dataset,
    run_dir: &Path,
    body_model: &Path,
    extra: &[String],
    rerun: &str,
) -> Result<(), EvalError> {
    let paths: Vec<String> = dataset
        .items
        .iter()
        .map(|i| toml_string(&i.image.to_string_lossy()))
        .collect();
    let mut sets = vec![format!("{}.paths=[{}]", plan.source, paths.join(", "))];
    if dataset.has_truth {
        sets.push(format!("{}.intrinsics_file=\"scene.json\"", plan.source));
    }
    for id in &plan.exports {
        sets.push(format!(
            "{id}.dir={}",
            toml_string(&format!("exports/{id}"))
        ));
        // The evaluation reads PLY; OBJ and per-person GLB would only cost time.
        sets.push(format!("{id}.ply=true"));
        sets.push(format!("{id}.obj=false"));
        sets.push(format!("{id}.glb=false"));
        sets.push(format!(
            "{id}.body_model={}",
            toml_string(&body_model.to_string_lossy())
        ));
    }
    sets.extend(extra.iter().cloned());
    let mut cmd = Command::new(troupe_executable());
    cmd.arg("run")
        .arg(&plan.file)
        .arg("--out")
        .arg(run_dir)
        .arg("--rerun")
        .arg(rerun)
        .arg("--quiet");
    for s in &sets {
        cmd.arg("--set").arg(s);
    }
    let output = cmd.output().map_err(|e| EvalError::Run {
        graph: plan.file.clone(),
        status: format!("cannot start {}: {e}", troupe_executable().display()),
        tail: String::new(),
    })?;
    let log = String::from_utf8_lossy(&output.stderr).into_owned()
        + &String::from_utf8_lossy(&output.stdout);
    std::fs::create_dir_all(run_dir).ok();
    std::fs::write(run_dir.join("run.log"), &log).ok();
    if !output.status.success() {
        let lines: Vec<&str> = log.lines().collect();
        let tail = lines[lines.len().saturating_sub(25)..].join("\n");
        return Err(EvalError::Run {
            graph: plan.file.clone(),
            status: output.status.to_string(),
            tail,
        });
    }
    Ok(())
}

// --------------------------------------------------------------------------------- exported frames

/// One person of an export stage's frame, read back into the camera frame.
#[derive(Debug, Clone)]
pub struct PredictedPerson {
    pub person_id: u32,
    /// `"body"` or `"clothed"`.
    pub kind: String,
    /// Camera frame (OpenCV axes), metres.
    pub mesh: TriMesh,
    /// Root joint (camera frame) from the People message, when exported.
    pub root: Option<[f32; 3]>,
    /// The 17 COCO keypoints (camera frame) from the People message, when exported.
    pub keypoints: Option<Vec<[f32; 3]>>,
}

/// One exported frame.
#[derive(Debug, Clone)]
pub struct PredictedFrame {
    pub source: String,
    pub people: Vec<PredictedPerson>,
    /// `None` when the graph exports no contacts.
    pub contacts: Option<Vec<ContactEntry>>,
}

/// Reads every frame folder of an export stage, keyed by the frame's source image path.
pub fn read_export(dir: &Path) -> Result<BTreeMap<String, PredictedFrame>, EvalError> {
    let mut out = BTreeMap::new();
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Ok(out);
    };
    let to_camera = troupe_geometry::io::gltf_from_opencv().inverse();
    let mut dirs: Vec<PathBuf> = entries.flatten().map(|e| e.path()).collect();
    dirs.sort();
    for d in dirs {
        let file = d.join("scene.json");
        if !file.is_file() {
            continue;
        }
        let text = std::fs::read_to_string(&file).map_err(|e| file_error(&file)(e.to_string()))?;
        let scene: SceneFile = serde_json::from_str(&text)
            .map_err(|e| file_error(&file)(format!("not an export scene.json: {e}")))?;
        if scene.format != SCENE_FILE_FORMAT {
            return Err(file_error(&file)(format!(
                "format {:?}, this eval reads {SCENE_FILE_FORMAT:?} (re-run the graph with this build's troupe-export)",
                scene.format
            )));
        }
        let mut people = Vec::new();
        for p in scene.people {
            let ply = p
                .files
                .iter()
                .find(|f| f.ends_with(".ply"))
                .ok_or_else(|| {
                    file_error(&file)(format!(
                        "person {} has no PLY file (the export stage must keep `ply = true`)",
                        p.person_id
                    ))
                })?;
            let mesh = troupe_geometry::io::read_ply(d.join(ply))
                .map_err(|e| file_error(&d.join(ply))(e.to_string()))?
                .transformed(&to_camera);
            let keypoints = p
                .body
                .as_ref()
                .map(|b| b.keypoints_3d_opencv_m.clone())
                .filter(|k| !k.is_empty());
            people.push(PredictedPerson {
                person_id: p.person_id,
                kind: p.mesh_kind,
                mesh,
                root: p.body.map(|b| b.translation_m),
                keypoints,
            });
        }
        out.insert(
            scene.source.clone(),
            PredictedFrame {
                source: scene.source,
                people,
                contacts: scene.contacts,
            },
        );
    }
    Ok(out)
}

// ------------------------------------------------------------------------------------------ scores

/// Contact scores of one pair of ground-truth people.
#[derive(Debug, Clone, serde::Serialize)]
pub struct PairScores {
    /// Ground-truth people.
    pub people: [usize; 2],
    /// Whether the pair touches in the ground truth.
    pub in_contact: bool,
    /// Whether the prediction says it touches.
    pub predicted_contact: bool,
    pub signature: Scores,
    /// Over both people's 75 regions (a's, then b's).
    pub segmentation: Scores,
}

/// IoU, precision, recall, F1.
#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct Scores {
    pub iou: f64,
    pub precision: f64,
    pub recall: f64,
    pub f1: f64,
}

impl From<BinaryScores> for Scores {
    fn from(b: BinaryScores) -> Self {
        Self {
            iou: b.iou,
            precision: b.precision,
            recall: b.recall,
            f1: b.f1,
        }
    }
}

/// A matched person's figures.
#[derive(Debug, Clone, serde::Serialize)]
pub struct PersonScores {
    pub truth: usize,
    pub predicted_id: u32,
    pub kind: String,
    /// Their similarity ([`similarities`]).
    pub match_similarity: f64,
    /// Distance between their projected roots (pixels).
    pub match_px: f64,
    pub chamfer_cm: f64,
    pub p2s_cm: f64,
    pub s2p_cm: f64,
    /// Chamfer distance and P2S after moving the prediction so that its root is the truth's
    /// (what remains without the depth error of a single view).
    pub chamfer_root_aligned_cm: f64,
    pub p2s_root_aligned_cm: f64,
    pub root_error_cm: f64,
    /// Mean error of the 17 COCO keypoints (cm), and the same after the similarity alignment
    /// ([`joints::procrustes_aligned`]); `None` when the export has no keypoints for the person.
    pub mpjpe_cm: Option<f64>,
    pub pa_mpjpe_cm: Option<f64>,
}

/// Penetration of one person (share in %, depths in cm).
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct PenetrationScores {
    pub share_pct: f64,
    pub mean_depth_cm: f64,
    pub max_depth_cm: f64,
}

impl From<Penetration> for PenetrationScores {
    fn from(p: Penetration) -> Self {
        Self {
            share_pct: 100.0 * p.share_inside,
            mean_depth_cm: p.mean_depth_cm,
            max_depth_cm: p.max_depth_cm,
        }
    }
}

/// One scene's (or image's) figures for one export stage.
#[derive(Debug, Clone, serde::Serialize)]
pub struct SceneScores {
    pub name: String,
    pub category: String,
    /// Whether the export has a frame for this item at all.
    pub exported: bool,
    pub truth_people: usize,
    pub predicted_people: usize,
    pub matched: Vec<PersonScores>,
    /// Ground-truth people without a prediction.
    pub missed: Vec<usize>,
    /// Predicted people (ids) without a ground-truth person.
    pub extra: Vec<u32>,
    /// Of the predicted people (closed meshes, 2+ people); empty otherwise.
    pub penetration: Vec<PenetrationScores>,
    /// Of the ground-truth bodies, for reference.
    pub truth_penetration: Vec<PenetrationScores>,
    /// Pairs of people (both matched) whose depth order is right, and all such pairs.
    pub depth_order_correct: usize,
    pub depth_order_pairs: usize,
    /// Per pair of matched people, |predicted - true| / true distance between their roots (%).
    pub pair_distance_errors_pct: Vec<f64>,
    /// From the predicted meshes' geometric contacts (the truth's definition).
    pub contacts_geometric: Vec<PairScores>,
    /// From the exported Contacts message, when the graph exports one.
    pub contacts_predicted: Option<Vec<PairScores>>,
    /// Whether the truth's contacts recomputed in the camera frame (what the scores use) equal
    /// `scene.json`'s (computed in the world frame; ties at region borders may differ).
    pub truth_contacts_as_written: bool,
}

/// Where `mesh` (camera frame) covers the image of `camera`, rendered alone (row-major).
pub fn silhouette(camera: &PinholeCamera, mesh: &TriMesh) -> Result<Vec<bool>, String> {
    let r = raster::render(
        camera,
        &nalgebra::Isometry3::identity(),
        &[mesh],
        &raster::RenderOptions::default(),
    )
    .map_err(|e| e.to_string())?;
    Ok(r.instance.iter().map(|&i| i > 0).collect())
}

/// Intersection over union of two silhouettes of one image (0 when both are empty).
pub fn silhouette_iou(a: &[bool], b: &[bool]) -> f64 {
    let (mut inter, mut union) = (0usize, 0usize);
    for (&x, &y) in a.iter().zip(b) {
        inter += (x && y) as usize;
        union += (x || y) as usize;
    }
    if union > 0 {
        inter as f64 / union as f64
    } else {
        0.0
    }
}

/// How well prediction `p` covers ground-truth person `t` in the image, `[t][p]` in [0, 1]. A
/// prediction with the body model's topology (as many vertices as the ground-truth body) is
/// compared vertex by vertex: `1 - d / h`, `d` the mean image distance of corresponding vertices,
/// `h` the ground-truth body's image height; any other mesh by the IoU of the two silhouettes.
pub fn similarities(
    camera: &PinholeCamera,
    truth_bodies: &[TriMesh],
    predicted: &[TriMesh],
) -> Result<Vec<Vec<f64>>, String> {
    let project = |m: &TriMesh| -> Vec<Option<[f32; 2]>> {
        m.positions
            .iter()
            .map(|p| (p[2] > 1e-3).then(|| camera.project(*p)))
            .collect()
    };
    let truth_points: Vec<_> = truth_bodies.iter().map(project).collect();
    // Each ground-truth body's image height (at least a pixel).
    let truth_heights: Vec<f64> = truth_points
        .iter()
        .map(|points| {
            let (lo, hi) = points
                .iter()
                .flatten()
                .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), q| {
                    (lo.min(q[1]), hi.max(q[1]))
                });
            (hi - lo).max(1.0) as f64
        })
        .collect();
    let pred_points: Vec<_> = predicted.iter().map(project).collect();
    let silhouettes = |meshes: &[TriMesh], whose: &str| -> Result<Vec<Vec<bool>>, String> {
        meshes
            .iter()
            .enumerate()
            .map(|(k, m)| {
                silhouette(camera, m).map_err(|e| format!("silhouette of {whose} person {k}: {e}"))
            })
            .collect()
    };
    let dense = |p: usize| {
        predicted[p].positions.len() == truth_bodies.first().map_or(0, |t| t.positions.len())
    };
    let need_silhouettes = (0..predicted.len()).any(|p| !dense(p));
    let (truth_masks, pred_masks) = if need_silhouettes {
        (
            silhouettes(truth_bodies, "ground-truth")?,
            silhouettes(predicted, "predicted")?,
        )
    } else {
        (Vec::new(), Vec::new())
    };
    Ok((0..truth_bodies.len())
        .map(|t| {
            (0..predicted.len())
                .map(|p| {
                    if !dense(p) {
                        return silhouette_iou(&truth_masks[t], &pred_masks[p]);
                    }
                    let (mut sum, mut count) = (0.0, 0usize);
                    for (a, b) in truth_points[t].iter().zip(&pred_points[p]) {
                        if let (Some(a), Some(b)) = (a, b) {
                            sum += ((a[0] - b[0]) as f64).hypot((a[1] - b[1]) as f64);
                            count += 1;
                        }
                    }
                    if count == 0 {
                        return 0.0;
                    }
                    (1.0 - sum / count as f64 / truth_heights[t]).max(0.0)
                })
                .collect()
        })
        .collect())
}

/// Smallest similarity ([`similarities`]) for a predicted and a ground-truth person to be paired.
pub const MIN_MATCH_SIMILARITY: f64 = 0.3;

/// Best assignment of predicted to ground-truth people: the largest total similarity
/// (`similarity[t][p]`, [`similarities`]) over pairs of at least [`MIN_MATCH_SIMILARITY`] (brute
/// force over injective assignments; greedy, most similar first, when either side has more than 9
/// people). Image similarity, not root distance: two people who overlap in the image at different
/// depths can have nearly the same projected root. Returns (truth, predicted, similarity) triples.
pub fn match_people(similarity: &[Vec<f64>], predicted: usize) -> Vec<(usize, usize, f64)> {
    let truth = similarity.len();
    // A pair's similarity, None under the gate.
    let pairable = |t: usize, p: usize| -> Option<f64> {
        let v = similarity[t].get(p).copied().unwrap_or(0.0);
        (v >= MIN_MATCH_SIMILARITY).then_some(v)
    };
    if truth.max(predicted) > 9 {
        // Crowds: brute force would take too long; pair the best remaining couples greedily.
        let mut pairs: Vec<(f64, usize, usize)> = (0..truth)
            .flat_map(|t| (0..predicted).map(move |p| (t, p)))
            .filter_map(|(t, p)| pairable(t, p).map(|v| (v, t, p)))
            .collect();
        pairs.sort_by(|a, b| b.0.total_cmp(&a.0));
        let (mut ut, mut up) = (vec![false; truth], vec![false; predicted]);
        let mut out = Vec::new();
        for (v, t, p) in pairs {
            if !ut[t] && !up[p] {
                ut[t] = true;
                up[p] = true;
                out.push((t, p, v));
            }
        }
        out.sort_by_key(|m| (m.0, m.1));
        return out;
    }
    struct Search<'a> {
        pairable: &'a dyn Fn(usize, usize) -> Option<f64>,
        used: Vec<bool>,
        current: Vec<(usize, usize, f64)>,
        best: (f64, Vec<(usize, usize, f64)>),
        truth: usize,
    }
    impl Search<'_> {
        /// Ground-truth people from `t` on, each paired with an unused prediction or left out.
        fn run(&mut self, t: usize, total: f64) {
            if t == self.truth {
                if total > self.best.0 {
                    self.best = (total, self.current.clone());
                }
                return;
            }
            for p in 0..self.used.len() {
                if self.used[p] {
                    continue;
                }
                if let Some(v) = (self.pairable)(t, p) {
                    self.used[p] = true;
                    self.current.push((t, p, v));
                    self.run(t + 1, total + v);
                    self.current.pop();
                    self.used[p] = false;
                }
            }
            self.run(t + 1, total);
        }
    }
    let mut search = Search {
        pairable: &pairable,
        used: vec![false; predicted],
        current: Vec::new(),
        best: (0.0, Vec::new()),
        truth,
    };
    search.run(0, 0.0);
    let mut out = search.best.1;
    out.sort_by_key(|m| (m.0, m.1));
    out
}

fn mean_point(points: &[[f32; 3]]) -> [f32; 3] {
    let mut s = [0.0f64; 3];
    for p in points {
        for k in 0..3 {
            s[k] += p[k] as f64;
        }
    }
    let n = points.len().max(1) as f64;
    s.map(|x| (x / n) as f32)
}

fn flags(values: &[f32]) -> Vec<bool> {
    values.iter().map(|&v| v > 0.5).collect()
}

/// Contact scores of every ground-truth pair from a predicted contact list already in
/// ground-truth indices (`predicted` pairs a < b).
fn pair_scores(
    truth: &[ContactTruth],
    predicted: &[ContactTruth],
    n: usize,
    scene: &str,
) -> Result<Vec<PairScores>, EvalError> {
    let metric = |e: metrics::MetricsError| EvalError::Metric {
        scene: scene.to_string(),
        why: e.to_string(),
    };
    let mut out = Vec::new();
    for a in 0..n {
        for b in a + 1..n {
            let gt = signature_of(truth, a, b);
            let pr = signature_of(predicted, a, b);
            let seg = |s: &[f32]| -> Vec<bool> {
                let mut v = vec![false; 2 * REGIONS];
                for ra in 0..REGIONS {
                    for rb in 0..REGIONS {
                        if s[ra * REGIONS + rb] > 0.5 {
                            v[ra] = true;
                            v[REGIONS + rb] = true;
                        }
                    }
                }
                v
            };
            out.push(PairScores {
                people: [a, b],
                in_contact: gt.iter().any(|&v| v > 0.5),
                predicted_contact: pr.iter().any(|&v| v > 0.5),
                signature: metrics::contact_signature_scores(&flags(&pr), &flags(&gt))
                    .map_err(metric)?
                    .into(),
                segmentation: metrics::binary_scores(&seg(&pr), &seg(&gt))
                    .map_err(metric)?
                    .into(),
            });
        }
    }
    Ok(out)
}

/// How to score.
#[derive(Debug, Clone, Copy)]
pub struct EvalOptions {
    pub samples: usize,
    pub seed: u64,
}

impl Default for EvalOptions {
    fn default() -> Self {
        Self {
            samples: metrics::DEFAULT_SAMPLES,
            seed: 0,
        }
    }
}

/// Attaches the body model's face regions to a mesh of its topology (so that geometric contacts
/// use the generator's face regions).
fn with_body_faces(mut mesh: TriMesh, model: &BodyModel) -> TriMesh {
    if mesh.face_labels.is_none()
        && mesh.positions.len() == model.vertex_count()
        && mesh.triangles.as_slice() == model.faces()
    {
        mesh.face_labels = Some(model.face_regions().iter().map(|&r| r as u16).collect());
    }
    mesh
}

fn penetration_of(meshes: &[&TriMesh], scene: &str) -> Result<Vec<PenetrationScores>, EvalError> {
    if meshes.len() < 2 || !meshes.iter().all(|m| m.is_closed()) {
        return Ok(Vec::new());
    }
    Ok(metrics::penetration(meshes)
        .map_err(|e| EvalError::Metric {
            scene: scene.to_string(),
            why: format!("penetration: {e}"),
        })?
        .into_iter()
        .map(Into::into)
        .collect())
}

/// Scores one item against one export stage's frame (`None`: the export wrote no frame for it).
pub fn evaluate_item(
    item: &Item,
    frame: Option<&PredictedFrame>,
    model: &BodyModel,
    options: &EvalOptions,
) -> Result<SceneScores, EvalError> {
    let name = item.name.clone();
    let empty = Vec::new();
    let predicted = frame.map_or(&empty, |f| &f.people);
    let pred_meshes: Vec<TriMesh> = predicted
        .iter()
        .map(|p| with_body_faces(p.mesh.clone(), model))
        .collect();
    let pred_refs: Vec<&TriMesh> = pred_meshes.iter().collect();
    let penetration = penetration_of(&pred_refs, &name)?;
    let Some(scene_dir) = &item.scene else {
        return Ok(SceneScores {
            name,
            category: "images".into(),
            exported: frame.is_some(),
            truth_people: 0,
            predicted_people: predicted.len(),
            matched: Vec::new(),
            missed: Vec::new(),
            extra: predicted.iter().map(|p| p.person_id).collect(),
            penetration,
            truth_penetration: Vec::new(),
            depth_order_correct: 0,
            depth_order_pairs: 0,
            pair_distance_errors_pct: Vec::new(),
            contacts_geometric: Vec::new(),
            contacts_predicted: None,
            truth_contacts_as_written: true,
        });
    };
    let truth = SceneTruth::load(scene_dir)?;
    let cam = truth.camera;
    let n = truth.people.len();
    let truth_roots: Vec<[f32; 3]> = truth
        .people
        .iter()
        .map(|p| p.params_camera.translation.map(|x| x as f32))
        .collect();
    let pred_roots: Vec<[f32; 3]> = predicted
        .iter()
        .map(|p| p.root.unwrap_or_else(|| mean_point(&p.mesh.positions)))
        .collect();
    let mut truth_bodies = Vec::with_capacity(n);
    for k in 0..n {
        truth_bodies.push(truth.body_mesh_camera(k, Some(model))?);
    }
    let similarity =
        similarities(&cam, &truth_bodies, &pred_meshes).map_err(|why| EvalError::Metric {
            scene: name.clone(),
            why,
        })?;
    let matches = match_people(&similarity, predicted.len());
    let project = |p: &[f32; 3]| cam.project([p[0], p[1], p[2].max(1e-3)]);
    let sampling = SamplingOptions {
        samples: options.samples,
        seed: options.seed,
    };
    let metric = |what: &str, e: String| EvalError::Metric {
        scene: name.clone(),
        why: format!("{what}: {e}"),
    };
    let mut matched = Vec::new();
    for &(t, p, match_similarity) in &matches {
        let [a, b] = [project(&truth_roots[t]), project(&pred_roots[p])];
        let px = ((a[0] - b[0]) as f64).hypot((a[1] - b[1]) as f64);
        let kind = predicted[p].kind.clone();
        let gt = if kind == "clothed" {
            truth.clothed_mesh_camera(t)?
        } else {
            truth_bodies[t].clone()
        };
        let c = metrics::chamfer_cm(&pred_meshes[p], &gt, &sampling)
            .map_err(|e| metric(&format!("person {t}"), e.to_string()))?;
        let shift: [f32; 3] = std::array::from_fn(|k| truth_roots[t][k] - pred_roots[p][k]);
        let aligned = metrics::chamfer_cm(&pred_meshes[p].translated(shift), &gt, &sampling)
            .map_err(|e| metric(&format!("person {t}"), e.to_string()))?;
        let root = metrics::root_position_errors_cm(&[pred_roots[p]], &[truth_roots[t]])
            .map_err(|e| metric("root", e.to_string()))?[0];
        let (mpjpe_cm, pa_mpjpe_cm) = match &predicted[p].keypoints {
            None => (None, None),
            Some(k) => {
                let all = model
                    .keypoints(&truth.people[t].params_camera)
                    .map_err(|e| metric(&format!("keypoints of person {t}"), e.to_string()))?;
                let truth_joints: Vec<[f32; 3]> = COCO17_FROM_ANNY
                    .iter()
                    .filter_map(|&j| all.get(j).map(|q| q.map(|v| v as f32)))
                    .collect();
                if k.len() != truth_joints.len() || k.len() != COCO17_FROM_ANNY.len() {
                    return Err(metric(
                        &format!("keypoints of person {t}"),
                        format!(
                            "the export has {} per person, the truth {} (COCO-17)",
                            k.len(),
                            truth_joints.len()
                        ),
                    ));
                }
                (
                    joints::mpjpe_cm(k, &truth_joints),
                    joints::pa_mpjpe_cm(k, &truth_joints),
                )
            }
        };
        matched.push(PersonScores {
            truth: t,
            predicted_id: predicted[p].person_id,
            kind,
            match_similarity,
            match_px: px,
            chamfer_cm: c.chamfer_cm,
            p2s_cm: c.p2s_cm,
            s2p_cm: c.s2p_cm,
            chamfer_root_aligned_cm: aligned.chamfer_cm,
            p2s_root_aligned_cm: aligned.p2s_cm,
            root_error_cm: root,
            mpjpe_cm,
            pa_mpjpe_cm,
        });
    }
    let missed: Vec<usize> = (0..n)
        .filter(|t| !matches.iter().any(|m| m.0 == *t))
        .collect();
    let extra: Vec<u32> = (0..predicted.len())
        .filter(|p| !matches.iter().any(|m| m.1 == *p))
        .map(|p| predicted[p].person_id)
        .collect();
    // Depth order between matched people (root depth), as metrics::depth_order_accuracy counts.
    let (mut correct, mut pairs) = (0, 0);
    let mut pair_distance_errors_pct = Vec::new();
    for i in 0..matches.len() {
        for j in i + 1..matches.len() {
            let (ti, pi) = (matches[i].0, matches[i].1);
            let (tj, pj) = (matches[j].0, matches[j].1);
            pair_distance_errors_pct.extend(joints::pair_distance_error_pct(
                [&pred_roots[pi], &pred_roots[pj]],
                [&truth_roots[ti], &truth_roots[tj]],
            ));
            let g = truth_roots[ti][2] - truth_roots[tj][2];
            if g == 0.0 || !g.is_finite() {
                continue;
            }
            pairs += 1;
            if (pred_roots[pi][2] - pred_roots[pj][2]) * g > 0.0 {
                correct += 1;
            }
        }
    }
    let truth_refs: Vec<&TriMesh> = truth_bodies.iter().collect();
    let truth_penetration = penetration_of(&truth_refs, &name)?;
    // Geometric contacts of the predicted meshes, in ground-truth indices.
    let to_truth = |p: usize| matches.iter().find(|m| m.1 == p).map(|m| m.0);
    let remap = |c: Vec<ContactTruth>| -> Vec<ContactTruth> {
        c.into_iter()
            .filter_map(|c| {
                let (a, b) = (to_truth(c.people[0])?, to_truth(c.people[1])?);
                Some(if a < b {
                    ContactTruth {
                        people: [a, b],
                        regions: c.regions,
                    }
                } else {
                    ContactTruth {
                        people: [b, a],
                        regions: c.regions.into_iter().map(|[x, y]| [y, x]).collect(),
                    }
                })
            })
            .collect()
    };
    let geometric = if pred_meshes.len() >= 2 && pred_meshes.iter().all(|m| m.labels.is_some()) {
        region_contacts(&pred_refs, truth.contact_distance_m)
            .map_err(|e| metric("contacts", e.to_string()))?
    } else {
        Vec::new()
    };
    // The truth's contacts recomputed on its bodies in the camera frame, where the predictions
    // are (see SceneTruth::camera_frame_contacts).
    let truth_contacts = region_contacts(&truth_refs, truth.contact_distance_m)
        .map_err(|e| metric("contacts", e.to_string()))?;
    let contacts_geometric = pair_scores(&truth_contacts, &remap(geometric), n, &name)?;
    let contacts_predicted = match frame.and_then(|f| f.contacts.as_ref()) {
        None => None,
        Some(list) => {
            let index_of = |id: u32| predicted.iter().position(|p| p.person_id == id);
            let mut found = Vec::new();
            for c in list.iter().filter(|c| c.probability > 0.5) {
                let (Some(a), Some(b)) = (index_of(c.people[0]), index_of(c.people[1])) else {
                    continue;
                };
                let regions: Vec<[u16; 2]> = c
                    .region_pairs
                    .iter()
                    .filter(|r| r.probability > 0.5)
                    .map(|r| r.regions)
                    .collect();
                found.push(ContactTruth {
                    people: [a, b],
                    regions,
                });
            }
            Some(pair_scores(&truth_contacts, &remap(found), n, &name)?)
        }
    };
    Ok(SceneScores {
        name,
        category: truth.category.clone(),
        exported: frame.is_some(),
        truth_people: n,
        predicted_people: predicted.len(),
        matched,
        missed,
        extra,
        penetration,
        truth_penetration,
        depth_order_correct: correct,
        depth_order_pairs: pairs,
        pair_distance_errors_pct,
        contacts_geometric,
        contacts_predicted,
        truth_contacts_as_written: truth_contacts == truth.contacts,
    })
}

/// Scores every item of `dataset` against export stage frames `frames` (keyed by image path),
/// on up to `workers` threads; results in item order.
pub fn evaluate_export(
    dataset: &Dataset,
    frames: &BTreeMap<String, PredictedFrame>,
    model: &BodyModel,
    options: &EvalOptions,
    workers: usize,
) -> Result<Vec<SceneScores>, EvalError> {
    let next = std::sync::atomic::AtomicUsize::new(0);
    let results: Vec<std::sync::Mutex<Option<Result<SceneScores, EvalError>>>> =
        dataset.items.iter().map(|_| Default::default()).collect();
    std::thread::scope(|s| {
        for _ in 0..workers.max(1) {
            s.spawn(|| loop {
                let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                let Some(item) = dataset.items.get(i) else {
                    return;
                };
                let frame = frames.get(item.image.to_string_lossy().as_ref());
                let r = evaluate_item(item, frame, model, options);
                if let Ok(mut slot) = results[i].lock() {
                    *slot = Some(r);
                }
            });
        }
    });
    results
        .into_iter()
        .map(|m| {
            m.into_inner()
                .ok()
                .flatten()
                .unwrap_or_else(|| Err(EvalError::Usage("an evaluation thread failed".into())))
        })
        .collect()
}

// ------------------------------------------------------------------------------------- aggregation

/// Means of contact scores over pairs.
#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct ContactSummary {
    /// Ground-truth pairs in contact (the scores are their means; `None` without any).
    pub pairs_in_contact: usize,
    pub signature: Option<Scores>,
    pub segmentation: Option<Scores>,
    /// Ground-truth pairs not in contact, and how many of them the prediction says touch.
    pub pairs_without_contact: usize,
    pub false_contacts: usize,
}

fn contact_summary<'a>(pairs: impl Iterator<Item = &'a PairScores>) -> ContactSummary {
    let mut s = ContactSummary::default();
    let (mut sig, mut seg) = (Scores::default(), Scores::default());
    let add = |acc: &mut Scores, x: &Scores| {
        acc.iou += x.iou;
        acc.precision += x.precision;
        acc.recall += x.recall;
        acc.f1 += x.f1;
    };
    for p in pairs {
        if p.in_contact {
            s.pairs_in_contact += 1;
            add(&mut sig, &p.signature);
            add(&mut seg, &p.segmentation);
        } else {
            s.pairs_without_contact += 1;
            s.false_contacts += p.predicted_contact as usize;
        }
    }
    let n = s.pairs_in_contact as f64;
    for x in [&mut sig, &mut seg] {
        x.iou /= n;
        x.precision /= n;
        x.recall /= n;
        x.f1 /= n;
    }
    if s.pairs_in_contact > 0 {
        s.signature = Some(sig);
        s.segmentation = Some(seg);
    }
    s
}

/// One row of a table: the figures of a category (or of everything).
#[derive(Debug, Clone, serde::Serialize)]
pub struct Summary {
    pub category: String,
    pub scenes: usize,
    /// Items the export wrote no frame for.
    pub not_exported: usize,
    pub truth_people: usize,
    pub predicted_people: usize,
    pub matched: usize,
    pub missed: usize,
    pub extra: usize,
    /// Means over matched people (cm); `None` without any.
    pub chamfer_cm: Option<f64>,
    pub p2s_cm: Option<f64>,
    /// The same with each prediction moved onto the truth's root.
    pub chamfer_root_aligned_cm: Option<f64>,
    pub p2s_root_aligned_cm: Option<f64>,
    pub root_error_cm: Option<f64>,
    /// Penetration of the predicted people in scenes with 2+ people: mean share of vertices
    /// inside another person (%), mean depth of those vertices (cm, over people with any), max.
    pub penetration_pct: Option<f64>,
    pub penetration_mean_cm: Option<f64>,
    pub penetration_max_cm: Option<f64>,
    /// The same of the ground-truth bodies.
    pub truth_penetration_pct: Option<f64>,
    pub truth_penetration_max_cm: Option<f64>,
    /// Depth order accuracy between matched people (%), and the pairs it counts.
    pub depth_order_pct: Option<f64>,
    pub depth_order_pairs: usize,
    /// Means over matched people with exported keypoints (cm).
    pub mpjpe_cm: Option<f64>,
    pub pa_mpjpe_cm: Option<f64>,
    /// Median over pairs of matched people of the pairwise distance error (%), and the pairs.
    pub pair_distance_error_pct: Option<f64>,
    pub pair_distance_pairs: usize,
    pub contacts_geometric: Option<ContactSummary>,
    pub contacts_predicted: Option<ContactSummary>,
    /// Scenes whose camera-frame truth contacts differ from `scene.json`'s (ties at region
    /// borders, see [`SceneScores::truth_contacts_as_written`]).
    pub truth_contacts_differ_from_file: usize,
}

fn mean(v: &[f64]) -> Option<f64> {
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

fn summary_of(category: &str, scenes: &[&SceneScores]) -> Summary {
    let persons: Vec<&PersonScores> = scenes.iter().flat_map(|s| &s.matched).collect();
    let pen: Vec<&PenetrationScores> = scenes.iter().flat_map(|s| &s.penetration).collect();
    let tpen: Vec<&PenetrationScores> = scenes.iter().flat_map(|s| &s.truth_penetration).collect();
    let pen_depths: Vec<f64> = pen
        .iter()
        .filter(|p| p.share_pct > 0.0)
        .map(|p| p.mean_depth_cm)
        .collect();
    let max = |v: &[&PenetrationScores]| {
        (!v.is_empty()).then(|| v.iter().map(|p| p.max_depth_cm).fold(0.0, f64::max))
    };
    let correct: usize = scenes.iter().map(|s| s.depth_order_correct).sum();
    let pair_errors: Vec<f64> = scenes
        .iter()
        .flat_map(|s| s.pair_distance_errors_pct.iter().copied())
        .collect();
    let pairs: usize = scenes.iter().map(|s| s.depth_order_pairs).sum();
    let geometric: Vec<&PairScores> = scenes.iter().flat_map(|s| &s.contacts_geometric).collect();
    let any_predicted = scenes.iter().any(|s| s.contacts_predicted.is_some());
    let predicted: Vec<&PairScores> = scenes
        .iter()
        .flat_map(|s| s.contacts_predicted.iter().flatten())
        .collect();
    Summary {
        category: category.to_string(),
        scenes: scenes.len(),
        not_exported: scenes.iter().filter(|s| !s.exported).count(),
        truth_people: scenes.iter().map(|s| s.truth_people).sum(),
        predicted_people: scenes.iter().map(|s| s.predicted_people).sum(),
        matched: persons.len(),
        missed: scenes.iter().map(|s| s.missed.len()).sum(),
        extra: scenes.iter().map(|s| s.extra.len()).sum(),
        chamfer_cm: mean(&persons.iter().map(|p| p.chamfer_cm).collect::<Vec<_>>()),
        p2s_cm: mean(&persons.iter().map(|p| p.p2s_cm).collect::<Vec<_>>()),
        chamfer_root_aligned_cm: mean(
            &persons
                .iter()
                .map(|p| p.chamfer_root_aligned_cm)
                .collect::<Vec<_>>(),
        ),
        p2s_root_aligned_cm: mean(
            &persons
                .iter()
                .map(|p| p.p2s_root_aligned_cm)
                .collect::<Vec<_>>(),
        ),
        root_error_cm: mean(&persons.iter().map(|p| p.root_error_cm).collect::<Vec<_>>()),
        penetration_pct: mean(&pen.iter().map(|p| p.share_pct).collect::<Vec<_>>()),
        penetration_mean_cm: if pen.is_empty() {
            None
        } else {
            Some(mean(&pen_depths).unwrap_or(0.0))
        },
        penetration_max_cm: max(&pen),
        truth_penetration_pct: mean(&tpen.iter().map(|p| p.share_pct).collect::<Vec<_>>()),
        truth_penetration_max_cm: max(&tpen),
        depth_order_pct: (pairs > 0).then(|| 100.0 * correct as f64 / pairs as f64),
        depth_order_pairs: pairs,
        mpjpe_cm: mean(
            &persons
                .iter()
                .filter_map(|p| p.mpjpe_cm)
                .collect::<Vec<_>>(),
        ),
        pa_mpjpe_cm: mean(
            &persons
                .iter()
                .filter_map(|p| p.pa_mpjpe_cm)
                .collect::<Vec<_>>(),
        ),
        pair_distance_error_pct: joints::median(&pair_errors),
        pair_distance_pairs: pair_errors.len(),
        contacts_geometric: (!geometric.is_empty()).then(|| contact_summary(geometric.into_iter())),
        contacts_predicted: (any_predicted && !predicted.is_empty())
            .then(|| contact_summary(predicted.into_iter())),
        truth_contacts_differ_from_file: scenes
            .iter()
            .filter(|s| !s.truth_contacts_as_written)
            .count(),
    }
}

/// The paper's category order.
const CATEGORY_ORDER: [&str; 6] = [
    "single",
    "occluded",
    "interacting",
    "close",
    "three",
    "images",
];

/// Rows per category (in the paper's order, then any other), then `all`.
pub fn summarise(scenes: &[SceneScores]) -> Vec<Summary> {
    let mut cats: Vec<String> = Vec::new();
    for c in CATEGORY_ORDER {
        if scenes.iter().any(|s| s.category == c) {
            cats.push(c.to_string());
        }
    }
    for s in scenes {
        if !cats.contains(&s.category) {
            cats.push(s.category.clone());
        }
    }
    let mut rows: Vec<Summary> = cats
        .iter()
        .map(|c| {
            let v: Vec<&SceneScores> = scenes.iter().filter(|s| &s.category == c).collect();
            summary_of(c, &v)
        })
        .collect();
    if cats.len() > 1 {
        rows.push(summary_of("all", &scenes.iter().collect::<Vec<_>>()));
    }
    rows
}

// ------------------------------------------------------------------------------------------ output

fn cell(v: Option<f64>, decimals: usize, csv: bool) -> String {
    // The CSV keeps more digits than the printed table.
    let decimals = if csv { decimals.max(6) } else { decimals };
    v.map_or(if csv { String::new() } else { "-".into() }, |x| {
        format!("{x:.decimals$}")
    })
}

/// The columns of a table and the CSV, with their headers.
fn columns(has_truth: bool, predicted_contacts: bool) -> Vec<&'static str> {
    let mut c = vec!["category", "scenes", "people", "found", "missed", "extra"];
    if has_truth {
        c.extend(["CD cm", "P2S cm", "CD@root cm", "P2S@root cm"]);
    }
    c.extend(["pen %", "pen mean cm", "pen max cm"]);
    if has_truth {
        c.extend(["GT pen %", "sig IoU", "seg IoU", "false contacts"]);
        if predicted_contacts {
            c.extend(["pred sig IoU", "pred seg IoU", "pred false contacts"]);
        }
        c.extend([
            "root err cm",
            "depth order %",
            "MPJPE cm",
            "PA-MPJPE cm",
            "pair dist err %",
        ]);
    }
    c
}

fn row(s: &Summary, has_truth: bool, predicted_contacts: bool, csv: bool) -> Vec<String> {
    let cell = |v: Option<f64>, d: usize| cell(v, d, csv);
    let mut r = vec![
        s.category.clone(),
        s.scenes.to_string(),
        if has_truth {
            s.truth_people.to_string()
        } else {
            "-".into()
        },
        if has_truth {
            s.matched.to_string()
        } else {
            s.predicted_people.to_string()
        },
        if has_truth {
            s.missed.to_string()
        } else {
            "-".into()
        },
        if has_truth {
            s.extra.to_string()
        } else {
            "-".into()
        },
    ];
    if has_truth {
        r.push(cell(s.chamfer_cm, 3));
        r.push(cell(s.p2s_cm, 3));
        r.push(cell(s.chamfer_root_aligned_cm, 3));
        r.push(cell(s.p2s_root_aligned_cm, 3));
    }
    r.push(cell(s.penetration_pct, 2));
    r.push(cell(s.penetration_mean_cm, 2));
    r.push(cell(s.penetration_max_cm, 2));
    if has_truth {
        r.push(cell(s.truth_penetration_pct, 2));
        let contact = |c: &Option<ContactSummary>| -> [String; 3] {
            match c {
                Some(c) => [
                    c.signature.map_or("-".into(), |x| format!("{:.3}", x.iou)),
                    c.segmentation
                        .map_or("-".into(), |x| format!("{:.3}", x.iou)),
                    format!("{}/{}", c.false_contacts, c.pairs_without_contact),
                ],
                None => ["-".into(), "-".into(), "-".into()],
            }
        };
        r.extend(contact(&s.contacts_geometric));
        if predicted_contacts {
            r.extend(contact(&s.contacts_predicted));
        }
        r.push(cell(s.root_error_cm, 2));
        r.push(cell(s.depth_order_pct, 1));
        r.push(cell(s.mpjpe_cm, 2));
        r.push(cell(s.pa_mpjpe_cm, 2));
        r.push(cell(s.pair_distance_error_pct, 1));
    }
    r
}

/// The results of one export stage.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ExportResults {
    /// The export stage's id.
    pub export: String,
    pub summaries: Vec<Summary>,
    pub scenes: Vec<SceneScores>,
}

impl ExportResults {
    fn predicted_contacts(&self) -> bool {
        self.scenes.iter().any(|s| s.contacts_predicted.is_some())
    }
}

/// The printed tables: one per export stage, a row per category.
pub fn tables(results: &[ExportResults], has_truth: bool) -> String {
    let mut out = String::new();
    for r in results {
        let pc = r.predicted_contacts();
        let head = columns(has_truth, pc);
        let rows: Vec<Vec<String>> = r
            .summaries
            .iter()
            .map(|s| row(s, has_truth, pc, false))
            .collect();
        let widths: Vec<usize> = (0..head.len())
            .map(|i| {
                rows.iter()
                    .map(|r| r[i].len())
                    .chain([head[i].len()])
                    .max()
                    .unwrap_or(0)
            })
            .collect();
        out += &format!("export `{}`:\n", r.export);
        let line = |cells: Vec<String>| -> String {
            cells
                .iter()
                .enumerate()
                .map(|(i, c)| {
                    if i == 0 {
                        format!("{c:<w$}", w = widths[i])
                    } else {
                        format!("{c:>w$}", w = widths[i])
                    }
                })
                .collect::<Vec<_>>()
                .join("  ")
                + "\n"
        };
        out += &line(head.iter().map(|s| s.to_string()).collect());
        out += &line(widths.iter().map(|w| "-".repeat(*w)).collect());
        for r in rows {
            out += &line(r);
        }
        out += "\n";
    }
    out
}

/// Everything `eval.json` holds.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Report {
    pub format: &'static str,
    pub graph: String,
    pub dataset: String,
    pub samples: usize,
    pub has_truth: bool,
    pub exports: Vec<ExportResults>,
}

/// Writes `eval.json` (everything, per scene too) and `eval.csv` (the table rows, one per export
/// stage and category) into `out`.
pub fn write_outputs(out: &Path, report: &Report) -> Result<(), EvalError> {
    std::fs::create_dir_all(out).map_err(|e| file_error(out)(e.to_string()))?;
    let json = serde_json::to_string_pretty(report).map_err(|e| file_error(out)(e.to_string()))?;
    let path = out.join("eval.json");
    troupe_geometry::io::write_bytes_atomically(&path, (json + "\n").as_bytes())
        .map_err(|e| file_error(&path)(e.to_string()))?;
    let pc = report.exports.iter().any(|r| r.predicted_contacts());
    let mut csv = String::from("export,");
    csv += &columns(report.has_truth, pc).join(",");
    csv += "\n";
    for r in &report.exports {
        for s in &r.summaries {
            csv += &format!(
                "{},{}\n",
                r.export,
                row(s, report.has_truth, pc, true).join(",")
            );
        }
    }
    let path = out.join("eval.csv");
    troupe_geometry::io::write_bytes_atomically(&path, csv.as_bytes())
        .map_err(|e| file_error(&path)(e.to_string()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matching_finds_the_best_assignment_and_leaves_extras() {
        // Similarity of ground-truth person t (rows) with prediction p (columns).
        let similarity = vec![vec![0.1, 0.8], vec![0.0, 0.2], vec![0.7, 0.0]];
        assert_eq!(match_people(&similarity, 2), vec![(0, 1, 0.8), (2, 0, 0.7)]);
        // The best total, not the best single pair first.
        let similarity = vec![vec![0.9, 0.8], vec![0.7, 0.0]];
        assert_eq!(match_people(&similarity, 2), vec![(0, 1, 0.8), (1, 0, 0.7)]);
        // Under the gate nobody is paired.
        assert!(match_people(&[vec![0.29]], 1).is_empty());
        assert!(match_people(&[], 1).is_empty());
        assert!(match_people(&[vec![], vec![]], 0).is_empty());
        // A crowd (greedy): each of 12 people finds its own prediction.
        let similarity: Vec<Vec<f64>> = (0..12)
            .map(|t| {
                (0..12)
                    .map(|p| if p == 11 - t { 0.9 } else { 0.31 })
                    .collect()
            })
            .collect();
        let m = match_people(&similarity, 12);
        assert_eq!(m.len(), 12);
        assert!(m.iter().all(|&(t, p, _)| p == 11 - t));
    }

    #[test]
    fn people_at_different_depths_are_told_apart() {
        // A near ball and a far one behind it, whose centres project 1.4 px apart; a prediction
        // of the near ball whose centre projects nearer the far one's (1.2 px against 2.6 px)
        // still pairs with the near one, compared vertex by vertex (same topology) and by
        // silhouettes (a coarser mesh).
        let camera = PinholeCamera::from_fov(128, 128, 60.0);
        let near = TriMesh::icosphere(0.25, 3).translated([0.0, 0.0, 2.0]);
        let far = TriMesh::icosphere(0.25, 3).translated([0.05, 0.0, 4.0]);
        for level in [3, 2] {
            let predicted = TriMesh::icosphere(0.27, level).translated([0.05, 0.0, 2.1]);
            let similarity =
                similarities(&camera, &[far.clone(), near.clone()], &[predicted]).unwrap();
            assert!(
                similarity[1][0] > 0.7 && similarity[0][0] < similarity[1][0] - 0.3,
                "level {level}: {similarity:?}"
            );
            assert_eq!(match_people(&similarity, 1), vec![(1, 0, similarity[1][0])]);
        }
        let s = |m: &TriMesh| silhouette(&camera, m).unwrap();
        assert_eq!(silhouette_iou(&s(&near), &s(&near)), 1.0);
        assert_eq!(silhouette_iou(&[false; 4], &[false; 4]), 0.0);
        let one = std::slice::from_ref(&near);
        let itself = similarities(&camera, one, one).unwrap();
        assert_eq!(itself, vec![vec![1.0]]);
    }

    #[test]
    fn toml_strings_are_escaped() {
        assert_eq!(toml_string("a\"b\\c"), "\"a\\\"b\\\\c\"");
    }

    #[test]
    fn pair_scores_of_equal_and_disjoint_contacts() {
        let truth = vec![ContactTruth {
            people: [0, 1],
            regions: vec![[1, 2], [3, 4]],
        }];
        let s = pair_scores(&truth, &truth, 3, "x").unwrap();
        assert_eq!(s.len(), 3);
        assert!(s[0].in_contact && s[0].predicted_contact);
        assert_eq!(s[0].signature.iou, 1.0);
        assert_eq!(s[0].segmentation.iou, 1.0);
        assert!(!s[1].in_contact && !s[1].predicted_contact);
        let other = vec![ContactTruth {
            people: [0, 1],
            regions: vec![[1, 2], [5, 6]],
        }];
        let s = pair_scores(&truth, &other, 2, "x").unwrap();
        assert!((s[0].signature.iou - 1.0 / 3.0).abs() < 1e-12);
        // segmentation: truth {1, 3 | 2, 4}, prediction {1, 5 | 2, 6}: 2 of 6.
        assert!((s[0].segmentation.iou - 2.0 / 6.0).abs() < 1e-12);
        let sum = contact_summary(s.iter());
        assert_eq!(sum.pairs_in_contact, 1);
    }
}

// ------------------------------------------------------------------------------------ whole runs

/// What [`evaluate`] runs.
#[derive(Debug, Clone)]
pub struct Evaluation {
    pub graph: PathBuf,
    pub dataset: PathBuf,
    /// Output folder: `eval.json`, `eval.csv` and the run's files under `run/`.
    pub out: PathBuf,
    pub options: EvalOptions,
    pub workers: usize,
    /// `troupe run`'s `--rerun` (`off` or `save`).
    pub rerun: String,
    /// More `--set stage.key=value` overrides of the graph.
    pub sets: Vec<String>,
    /// The 12k body model (face regions, topology check).
    pub model: PathBuf,
}

/// Runs the graph over the data set, scores every export stage and writes `eval.json` and
/// `eval.csv`; returns the report and the seconds spent running and scoring.
pub fn evaluate(e: &Evaluation, model: &BodyModel) -> Result<(Report, f64, f64), EvalError> {
    let dataset = Dataset::open(&e.dataset)?;
    let plan = GraphPlan::new(&e.graph)?;
    let run_dir = e.out.join("run");
    if run_dir.join("exports").exists() {
        std::fs::remove_dir_all(run_dir.join("exports")).map_err(|x| EvalError::File {
            path: run_dir.join("exports"),
            why: format!("cannot clear the previous run's exports: {x}"),
        })?;
    }
    eprintln!(
        "troupe eval: {} {} of {} through {} (exports: {})",
        dataset.items.len(),
        if dataset.has_truth {
            "scenes"
        } else {
            "images"
        },
        e.dataset.display(),
        e.graph.display(),
        plan.exports.join(", ")
    );
    let t0 = std::time::Instant::now();
    run_graph(&plan, &dataset, &run_dir, &e.model, &e.sets, &e.rerun)?;
    let run_s = t0.elapsed().as_secs_f64();
    let t1 = std::time::Instant::now();
    let mut exports = Vec::new();
    for id in &plan.exports {
        let frames = read_export(&export_dir(&run_dir, id))?;
        let scenes = evaluate_export(&dataset, &frames, model, &e.options, e.workers)?;
        exports.push(ExportResults {
            export: id.clone(),
            summaries: summarise(&scenes),
            scenes,
        });
    }
    let score_s = t1.elapsed().as_secs_f64();
    let report = Report {
        format: "troupe-eval/1",
        graph: e.graph.to_string_lossy().into_owned(),
        dataset: e.dataset.to_string_lossy().into_owned(),
        samples: e.options.samples,
        has_truth: dataset.has_truth,
        exports,
    };
    write_outputs(&e.out, &report)?;
    Ok((report, run_s, score_s))
}

/// Loads the body model named by an [`Evaluation`].
pub fn load_model(path: &Path) -> Result<BodyModel, EvalError> {
    BodyModel::load(path).map_err(|x| EvalError::File {
        path: path.to_path_buf(),
        why: format!(
            "cannot load the body model: {x} (run from the repository root or pass --model)"
        ),
    })
}

/// The exit status of an eval command: 0 done, 2 bad command line, 1 any other error (printed
/// once, prefixed with the command's name).
pub fn exit_code(command: &str, result: Result<(), EvalError>) -> std::process::ExitCode {
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("{command}: {e}");
            if matches!(e, EvalError::Usage(_)) {
                std::process::ExitCode::from(2)
            } else {
                std::process::ExitCode::FAILURE
            }
        }
    }
}

/// Writes to standard output, ignoring a closed pipe (`troupe eval ... | head`).
pub fn say(text: &str) {
    use std::io::Write;
    let _ = std::io::stdout().write_all(text.as_bytes());
}
