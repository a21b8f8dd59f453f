//! The figures of one item against one export stage ([`SceneScores`], [`evaluate_item`]) and of a
//! whole data set ([`evaluate_export`]).

use std::collections::BTreeMap;

use troupe_body::{BodyModel, COCO17_FROM_ANNY};
use troupe_geometry::metrics::{self, BinaryScores, Penetration, SamplingOptions};
use troupe_geometry::TriMesh;
use troupe_synth::truth::{region_contacts, SceneTruth};

use crate::contact_scores::{exported_contacts, in_truth_indices, pair_scores};
use crate::{
    joints, match_people, similarities, Dataset, EvalError, Item, PredictedFrame, PredictedPerson,
};

/// Contact scores of one pair of ground-truth people.
#[derive(Debug, Clone, serde::Serialize)]
pub struct PairScores {
    /// Ground-truth people.
    pub people: [usize; 2],
    /// Whether the pair touches in the ground truth.
    pub in_contact: bool,
    /// Whether the prediction says it touches.
    pub predicted_contact: bool,
    /// Whether both people were found (matched to a prediction).
    pub both_found: bool,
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
    /// Their similarity ([`similarities`](crate::similarities)).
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
    /// Whether the ground-truth person wears a loose garment (the `loose` row of the tables).
    pub loose: bool,
    /// Whether the prediction was scored against the clothed truth (a clothed mesh, or
    /// `--truth clothed`).
    pub against_clothed_truth: bool,
    /// The two roots (metres, camera frame, OpenCV axes): for the sequence metrics.
    pub truth_root_m: [f32; 3],
    pub predicted_root_m: [f32; 3],
}

/// Penetration of one person (share in %, depths in cm).
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct PenetrationScores {
    pub share_pct: f64,
    /// Share of vertices more than 5 mm inside another person (%).
    pub deep_share_pct: f64,
    pub mean_depth_cm: f64,
    pub max_depth_cm: f64,
}

impl From<Penetration> for PenetrationScores {
    fn from(p: Penetration) -> Self {
        Self {
            share_pct: 100.0 * p.share_inside,
            deep_share_pct: 100.0 * p.share_deep,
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

/// How to score.
#[derive(Debug, Clone, Copy)]
pub struct EvalOptions {
    pub samples: usize,
    pub seed: u64,
    /// Score every prediction, body or clothed, against the clothed truth (`--truth clothed`);
    /// false: a body against the body truth, a clothed mesh against the clothed truth.
    pub clothed_truth: bool,
}

impl Default for EvalOptions {
    fn default() -> Self {
        Self {
            samples: metrics::DEFAULT_SAMPLES,
            seed: 0,
            clothed_truth: false,
        }
    }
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
        return Ok(image_scores(name, frame.is_some(), predicted, penetration));
    };
    let truth = SceneTruth::load(scene_dir)?;
    let c = Comparison::new(&name, &truth, predicted, &pred_meshes, model)?;
    let sampling = SamplingOptions {
        samples: options.samples,
        seed: options.seed,
    };
    let mut matched = Vec::new();
    for &m in &c.matches {
        matched.push(c.person_scores(m, model, &sampling, options.clothed_truth)?);
    }
    let (missed, extra) = c.unmatched();
    let (correct, pairs, pair_distance_errors_pct) = c.pairwise();
    let truth_refs: Vec<&TriMesh> = c.truth_bodies.iter().collect();
    let truth_penetration = penetration_of(&truth_refs, &name)?;
    let contacts = c.contacts(frame)?;
    Ok(SceneScores {
        name,
        category: truth.category.clone(),
        exported: frame.is_some(),
        truth_people: truth.people.len(),
        predicted_people: predicted.len(),
        matched,
        missed,
        extra,
        penetration,
        truth_penetration,
        depth_order_correct: correct,
        depth_order_pairs: pairs,
        pair_distance_errors_pct,
        contacts_geometric: contacts.geometric,
        contacts_predicted: contacts.predicted,
        truth_contacts_as_written: contacts.truth_as_written,
    })
}

/// The figures of an item without ground truth (a plain image): the people found and their
/// penetration.
fn image_scores(
    name: String,
    exported: bool,
    predicted: &[PredictedPerson],
    penetration: Vec<PenetrationScores>,
) -> SceneScores {
    SceneScores {
        name,
        category: "images".into(),
        exported,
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
    }
}

/// One item's ground truth and predictions, in the camera frame, and who matches whom.
struct Comparison<'a> {
    /// The item's name (for errors).
    scene: &'a str,
    truth: &'a SceneTruth,
    truth_bodies: Vec<TriMesh>,
    truth_roots: Vec<[f32; 3]>,
    predicted: &'a [PredictedPerson],
    /// The predicted meshes, with the body model's face regions where they have its topology.
    pred_meshes: &'a [TriMesh],
    /// The exported root joints, else the meshes' mean vertices.
    pred_roots: Vec<[f32; 3]>,
    /// (truth, predicted, similarity) triples of [`match_people`].
    matches: Vec<(usize, usize, f64)>,
}

/// Contact scores of one item ([`SceneScores`]'s fields of the same names).
struct ContactFigures {
    geometric: Vec<PairScores>,
    predicted: Option<Vec<PairScores>>,
    truth_as_written: bool,
}

impl<'a> Comparison<'a> {
    /// Puts the truth's bodies into the camera frame and matches the predicted people to them.
    fn new(
        scene: &'a str,
        truth: &'a SceneTruth,
        predicted: &'a [PredictedPerson],
        pred_meshes: &'a [TriMesh],
        model: &BodyModel,
    ) -> Result<Self, EvalError> {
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
            similarities(&truth.camera, &truth_bodies, pred_meshes).map_err(|why| {
                EvalError::Metric {
                    scene: scene.to_string(),
                    why,
                }
            })?;
        let matches = match_people(&similarity, predicted.len());
        Ok(Self {
            scene,
            truth,
            truth_bodies,
            truth_roots,
            predicted,
            pred_meshes,
            pred_roots,
            matches,
        })
    }

    /// A metric of this item failed: `what: e`.
    fn metric(&self, what: &str, e: String) -> EvalError {
        EvalError::Metric {
            scene: self.scene.to_string(),
            why: format!("{what}: {e}"),
        }
    }

    /// The figures of matched ground-truth person `t` and prediction `p`.
    fn person_scores(
        &self,
        (t, p, match_similarity): (usize, usize, f64),
        model: &BodyModel,
        sampling: &SamplingOptions,
        clothed_truth: bool,
    ) -> Result<PersonScores, EvalError> {
        let (truth_roots, pred_roots) = (&self.truth_roots, &self.pred_roots);
        let project = |q: &[f32; 3]| self.truth.camera.project([q[0], q[1], q[2].max(1e-3)]);
        let [a, b] = [project(&truth_roots[t]), project(&pred_roots[p])];
        let px = ((a[0] - b[0]) as f64).hypot((a[1] - b[1]) as f64);
        let kind = self.predicted[p].kind.clone();
        let against_clothed_truth = kind == "clothed" || clothed_truth;
        let gt = if against_clothed_truth {
            self.truth.clothed_mesh_camera(t)?
        } else {
            self.truth_bodies[t].clone()
        };
        let c = metrics::chamfer_cm(&self.pred_meshes[p], &gt, sampling)
            .map_err(|e| self.metric(&format!("person {t}"), e.to_string()))?;
        let shift: [f32; 3] = std::array::from_fn(|k| truth_roots[t][k] - pred_roots[p][k]);
        let aligned = metrics::chamfer_cm(&self.pred_meshes[p].translated(shift), &gt, sampling)
            .map_err(|e| self.metric(&format!("person {t}"), e.to_string()))?;
        let root = metrics::root_position_errors_cm(&[pred_roots[p]], &[truth_roots[t]])
            .map_err(|e| self.metric("root", e.to_string()))?[0];
        let (mpjpe_cm, pa_mpjpe_cm) = self.keypoint_errors(t, p, model)?;
        Ok(PersonScores {
            truth: t,
            predicted_id: self.predicted[p].person_id,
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
            loose: self.truth.people[t].loose,
            against_clothed_truth,
            truth_root_m: truth_roots[t],
            predicted_root_m: pred_roots[p],
        })
    }

    /// MPJPE and PA-MPJPE (cm) of prediction `p`'s exported keypoints against ground-truth
    /// person `t`'s 17 COCO joints (from the body model); `None` when the export has none.
    fn keypoint_errors(
        &self,
        t: usize,
        p: usize,
        model: &BodyModel,
    ) -> Result<(Option<f64>, Option<f64>), EvalError> {
        let Some(k) = &self.predicted[p].keypoints else {
            return Ok((None, None));
        };
        let all = model
            .keypoints(&self.truth.people[t].params_camera)
            .map_err(|e| self.metric(&format!("keypoints of person {t}"), e.to_string()))?;
        let truth_joints: Vec<[f32; 3]> = COCO17_FROM_ANNY
            .iter()
            .filter_map(|&j| all.get(j).map(|q| q.map(|v| v as f32)))
            .collect();
        if k.len() != truth_joints.len() || k.len() != COCO17_FROM_ANNY.len() {
            return Err(self.metric(
                &format!("keypoints of person {t}"),
                format!(
                    "the export has {} per person, the truth {} (COCO-17)",
                    k.len(),
                    truth_joints.len()
                ),
            ));
        }
        Ok((
            joints::mpjpe_cm(k, &truth_joints),
            joints::pa_mpjpe_cm(k, &truth_joints),
        ))
    }

    /// Ground-truth people without a prediction, and predicted people (ids) without a
    /// ground-truth person.
    fn unmatched(&self) -> (Vec<usize>, Vec<u32>) {
        let matches = &self.matches;
        let missed: Vec<usize> = (0..self.truth.people.len())
            .filter(|t| !matches.iter().any(|m| m.0 == *t))
            .collect();
        let extra: Vec<u32> = (0..self.predicted.len())
            .filter(|p| !matches.iter().any(|m| m.1 == *p))
            .map(|p| self.predicted[p].person_id)
            .collect();
        (missed, extra)
    }

    /// Over pairs of matched people: those whose depth order (root depth) is right and those
    /// counted, as metrics::depth_order_accuracy counts; and each pair's root distance error (%).
    fn pairwise(&self) -> (usize, usize, Vec<f64>) {
        let (matches, truth_roots, pred_roots) =
            (&self.matches, &self.truth_roots, &self.pred_roots);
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
        (correct, pairs, pair_distance_errors_pct)
    }

    /// Contact scores of every ground-truth pair, from the predicted meshes' geometric contacts
    /// and from the exported Contacts message, when `frame` has one.
    fn contacts(&self, frame: Option<&PredictedFrame>) -> Result<ContactFigures, EvalError> {
        let n = self.truth.people.len();
        let pred_refs: Vec<&TriMesh> = self.pred_meshes.iter().collect();
        let truth_refs: Vec<&TriMesh> = self.truth_bodies.iter().collect();
        // Geometric contacts of the predicted meshes (in ground-truth indices below).
        let geometric =
            if self.pred_meshes.len() >= 2 && self.pred_meshes.iter().all(|m| m.labels.is_some()) {
                region_contacts(&pred_refs, self.truth.contact_distance_m)
                    .map_err(|e| self.metric("contacts", e.to_string()))?
            } else {
                Vec::new()
            };
        // The truth's contacts recomputed on its bodies in the camera frame, where the predictions
        // are (see SceneTruth::camera_frame_contacts).
        let truth_contacts = region_contacts(&truth_refs, self.truth.contact_distance_m)
            .map_err(|e| self.metric("contacts", e.to_string()))?;
        let found: Vec<bool> = (0..n)
            .map(|t| self.matches.iter().any(|m| m.0 == t))
            .collect();
        let geometric = pair_scores(
            &truth_contacts,
            &in_truth_indices(geometric, &self.matches),
            &found,
            self.scene,
        )?;
        let predicted = match frame.and_then(|f| f.contacts.as_ref()) {
            None => None,
            Some(list) => {
                let exported = exported_contacts(list, self.predicted);
                Some(pair_scores(
                    &truth_contacts,
                    &in_truth_indices(exported, &self.matches),
                    &found,
                    self.scene,
                )?)
            }
        };
        Ok(ContactFigures {
            geometric,
            predicted,
            truth_as_written: truth_contacts == self.truth.contacts,
        })
    }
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
                if troupe_graph::signal::stop_requested() {
                    return;
                }
                let frame = frames.get(item.image.to_string_lossy().as_ref());
                let r = evaluate_item(item, frame, model, options);
                if let Ok(mut slot) = results[i].lock() {
                    *slot = Some(r);
                }
            });
        }
    });
    if troupe_graph::signal::stop_requested() {
        return Err(EvalError::Stopped("scoring was left unfinished".into()));
    }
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
