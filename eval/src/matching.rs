//! Which predicted person is which ground-truth person: image similarity ([`similarities`]:
//! vertex by vertex for the body model's topology, silhouette IoU otherwise) and the best
//! assignment ([`match_people`]).

use troupe_geometry::raster::{self, PinholeCamera};
use troupe_geometry::TriMesh;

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
}
