//! Sequence metrics of `troupe synth --video` data (docs/eval.md, "Sequences"): identity switches,
//! fragmentations, frame-to-frame motion error, acceleration error and root error per sequence,
//! from the per-frame matches ([`sequence_scores`] on [`Observation`]s; [`score_sequences`] reads
//! them from the scored frames).

use std::path::Path;

use crate::{Dataset, EvalError, SceneScores};

/// One ground-truth actor in one frame: whether and to what it was matched.
#[derive(Debug, Clone, PartialEq)]
pub struct Observation {
    pub frame: usize,
    /// The truth's stable actor id (`scene.json` `people[k].actor`).
    pub actor: usize,
    /// The matched prediction's exported `person_id` and the two roots (metres, world frame:
    /// both moved out of the frame's camera with the truth's `camera_from_world`); None when
    /// the actor was missed in this frame.
    pub matched: Option<Matched>,
}

/// A matched actor's prediction in one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Matched {
    pub predicted_id: u32,
    pub truth_root: [f64; 3],
    pub predicted_root: [f64; 3],
}

/// The figures of one sequence (or, for the overall row, of all of them).
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct SequenceScores {
    pub name: String,
    pub frames: usize,
    pub actors: usize,
    /// Actor-frames in the truth, and matched ones.
    pub truth_observations: usize,
    pub matched_observations: usize,
    /// MOT identity switches: a truth actor matched to another `person_id` than at its previous
    /// matched frame.
    pub id_switches: usize,
    /// MOT fragmentations: a truth actor's matched run interrupted (present but unmatched) and
    /// taken up again later.
    pub fragmentations: usize,
    /// Median over consecutive matched frame pairs of |Δ predicted root − Δ true root| (cm).
    pub motion_error_cm: Option<f64>,
    pub motion_pairs: usize,
    /// Mean over matched frame triples of |a_pred − a_true|, a the root's second difference
    /// (cm / frame²).
    pub acceleration_error_cm: Option<f64>,
    pub acceleration_triples: usize,
    /// Mean distance of predicted and true roots over matched actor-frames (cm).
    pub root_error_cm: Option<f64>,
}

fn dist_cm(a: [f64; 3], b: [f64; 3]) -> f64 {
    100.0 * ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn median(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    })
}

/// The per-actor raw figures: switches, fragmentations, motion and acceleration errors, root errors.
struct Raw {
    switches: usize,
    fragmentations: usize,
    motion: Vec<f64>,
    acceleration: Vec<f64>,
    root: Vec<f64>,
    truth: usize,
    matched: usize,
}

fn raw(observations: &[Observation]) -> Raw {
    let mut r = Raw {
        switches: 0,
        fragmentations: 0,
        motion: Vec::new(),
        acceleration: Vec::new(),
        root: Vec::new(),
        truth: observations.len(),
        matched: 0,
    };
    let mut actors: Vec<usize> = observations.iter().map(|o| o.actor).collect();
    actors.sort_unstable();
    actors.dedup();
    for a in actors {
        let mut obs: Vec<&Observation> = observations.iter().filter(|o| o.actor == a).collect();
        obs.sort_by_key(|o| o.frame);
        let mut last_id: Option<u32> = None;
        let mut interrupted = false;
        let mut was_matched = false;
        for o in &obs {
            match &o.matched {
                Some(m) => {
                    r.matched += 1;
                    r.root.push(dist_cm(m.predicted_root, m.truth_root));
                    if last_id.is_some_and(|id| id != m.predicted_id) {
                        r.switches += 1;
                    }
                    if interrupted {
                        r.fragmentations += 1;
                        interrupted = false;
                    }
                    last_id = Some(m.predicted_id);
                    was_matched = true;
                }
                None => {
                    if was_matched {
                        interrupted = true;
                    }
                }
            }
        }
        // Differences only across frames that follow each other, both (all three) matched.
        let matched_at = |f: usize| -> Option<&Matched> {
            obs.iter()
                .find(|o| o.frame == f)
                .and_then(|o| o.matched.as_ref())
        };
        for o in &obs {
            let f = o.frame;
            let (Some(m0), Some(m1)) = (o.matched.as_ref(), matched_at(f + 1)) else {
                continue;
            };
            let dp = sub(m1.predicted_root, m0.predicted_root);
            let dt = sub(m1.truth_root, m0.truth_root);
            r.motion.push(dist_cm(dp, dt));
            if let Some(m2) = matched_at(f + 2) {
                let ap = sub(sub(m2.predicted_root, m1.predicted_root), dp);
                let at = sub(sub(m2.truth_root, m1.truth_root), dt);
                r.acceleration.push(dist_cm(ap, at));
            }
        }
    }
    r
}

/// The figures of one sequence of `frames` frames from its observations (every truth actor in
/// every frame it is in the truth, matched or not).
pub fn sequence_scores(name: &str, frames: usize, observations: &[Observation]) -> SequenceScores {
    let mut actors: Vec<usize> = observations.iter().map(|o| o.actor).collect();
    actors.sort_unstable();
    actors.dedup();
    finish(name, frames, actors.len(), vec![raw(observations)])
}

fn finish(name: &str, frames: usize, actors: usize, raws: Vec<Raw>) -> SequenceScores {
    let mean = |v: &[f64]| (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64);
    let motion: Vec<f64> = raws.iter().flat_map(|r| r.motion.clone()).collect();
    let acceleration: Vec<f64> = raws.iter().flat_map(|r| r.acceleration.clone()).collect();
    let root: Vec<f64> = raws.iter().flat_map(|r| r.root.clone()).collect();
    SequenceScores {
        name: name.into(),
        frames,
        actors,
        truth_observations: raws.iter().map(|r| r.truth).sum(),
        matched_observations: raws.iter().map(|r| r.matched).sum(),
        id_switches: raws.iter().map(|r| r.switches).sum(),
        fragmentations: raws.iter().map(|r| r.fragmentations).sum(),
        motion_pairs: motion.len(),
        motion_error_cm: median(motion),
        acceleration_triples: acceleration.len(),
        acceleration_error_cm: mean(&acceleration),
        root_error_cm: mean(&root),
    }
}

/// One sequence's scores per sequence, then the overall row `all` (medians and means over every
/// sequence's pairs, triples and matches; counts summed).
pub fn overall(per_sequence: &[(usize, usize, Vec<Observation>)]) -> SequenceScores {
    let raws: Vec<Raw> = per_sequence.iter().map(|(_, _, o)| raw(o)).collect();
    finish(
        "all",
        per_sequence.iter().map(|s| s.0).sum(),
        per_sequence.iter().map(|s| s.1).sum(),
        raws,
    )
}

/// Actor ids and the world-to-camera transform of a `troupe synth --video` frame.
fn frame_truth(scene_dir: &Path) -> Result<(Vec<usize>, [[f64; 4]; 4]), EvalError> {
    let path = scene_dir.join("scene.json");
    let fail = |why: String| EvalError::File {
        path: path.clone(),
        why,
    };
    let text = std::fs::read_to_string(&path).map_err(|e| fail(e.to_string()))?;
    let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| fail(e.to_string()))?;
    let actors = v["people"]
        .as_array()
        .map(|p| {
            p.iter()
                .enumerate()
                .map(|(k, p)| p["actor"].as_u64().map_or(k, |a| a as usize))
                .collect()
        })
        .unwrap_or_default();
    let m: [[f64; 4]; 4] = serde_json::from_value(v["camera"]["camera_from_world"].clone())
        .map_err(|e| fail(format!("camera.camera_from_world: {e}")))?;
    Ok((actors, m))
}

/// A camera-frame point moved into the world: `R^T (p - t)`.
fn to_world(m: &[[f64; 4]; 4], p: [f32; 3]) -> [f64; 3] {
    let d = [0, 1, 2].map(|i| p[i] as f64 - m[i][3]);
    [0, 1, 2].map(|j| (0..3).map(|i| m[i][j] * d[i]).sum())
}

/// The observations of every sequence of `dataset` from its scored frames (`scenes`, in item
/// order), and each sequence's scores; the overall row last. Empty without sequences.
pub fn score_sequences(
    dataset: &Dataset,
    scenes: &[SceneScores],
) -> Result<Vec<SequenceScores>, EvalError> {
    let mut out = Vec::new();
    let mut all = Vec::new();
    for s in &dataset.sequences {
        let mut obs = Vec::new();
        let mut actor_set = Vec::new();
        for (frame, i) in s.items.clone().enumerate() {
            let Some(dir) = &dataset.items[i].scene else {
                continue;
            };
            let (actors, m) = frame_truth(dir)?;
            let scored = &scenes[i];
            for (k, &a) in actors.iter().enumerate() {
                if !actor_set.contains(&a) {
                    actor_set.push(a);
                }
                let matched = scored
                    .matched
                    .iter()
                    .find(|p| p.truth == k)
                    .map(|p| Matched {
                        predicted_id: p.predicted_id,
                        truth_root: to_world(&m, p.truth_root_m),
                        predicted_root: to_world(&m, p.predicted_root_m),
                    });
                obs.push(Observation {
                    frame,
                    actor: a,
                    matched,
                });
            }
        }
        let frames = s.items.len();
        out.push(sequence_scores(&s.name, frames, &obs));
        all.push((frames, actor_set.len(), obs));
    }
    if !out.is_empty() {
        out.push(overall(&all));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An actor walking along x at 2 cm per frame, predicted `offset` away, with ids `ids`.
    fn walk(actor: usize, ids: &[u32], offset: [f64; 3]) -> Vec<Observation> {
        ids.iter()
            .enumerate()
            .map(|(f, &id)| {
                let t = [0.02 * f as f64, actor as f64, 0.9];
                Observation {
                    frame: f,
                    actor,
                    matched: Some(Matched {
                        predicted_id: id,
                        truth_root: t,
                        predicted_root: [t[0] + offset[0], t[1] + offset[1], t[2] + offset[2]],
                    }),
                }
            })
            .collect()
    }

    #[test]
    fn a_swap_in_the_middle_is_two_switches_and_an_offset_no_motion_error() {
        // two actors, ids swapped from frame 5 on: each actor switches once
        let mut obs = walk(0, &[7, 7, 7, 7, 7, 9, 9, 9, 9, 9], [0.1, 0.0, 0.0]);
        obs.extend(walk(1, &[9, 9, 9, 9, 9, 7, 7, 7, 7, 7], [0.0, 0.0, -0.3]));
        let s = sequence_scores("s", 10, &obs);
        assert_eq!(s.id_switches, 2);
        assert_eq!(s.fragmentations, 0);
        assert_eq!(s.actors, 2);
        assert_eq!((s.truth_observations, s.matched_observations), (20, 20));
        assert_eq!(s.motion_pairs, 18);
        assert_eq!(s.acceleration_triples, 16);
        // a constant offset: no motion or acceleration error, the root error is the offset
        assert!(s.motion_error_cm.unwrap() < 1e-9);
        assert!(s.acceleration_error_cm.unwrap() < 1e-9);
        assert!((s.root_error_cm.unwrap() - 20.0).abs() < 1e-9);
        // per-frame indices that swap back and forth: a switch at every change
        let s = sequence_scores("s", 4, &walk(0, &[0, 1, 0, 1], [0.0; 3]));
        assert_eq!(s.id_switches, 3);
    }

    #[test]
    fn jitter_and_gaps() {
        // the prediction jumps +1 cm, -1 cm in x on alternate frames
        let mut obs = walk(0, &[1; 6], [0.0; 3]);
        for (f, o) in obs.iter_mut().enumerate() {
            if let Some(m) = &mut o.matched {
                m.predicted_root[0] += if f % 2 == 0 { 0.01 } else { -0.01 };
            }
        }
        let s = sequence_scores("j", 6, &obs);
        assert!((s.motion_error_cm.unwrap() - 2.0).abs() < 1e-9);
        assert!((s.acceleration_error_cm.unwrap() - 4.0).abs() < 1e-9);
        // missed in frame 2 (present, unmatched), then found again with the same id: one
        // fragmentation, no switch; differences only across consecutive matched frames
        let mut obs = walk(0, &[3; 6], [0.0; 3]);
        obs[2].matched = None;
        let s = sequence_scores("g", 6, &obs);
        assert_eq!((s.id_switches, s.fragmentations), (0, 1));
        assert_eq!(s.motion_pairs, 3); // 0-1, 3-4, 4-5
        assert_eq!(s.acceleration_triples, 1); // 3-4-5
                                               // the overall row pools both sequences
        let all = overall(&[
            (6, 1, obs.clone()),
            (6, 1, walk(1, &[1, 2, 2, 2, 2, 2], [0.0; 3])),
        ]);
        assert_eq!(
            (all.id_switches, all.fragmentations, all.frames),
            (1, 1, 12)
        );
    }

    #[test]
    fn camera_frame_roots_are_moved_into_the_world() {
        // a camera turned a half turn about x and 2 m away: world = R^T (p - t)
        let m = [
            [1.0, 0.0, 0.0, 0.0],
            [0.0, -1.0, 0.0, 0.0],
            [0.0, 0.0, -1.0, 2.0],
            [0.0, 0.0, 0.0, 1.0],
        ];
        let w = to_world(&m, [0.5, 1.0, 3.0]);
        assert!(
            (w[0] - 0.5).abs() < 1e-6 && (w[1] + 1.0).abs() < 1e-6 && (w[2] + 1.0).abs() < 1e-6
        );
    }
}
