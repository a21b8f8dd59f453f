//! The evaluation metrics of the method (`docs/method.md`, "Metrics").
//!
//! - **Surface distances** in cm: [`sample_surface`] draws area-weighted points (seeded,
//!   deterministic; [`DEFAULT_SAMPLES`] = 10,000 by default); [`p2s_cm`] is the mean distance
//!   from points on the predicted surface to the ground-truth *surface*; [`chamfer_cm`] is the
//!   mean of that and the reverse direction.
//! - **Penetration** ([`penetration`]): per person, the share of its vertices inside another
//!   person's closed mesh, and the mean and max depth of those vertices in cm.
//! - **Contact** ([`binary_scores`] and the size-checked [`contact_signature_scores`] (75×75)
//!   and [`contact_segmentation_scores`] (75 regions)): IoU, precision, recall and F1 of binary
//!   masks.
//! - **Scene coherence**: [`root_position_errors_cm`] and [`depth_order_accuracy`].
//!
//! Sums are accumulated in f64.

use nalgebra::Vector3;

use crate::mesh::{MeshError, TriMesh};
use crate::parallel::par_map;
use crate::sdf::{self, MeshSdf, SdfError};
use crate::REGION_COUNT;

/// Number of surface samples used for P2S and Chamfer distance unless told otherwise.
pub const DEFAULT_SAMPLES: usize = 10_000;

/// Why a metric could not be computed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MetricsError {
    /// One of the meshes is unusable.
    #[error("{which} mesh: {source}")]
    InvalidMesh {
        /// Which input (`"predicted"`, `"ground-truth"`, `"person 2"`, ...).
        which: String,
        /// What is wrong with it.
        #[source]
        source: MeshError,
    },
    /// A mesh has no area to sample points from.
    #[error("{which} mesh has no surface area to sample points from")]
    NoSurface {
        /// Which input.
        which: String,
    },
    /// Two inputs that must match in size do not.
    #[error(
        "{what}: prediction has {predicted} entries, ground truth {ground_truth}; they must match"
    )]
    LengthMismatch {
        /// What was compared.
        what: &'static str,
        /// Predicted length.
        predicted: usize,
        /// Ground-truth length.
        ground_truth: usize,
    },
    /// An input has the wrong size.
    #[error("{what} must have {expected} entries, got {got}")]
    WrongSize {
        /// What was given.
        what: &'static str,
        /// The required length.
        expected: usize,
        /// The given length.
        got: usize,
    },
    /// Building a distance query failed.
    #[error("{which} mesh: {source}")]
    Sdf {
        /// Which input.
        which: String,
        /// The error.
        #[source]
        source: SdfError,
    },
}

fn sdf_error(which: &str) -> impl Fn(SdfError) -> MetricsError + '_ {
    move |source| match source {
        SdfError::InvalidMesh(source) => MetricsError::InvalidMesh {
            which: which.to_owned(),
            source,
        },
        source => MetricsError::Sdf {
            which: which.to_owned(),
            source,
        },
    }
}

/// How surfaces are sampled for [`p2s_cm`] and [`chamfer_cm`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SamplingOptions {
    /// Points per surface.
    pub samples: usize,
    /// Seed of the generator; the same seed gives the same points.
    pub seed: u64,
}

impl Default for SamplingOptions {
    fn default() -> Self {
        Self {
            samples: DEFAULT_SAMPLES,
            seed: 0,
        }
    }
}

/// SplitMix64: small, fast, deterministic on every platform.
struct SplitMix64(u64);

impl SplitMix64 {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }
}

/// `count` points uniformly distributed over the surface of `mesh` (triangles chosen with
/// probability proportional to their area, then a uniform point in the triangle), the same for
/// the same `seed`.
pub fn sample_surface(
    mesh: &TriMesh,
    count: usize,
    seed: u64,
) -> Result<Vec<[f32; 3]>, MetricsError> {
    sample_named(mesh, count, seed, "sampled")
}

fn sample_named(
    mesh: &TriMesh,
    count: usize,
    seed: u64,
    which: &str,
) -> Result<Vec<[f32; 3]>, MetricsError> {
    mesh.validate()
        .map_err(|source| MetricsError::InvalidMesh {
            which: which.to_owned(),
            source,
        })?;
    let mut cumulative = Vec::with_capacity(mesh.triangles.len());
    let mut total = 0.0f64;
    for a in mesh.triangle_areas() {
        total += a as f64;
        cumulative.push(total);
    }
    if total.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
        return Err(MetricsError::NoSurface {
            which: which.to_owned(),
        });
    }
    let mut rng = SplitMix64(seed);
    let mut points = Vec::with_capacity(count);
    for _ in 0..count {
        let r = rng.next_f64() * total;
        let t = cumulative
            .partition_point(|&c| c <= r)
            .min(cumulative.len() - 1);
        let [a, b, c] = mesh.corners(t);
        let s = rng.next_f64().sqrt();
        let v = rng.next_f64();
        let (wa, wb, wc) = ((1.0 - s) as f32, (s * (1.0 - v)) as f32, (s * v) as f32);
        points.push((a * wa + b * wb + c * wc).into());
    }
    Ok(points)
}

/// The point of triangle `tri` closest to `p` (exact, handles all Voronoi regions and
/// degenerate triangles).
pub fn closest_point_on_triangle(p: [f32; 3], tri: [[f32; 3]; 3]) -> [f32; 3] {
    // Ericson, Real-Time Collision Detection, 5.1.5, in f64 for robustness.
    let v = |x: [f32; 3]| Vector3::new(x[0] as f64, x[1] as f64, x[2] as f64);
    let (p, a, b, c) = (v(p), v(tri[0]), v(tri[1]), v(tri[2]));
    let out = |x: Vector3<f64>| [x.x as f32, x.y as f32, x.z as f32];
    let ab = b - a;
    let ac = c - a;
    let ap = p - a;
    let d1 = ab.dot(&ap);
    let d2 = ac.dot(&ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return out(a);
    }
    let bp = p - b;
    let d3 = ab.dot(&bp);
    let d4 = ac.dot(&bp);
    if d3 >= 0.0 && d4 <= d3 {
        return out(b);
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let t = d1 / (d1 - d3);
        return out(a + ab * t);
    }
    let cp = p - c;
    let d5 = ab.dot(&cp);
    let d6 = ac.dot(&cp);
    if d6 >= 0.0 && d5 <= d6 {
        return out(c);
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let t = d2 / (d2 - d6);
        return out(a + ac * t);
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        let t = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        return out(b + (c - b) * t);
    }
    let denom = va + vb + vc;
    if denom.abs() < f64::MIN_POSITIVE {
        // Degenerate (collinear) triangle: the best of its three edges.
        let seg = |s: Vector3<f64>, e: Vector3<f64>| {
            let d = e - s;
            let len2 = d.norm_squared();
            let t = if len2 > 0.0 {
                ((p - s).dot(&d) / len2).clamp(0.0, 1.0)
            } else {
                0.0
            };
            s + d * t
        };
        let candidates = [seg(a, b), seg(b, c), seg(c, a)];
        let best = candidates
            .iter()
            .copied()
            .min_by(|x, y| (x - p).norm_squared().total_cmp(&(y - p).norm_squared()))
            .unwrap_or(a);
        return out(best);
    }
    let v = vb / denom;
    let w = vc / denom;
    out(a + ab * v + ac * w)
}

/// Euclidean distance from `p` to triangle `tri`, in the units of the input.
pub fn point_triangle_distance(p: [f32; 3], tri: [[f32; 3]; 3]) -> f32 {
    let q = closest_point_on_triangle(p, tri);
    let d = [p[0] - q[0], p[1] - q[1], p[2] - q[2]];
    (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt()
}

/// Mean distance in cm from `points` to the surface of `surface` (any mesh, open or closed).
pub fn mean_distance_to_surface_cm(
    points: &[[f32; 3]],
    surface: &TriMesh,
) -> Result<f64, MetricsError> {
    mean_distance_named(points, surface, "surface")
}

fn mean_distance_named(
    points: &[[f32; 3]],
    surface: &TriMesh,
    which: &str,
) -> Result<f64, MetricsError> {
    let mesh = sdf::parry_mesh(surface, false).map_err(sdf_error(which))?;
    if points.is_empty() {
        return Ok(0.0);
    }
    let distances = par_map(points, |&p| sdf::unsigned_distance(&mesh, p));
    let sum: f64 = distances.iter().map(|&d| d as f64).sum();
    Ok(100.0 * sum / points.len() as f64)
}

/// Point-to-surface distance in cm: the mean distance from points sampled on `predicted` to
/// the surface of `ground_truth`.
pub fn p2s_cm(
    predicted: &TriMesh,
    ground_truth: &TriMesh,
    options: &SamplingOptions,
) -> Result<f64, MetricsError> {
    let points = sample_named(predicted, options.samples, options.seed, "predicted")?;
    mean_distance_named(&points, ground_truth, "ground-truth")
}

/// Both directions of the surface distance and their mean, in cm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Chamfer {
    /// Predicted → ground truth ([`p2s_cm`]).
    pub p2s_cm: f64,
    /// Ground truth → predicted.
    pub s2p_cm: f64,
    /// Chamfer distance: the mean of the two.
    pub chamfer_cm: f64,
}

/// Chamfer distance in cm: the mean of P2S in both directions, each from
/// `options.samples` points (the ground-truth samples use `options.seed + 1`).
pub fn chamfer_cm(
    predicted: &TriMesh,
    ground_truth: &TriMesh,
    options: &SamplingOptions,
) -> Result<Chamfer, MetricsError> {
    let p2s = p2s_cm(predicted, ground_truth, options)?;
    let gt_points = sample_named(
        ground_truth,
        options.samples,
        options.seed.wrapping_add(1),
        "ground-truth",
    )?;
    let s2p = mean_distance_named(&gt_points, predicted, "predicted")?;
    Ok(Chamfer {
        p2s_cm: p2s,
        s2p_cm: s2p,
        chamfer_cm: 0.5 * (p2s + s2p),
    })
}

/// Interpenetration of one person with all the others.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Penetration {
    /// Number of this person's vertices inside at least one other person's mesh.
    pub vertices_inside: usize,
    /// That number over this person's vertex count (0..1).
    pub share_inside: f64,
    /// The share of this person's vertices more than [`DEEP_PENETRATION_M`] inside (0..1).
    pub share_deep: f64,
    /// Mean depth of those vertices in cm (0 when none); a vertex inside several others counts
    /// with its largest depth.
    pub mean_depth_cm: f64,
    /// Largest depth in cm (0 when none).
    pub max_depth_cm: f64,
}

/// Depth beyond which a vertex counts in [`Penetration::share_deep`]: 5 mm, the tolerance of the
/// clothed-surface goal (issue 14).
pub const DEEP_PENETRATION_M: f32 = 0.005;

/// Per person, how much of it lies inside the other people's meshes, which must be closed and
/// outward-wound (see [`TriMesh::is_closed`]).
pub fn penetration(people: &[&TriMesh]) -> Result<Vec<Penetration>, MetricsError> {
    let mut sdfs = Vec::with_capacity(people.len());
    for (i, mesh) in people.iter().enumerate() {
        sdfs.push(MeshSdf::new(mesh).map_err(sdf_error(&format!("person {i}")))?);
    }
    let mut out = Vec::with_capacity(people.len());
    for (i, mesh) in people.iter().enumerate() {
        // Deepest penetration of each vertex over all other people (0 = outside all).
        let mut depth = vec![0.0f32; mesh.positions.len()];
        for (j, other) in sdfs.iter().enumerate() {
            if i == j {
                continue;
            }
            for (v, d) in other.points_inside(&mesh.positions) {
                depth[v] = depth[v].max(d);
            }
        }
        let inside: Vec<f64> = depth
            .iter()
            .filter(|&&d| d > 0.0)
            .map(|&d| d as f64)
            .collect();
        let n = inside.len();
        let deep = depth.iter().filter(|&&d| d > DEEP_PENETRATION_M).count();
        let share = |k: usize| {
            if mesh.positions.is_empty() {
                0.0
            } else {
                k as f64 / mesh.positions.len() as f64
            }
        };
        out.push(Penetration {
            vertices_inside: n,
            share_inside: share(n),
            share_deep: share(deep),
            mean_depth_cm: if n == 0 {
                0.0
            } else {
                100.0 * inside.iter().sum::<f64>() / n as f64
            },
            max_depth_cm: 100.0 * inside.iter().copied().fold(0.0, f64::max),
        });
    }
    Ok(out)
}

/// IoU, precision, recall and F1 of a predicted binary mask against ground truth.
///
/// Empty cases: a ratio whose denominator is zero is 1 when both masks are empty and 0
/// otherwise (predicting nothing where there is contact gives precision 0, recall 0).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BinaryScores {
    /// |P ∩ G| / |P ∪ G|.
    pub iou: f64,
    /// |P ∩ G| / |P|.
    pub precision: f64,
    /// |P ∩ G| / |G|.
    pub recall: f64,
    /// Harmonic mean of precision and recall.
    pub f1: f64,
}

/// Scores of any two binary masks of equal length.
pub fn binary_scores(
    predicted: &[bool],
    ground_truth: &[bool],
) -> Result<BinaryScores, MetricsError> {
    if predicted.len() != ground_truth.len() {
        return Err(MetricsError::LengthMismatch {
            what: "binary mask",
            predicted: predicted.len(),
            ground_truth: ground_truth.len(),
        });
    }
    let (mut tp, mut fp, mut fn_) = (0usize, 0usize, 0usize);
    for (&p, &g) in predicted.iter().zip(ground_truth) {
        match (p, g) {
            (true, true) => tp += 1,
            (true, false) => fp += 1,
            (false, true) => fn_ += 1,
            (false, false) => {}
        }
    }
    let both_empty = tp + fp + fn_ == 0;
    let ratio = |num: usize, den: usize| {
        if den == 0 {
            if both_empty {
                1.0
            } else {
                0.0
            }
        } else {
            num as f64 / den as f64
        }
    };
    let iou = ratio(tp, tp + fp + fn_);
    let precision = ratio(tp, tp + fp);
    let recall = ratio(tp, tp + fn_);
    let f1 = if precision + recall > 0.0 {
        2.0 * precision * recall / (precision + recall)
    } else {
        0.0
    };
    Ok(BinaryScores {
        iou,
        precision,
        recall,
        f1,
    })
}

/// Scores of 75×75 contact signatures (row-major, `region_a * 75 + region_b`).
pub fn contact_signature_scores(
    predicted: &[bool],
    ground_truth: &[bool],
) -> Result<BinaryScores, MetricsError> {
    let n = REGION_COUNT * REGION_COUNT;
    check_size("predicted contact signature", predicted.len(), n)?;
    check_size("ground-truth contact signature", ground_truth.len(), n)?;
    binary_scores(predicted, ground_truth)
}

/// Scores of 75-region contact segmentations (one flag per body region).
pub fn contact_segmentation_scores(
    predicted: &[bool],
    ground_truth: &[bool],
) -> Result<BinaryScores, MetricsError> {
    check_size(
        "predicted contact segmentation",
        predicted.len(),
        REGION_COUNT,
    )?;
    check_size(
        "ground-truth contact segmentation",
        ground_truth.len(),
        REGION_COUNT,
    )?;
    binary_scores(predicted, ground_truth)
}

fn check_size(what: &'static str, got: usize, expected: usize) -> Result<(), MetricsError> {
    if got == expected {
        Ok(())
    } else {
        Err(MetricsError::WrongSize {
            what,
            expected,
            got,
        })
    }
}

/// Thresholds probabilities into a binary mask (`p >= threshold`).
pub fn threshold(probabilities: &[f32], threshold: f32) -> Vec<bool> {
    probabilities.iter().map(|&p| p >= threshold).collect()
}

/// Per person, the distance in cm between predicted and ground-truth root positions (metres,
/// same frame; align the frames first if they differ).
pub fn root_position_errors_cm(
    predicted: &[[f32; 3]],
    ground_truth: &[[f32; 3]],
) -> Result<Vec<f64>, MetricsError> {
    if predicted.len() != ground_truth.len() {
        return Err(MetricsError::LengthMismatch {
            what: "root positions",
            predicted: predicted.len(),
            ground_truth: ground_truth.len(),
        });
    }
    Ok(predicted
        .iter()
        .zip(ground_truth)
        .map(|(p, g)| {
            let d: f64 = (0..3).map(|k| (p[k] as f64 - g[k] as f64).powi(2)).sum();
            100.0 * d.sqrt()
        })
        .collect())
}

/// Share of person pairs whose front-to-back order (by camera-space depth, e.g. root z) is the
/// same in prediction and ground truth. Pairs at equal ground-truth depth are skipped; `None`
/// when no pair is left (fewer than two people).
pub fn depth_order_accuracy(
    predicted_depth: &[f32],
    ground_truth_depth: &[f32],
) -> Result<Option<f64>, MetricsError> {
    if predicted_depth.len() != ground_truth_depth.len() {
        return Err(MetricsError::LengthMismatch {
            what: "depths",
            predicted: predicted_depth.len(),
            ground_truth: ground_truth_depth.len(),
        });
    }
    let n = predicted_depth.len();
    let (mut pairs, mut correct) = (0usize, 0usize);
    for i in 0..n {
        for j in (i + 1)..n {
            let g = ground_truth_depth[i] - ground_truth_depth[j];
            if g == 0.0 || !g.is_finite() {
                continue;
            }
            pairs += 1;
            let p = predicted_depth[i] - predicted_depth[j];
            if p * g > 0.0 {
                correct += 1;
            }
        }
    }
    Ok((pairs > 0).then(|| correct as f64 / pairs as f64))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Mean over a uniform unit sphere of the distance to the unit sphere shifted by `d`:
    /// E|sqrt(1 + d² - 2dt) - 1| with t = cos θ uniform on [-1, 1] (Archimedes).
    fn expected_sphere_p2s(d: f64) -> f64 {
        let n = 200_000;
        (0..n)
            .map(|k| {
                let t = -1.0 + 2.0 * (k as f64 + 0.5) / n as f64;
                ((1.0 + d * d - 2.0 * d * t).sqrt() - 1.0).abs()
            })
            .sum::<f64>()
            / n as f64
    }

    #[test]
    fn sphere_against_shifted_sphere() {
        let a = TriMesh::icosphere(1.0, 35);
        for d in [0.02f32, 0.1, 0.3] {
            let b = a.translated([d, 0.0, 0.0]);
            let c = chamfer_cm(&a, &b, &SamplingOptions::default()).unwrap();
            let expected = 100.0 * expected_sphere_p2s(d as f64);
            // 10,000 samples: standard error ≈ 0.5% of the value; tessellation adds < 0.02 cm.
            let tol = 0.02 * expected + 0.02;
            assert!(
                (c.p2s_cm - expected).abs() < tol,
                "d {d}: {} vs {expected}",
                c.p2s_cm
            );
            assert!(
                (c.s2p_cm - expected).abs() < tol,
                "d {d}: {} vs {expected}",
                c.s2p_cm
            );
            assert!((c.chamfer_cm - 0.5 * (c.p2s_cm + c.s2p_cm)).abs() < 1e-12);
        }
    }

    #[test]
    fn mesh_against_itself_is_zero_and_deterministic() {
        let a = TriMesh::icosphere(0.8, 10).translated([0.3, 1.0, 2.0]);
        let c = chamfer_cm(&a, &a, &SamplingOptions::default()).unwrap();
        assert!(c.chamfer_cm < 1e-4, "{c:?}");
        let s1 = sample_surface(&a, 500, 7).unwrap();
        let s2 = sample_surface(&a, 500, 7).unwrap();
        let s3 = sample_surface(&a, 500, 8).unwrap();
        assert_eq!(s1, s2);
        assert_ne!(s1, s3);
    }

    #[test]
    fn sampling_is_area_weighted() {
        // A box 1 x 1 x 4: the two 1x1 caps hold 2/18 of the area.
        let b = TriMesh::cuboid([0.0; 3], [1.0, 1.0, 4.0]);
        let pts = sample_surface(&b, 18_000, 3).unwrap();
        let caps = pts.iter().filter(|p| p[2] == 0.0 || p[2] == 4.0).count();
        assert!((caps as f64 - 2000.0).abs() < 150.0, "{caps}");
        // Every sample lies on the surface.
        let sdf = MeshSdf::new(&b).unwrap();
        assert!(pts.iter().all(|&p| sdf.signed_distance(p).abs() < 1e-5));
    }

    #[test]
    fn point_triangle_distance_regions_and_parry_agree() {
        let tri = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
        let cases = [
            ([0.2f32, 0.2, 0.5], 0.5f32),     // face
            ([-1.0, -1.0, 0.0], 2f32.sqrt()), // vertex a
            ([2.0, 0.0, 1.0], 2f32.sqrt()),   // vertex b
            ([0.5, -2.0, 0.0], 2.0),          // edge ab
            ([1.0, 1.0, 0.0], 0.5f32.sqrt()), // edge bc
            ([-0.3, 0.5, 0.4], 0.5),          // edge ca
        ];
        for (p, expected) in cases {
            let d = point_triangle_distance(p, tri);
            assert!((d - expected).abs() < 1e-6, "{p:?}: {d} vs {expected}");
        }
        // Degenerate triangle: distance to the segment.
        let line = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]];
        assert!((point_triangle_distance([1.5, 1.0, 0.0], line) - 1.0).abs() < 1e-6);

        // Brute force over all triangles equals the BVH query through parry.
        let mesh = TriMesh::icosphere(1.0, 6).translated([0.1, 0.0, -0.2]);
        let pts = sample_surface(&TriMesh::icosphere(1.3, 4), 200, 1).unwrap();
        let brute: f64 = pts
            .iter()
            .map(|&p| {
                (0..mesh.triangles.len())
                    .map(|t| {
                        let [a, b, c] = mesh.corners(t);
                        point_triangle_distance(p, [a.into(), b.into(), c.into()])
                    })
                    .fold(f32::INFINITY, f32::min) as f64
            })
            .sum::<f64>()
            * 100.0
            / pts.len() as f64;
        let fast = mean_distance_to_surface_cm(&pts, &mesh).unwrap();
        assert!((brute - fast).abs() < 1e-4, "{brute} vs {fast}");
    }

    #[test]
    fn two_boxes_overlapping_by_a_known_depth() {
        // B overlaps A's x = 1 face by 0.1 m and encloses it in y and z: A's four x = 1
        // corners are 10 cm deep in B; none of B's corners is inside A.
        let a = TriMesh::cuboid([0.0, 0.0, 0.0], [1.0, 1.0, 1.0]);
        let b = TriMesh::cuboid([0.9, -0.5, -0.5], [1.9, 1.5, 1.5]);
        let far = TriMesh::cuboid([5.0; 3], [6.0; 3]);
        let p = penetration(&[&a, &b, &far]).unwrap();
        assert_eq!(p[0].vertices_inside, 4);
        assert!((p[0].share_inside - 0.5).abs() < 1e-12);
        assert!((p[0].mean_depth_cm - 10.0).abs() < 1e-3, "{:?}", p[0]);
        assert!((p[0].max_depth_cm - 10.0).abs() < 1e-3);
        assert_eq!(p[1].vertices_inside, 0);
        assert_eq!(p[1].mean_depth_cm, 0.0);
        assert_eq!(p[2].vertices_inside, 0);
    }

    #[test]
    fn two_overlapping_spheres() {
        // Unit spheres 1.8 apart along a direction through a vertex of A: the deepest vertex
        // of A is 0.2 m inside B. The expected share and mean depth are computed from A's
        // vertices against the exact sphere B; B's tessellation (sagitta < 0.05 cm at f = 20)
        // is the only difference.
        let a = TriMesh::icosphere(1.0, 20);
        let dir = Vector3::from(a.positions[0]).try_normalize(0.0).unwrap() * 1.8;
        let b = a.translated(dir.into());
        let p = penetration(&[&a, &b]).unwrap();
        let depths: Vec<f64> = a
            .positions
            .iter()
            .map(|&v| 1.0 - (Vector3::from(v) - dir).norm() as f64)
            .filter(|&d| d > 0.0)
            .collect();
        let share = depths.len() as f64 / a.positions.len() as f64;
        let mean = 100.0 * depths.iter().sum::<f64>() / depths.len() as f64;
        // About 5% of the area (the cap cos θ > 0.9), a little more in vertices because the
        // geodesic sphere is denser near the icosahedron's corners.
        assert!((share - 0.05).abs() < 0.005, "{share}");
        for q in &p {
            assert!((q.max_depth_cm - 20.0).abs() < 0.05, "{q:?}");
            assert!((q.share_inside - share).abs() < 0.002, "{q:?} vs {share}");
            assert!((q.mean_depth_cm - mean).abs() < 0.05, "{q:?} vs {mean}");
        }
    }

    #[test]
    fn hand_computed_contact_scores() {
        let pred = [true, true, false, false, true];
        let gt = [true, false, true, false, true];
        // tp = 2, fp = 1, fn = 1.
        let s = binary_scores(&pred, &gt).unwrap();
        assert!((s.iou - 0.5).abs() < 1e-12);
        assert!((s.precision - 2.0 / 3.0).abs() < 1e-12);
        assert!((s.recall - 2.0 / 3.0).abs() < 1e-12);
        assert!((s.f1 - 2.0 / 3.0).abs() < 1e-12);

        // Signatures: prediction marks (3, 4), (3, 5), (10, 10); truth marks (3, 4), (20, 21).
        let mut ps = vec![false; 75 * 75];
        let mut gs = vec![false; 75 * 75];
        for (a, b) in [(3, 4), (3, 5), (10, 10)] {
            ps[a * 75 + b] = true;
        }
        for (a, b) in [(3, 4), (20, 21)] {
            gs[a * 75 + b] = true;
        }
        let s = contact_signature_scores(&ps, &gs).unwrap();
        // tp 1, fp 2, fn 1: IoU 1/4, P 1/3, R 1/2, F1 = 2·(1/6)/(5/6) = 0.4.
        assert!((s.iou - 0.25).abs() < 1e-12);
        assert!((s.precision - 1.0 / 3.0).abs() < 1e-12);
        assert!((s.recall - 0.5).abs() < 1e-12);
        assert!((s.f1 - 0.4).abs() < 1e-12);

        let probs: Vec<f32> = (0..75).map(|i| if i < 10 { 0.9 } else { 0.1 }).collect();
        let gt_seg: Vec<bool> = (0..75).map(|i| i < 5).collect();
        let s = contact_segmentation_scores(&threshold(&probs, 0.5), &gt_seg).unwrap();
        assert!(
            (s.iou - 0.5).abs() < 1e-12 && (s.precision - 0.5).abs() < 1e-12 && s.recall == 1.0
        );

        let empty = vec![false; 75];
        let s = contact_segmentation_scores(&empty, &empty).unwrap();
        assert_eq!((s.iou, s.precision, s.recall, s.f1), (1.0, 1.0, 1.0, 1.0));
        let s = contact_segmentation_scores(&empty, &gt_seg).unwrap();
        assert_eq!((s.iou, s.precision, s.recall, s.f1), (0.0, 0.0, 0.0, 0.0));

        assert!(matches!(
            contact_signature_scores(&empty, &empty),
            Err(MetricsError::WrongSize {
                expected: 5625,
                got: 75,
                ..
            })
        ));
        assert!(binary_scores(&[true], &[true, false]).is_err());
    }

    #[test]
    fn scene_coherence() {
        let e = root_position_errors_cm(
            &[[0.0, 0.0, 3.0], [1.0, 0.0, 4.0]],
            &[[0.0, 0.03, 3.04], [1.0, 0.0, 4.0]],
        )
        .unwrap();
        assert!((e[0] - 5.0).abs() < 1e-4 && e[1] == 0.0, "{e:?}");
        // GT order 0 < 1 < 2; prediction swaps 1 and 2: pairs (0,1) ok, (0,2) ok, (1,2) wrong.
        let acc = depth_order_accuracy(&[2.0, 4.0, 3.5], &[2.0, 3.0, 4.0]).unwrap();
        assert_eq!(acc, Some(2.0 / 3.0));
        assert_eq!(depth_order_accuracy(&[1.0], &[1.0]).unwrap(), None);
        assert!(depth_order_accuracy(&[1.0], &[1.0, 2.0]).is_err());
    }
}
