//! L_contact: the signature-weighted distances D(r1, r2) between the face centres of two people's
//! touching regions (module documentation of [`crate::objective`]).

use super::{norm, sub, BodyState, Objective, SignatureEntry, VertexForces};
use rayon::prelude::*;
use troupe_body::BodyModel;

/// Default tolerance of L_contact's hinge (metres), chosen by measurement (README).
pub const DEFAULT_CONTACT_TOLERANCE_M: f64 = 0.01;

/// Divides each entry's weight by the number of face centres its D sums over
/// (`|faces of r1| + |faces of r2|`): D becomes a mean distance instead of the paper's sum.
pub fn normalise_by_faces(model: &BodyModel, entries: &mut [SignatureEntry]) {
    for e in entries {
        e.weight /= region_pair_faces(model, e);
    }
}

/// The number of faces of an entry's two regions on `model` (at least 1): the divisor of
/// [`normalise_by_faces`].
pub fn region_pair_faces(model: &BodyModel, e: &SignatureEntry) -> f64 {
    let regions = model.regions();
    (regions[e.region_a as usize].faces.len() + regions[e.region_b as usize].faces.len()).max(1)
        as f64
}

/// A face centre of one person matched to its closest face centre of the other (one summand of D).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Correspondence {
    /// Person and face of the summand's face (the one summed over).
    pub person: usize,
    pub face: u32,
    /// Person and face of its closest face centre in the other region.
    pub other: usize,
    pub other_face: u32,
    /// C(r1, r2).
    pub weight: f64,
    /// c(face) - c(other_face).
    pub delta: [f64; 3],
    pub distance: f64,
}

/// Brute-force nearest neighbour among a region's face centres (a few hundred), laid out so that
/// the compiler vectorises the scan: coordinates relative to the first point, in f32, LANES at a
/// time. The chosen index is exact up to f32 ties; the caller measures the distance in f64.
struct Nearest {
    x: Vec<f32>,
    y: Vec<f32>,
    z: Vec<f32>,
    origin: [f64; 3],
    len: usize,
}

const LANES: usize = 8;

impl Nearest {
    fn new(points: &[[f64; 3]]) -> Self {
        let origin = points.first().copied().unwrap_or([0.0; 3]);
        // Padded to whole lanes with points that are never nearest.
        let padded = points.len().div_ceil(LANES) * LANES;
        let mut x = vec![f32::INFINITY; padded];
        let mut y = vec![f32::INFINITY; padded];
        let mut z = vec![f32::INFINITY; padded];
        for (k, p) in points.iter().enumerate() {
            x[k] = (p[0] - origin[0]) as f32;
            y[k] = (p[1] - origin[1]) as f32;
            z[k] = (p[2] - origin[2]) as f32;
        }
        Self {
            x,
            y,
            z,
            origin,
            len: points.len(),
        }
    }

    /// Index of the point nearest to `p` (the first of equals); None when there are no points.
    fn index(&self, p: [f64; 3]) -> Option<usize> {
        if self.len == 0 {
            return None;
        }
        let (px, py, pz) = (
            (p[0] - self.origin[0]) as f32,
            (p[1] - self.origin[1]) as f32,
            (p[2] - self.origin[2]) as f32,
        );
        let mut best = [f32::INFINITY; LANES];
        let mut best_chunk = [0u32; LANES];
        let chunks = self
            .x
            .chunks_exact(LANES)
            .zip(self.y.chunks_exact(LANES))
            .zip(self.z.chunks_exact(LANES));
        for (chunk, ((xs, ys), zs)) in chunks.enumerate() {
            for k in 0..LANES {
                let (dx, dy, dz) = (xs[k] - px, ys[k] - py, zs[k] - pz);
                let d2 = dx * dx + dy * dy + dz * dz;
                if d2 < best[k] {
                    best[k] = d2;
                    best_chunk[k] = chunk as u32;
                }
            }
        }
        let mut index = None;
        let mut least = f32::INFINITY;
        for k in 0..LANES {
            let j = best_chunk[k] as usize * LANES + k;
            if j < self.len
                && (best[k] < least || (best[k] == least && index.is_some_and(|i| j < i)))
            {
                least = best[k];
                index = Some(j);
            }
        }
        // Every distance infinite or NaN: fall back to the first point.
        Some(index.unwrap_or(0))
    }
}

impl Objective<'_> {
    /// The same objective with L_contact's hinge at `tolerance_m` metres (0: the paper's D).
    pub fn with_contact_tolerance(mut self, tolerance_m: f64) -> Self {
        self.contact_tolerance_m = tolerance_m.max(0.0);
        self
    }

    /// The same objective with D summed over the closest `share` of each region's face centres
    /// (clamped to (0, 1]; 1: every face centre, the paper).
    pub fn with_contact_share(mut self, share: f64) -> Self {
        self.contact_share = if share > 0.0 { share.min(1.0) } else { 1.0 };
        self
    }

    /// The same objective with each region pair's closest distance weighted `weight` in D (see
    /// [`Objective::contact_closest`]; negative values are 0).
    pub fn with_contact_closest(mut self, weight: f64) -> Self {
        self.contact_closest = weight.max(0.0);
        self
    }

    /// One summand of D after the hinge: `max(0, d - tol)`.
    pub(crate) fn hinge(&self, distance: f64) -> f64 {
        (distance - self.contact_tolerance_m).max(0.0)
    }

    /// L_contact from its summands.
    pub(super) fn contact_value(&self, correspondences: &[Correspondence]) -> f64 {
        // `+ 0.0`: an empty float sum is -0.0.
        correspondences
            .iter()
            .map(|c| c.weight * self.hinge(c.distance))
            .sum::<f64>()
            + 0.0
    }

    /// lambda_c L_contact's forces on the corners of the summands' faces (the optimiser's model:
    /// the L1 distance reweighted with `floor`).
    pub(super) fn contact_forces(
        &self,
        correspondences: &[Correspondence],
        floor: f64,
        forces: &mut VertexForces,
    ) {
        let faces = self.model.faces();
        let w = &self.weights;
        for c in correspondences {
            // Inside the hinge's tolerance (>= 0) the summand is 0 and so is its derivative.
            if c.distance <= self.contact_tolerance_m {
                continue;
            }
            let u = c.delta.map(|x| w.contact * c.weight * x / c.distance / 3.0);
            let s = 2.0 * w.contact * c.weight / c.distance.max(floor) / 3.0;
            for &k in &faces[c.face as usize] {
                forces.add(c.person, k, u, s);
            }
            let neg = u.map(|x| -x);
            for &k in &faces[c.other_face as usize] {
                forces.add(c.other, k, neg, s);
            }
        }
    }

    /// L_contact's summands for every pair and signature entry.
    pub(super) fn contact(&self, states: &[BodyState]) -> Vec<Correspondence> {
        let regions = self.model.regions();
        let mut jobs = Vec::new();
        for pair in &self.pairs {
            for e in &pair.entries {
                jobs.push((
                    pair.a,
                    pair.b,
                    e.region_a as usize,
                    e.region_b as usize,
                    e.weight,
                ));
                jobs.push((
                    pair.b,
                    pair.a,
                    e.region_b as usize,
                    e.region_a as usize,
                    e.weight,
                ));
            }
        }
        let correspondences = |&(p, q, rp, rq, weight): &(usize, usize, usize, usize, f64)| {
            let fp = &regions[rp].faces;
            let fq = &regions[rq].faces;
            let cq: Vec<[f64; 3]> = fq.iter().map(|&f| states[q].centres[f as usize]).collect();
            let nearest = Nearest::new(&cq);
            let mut out = Vec::with_capacity(fp.len());
            for &f in fp {
                let c = states[p].centres[f as usize];
                if let Some(j) = nearest.index(c) {
                    let delta = sub(c, cq[j]);
                    out.push(Correspondence {
                        person: p,
                        face: f,
                        other: q,
                        other_face: fq[j],
                        weight,
                        delta,
                        distance: norm(delta),
                    });
                }
            }
            let closest = if self.contact_closest > 0.0 {
                out.iter()
                    .min_by(|a, b| a.distance.total_cmp(&b.distance))
                    .map(|c| Correspondence {
                        weight: c.weight * self.contact_closest * out.len() as f64,
                        ..*c
                    })
            } else {
                None
            };
            if self.contact_share < 1.0 && !out.is_empty() {
                let n = out.len();
                let kept = ((self.contact_share * n as f64).ceil() as usize).clamp(1, n);
                out.sort_by(|a, b| a.distance.total_cmp(&b.distance));
                out.truncate(kept);
                let scale = n as f64 / kept as f64;
                for c in &mut out {
                    c.weight *= scale;
                }
            }
            out.extend(closest);
            out
        };
        // At least 2 (ordered region pairs) per task; in the jobs' order.
        let parts: Vec<Vec<Correspondence>> = jobs
            .par_iter()
            .with_min_len(2)
            .map(correspondences)
            .collect();
        parts.into_iter().flatten().collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Deterministic points in a 40 cm cube around (1, 2, 3) m.
    fn points(n: usize, seed: u64) -> Vec<[f64; 3]> {
        let mut state = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let mut next = move || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        (0..n)
            .map(|_| [1.0 + 0.4 * next(), 2.0 + 0.4 * next(), 3.0 + 0.4 * next()])
            .collect()
    }

    #[test]
    fn nearest_is_the_brute_force_nearest() {
        assert_eq!(Nearest::new(&[]).index([0.0; 3]), None);
        // Sizes below, at and between whole lanes.
        for n in [1, 3, LANES, LANES + 1, 37, 300] {
            let cloud = points(n, n as u64);
            let nearest = Nearest::new(&cloud);
            for q in points(200, 1000 + n as u64) {
                let d = |j: usize| norm(sub(q, cloud[j]));
                let brute = (0..n).min_by(|&a, &b| d(a).total_cmp(&d(b))).unwrap();
                let found = nearest.index(q).unwrap();
                // The same point, or one as near within f32 rounding.
                assert!(
                    found == brute || (d(found) - d(brute)).abs() < 1e-6,
                    "n {n}: found {found} at {} m, nearest {brute} at {} m",
                    d(found),
                    d(brute)
                );
            }
        }
        // The first of equal points.
        let twice = [[0.5, 0.5, 0.5], [0.0; 3], [0.5, 0.5, 0.5]];
        assert_eq!(Nearest::new(&twice).index([0.4, 0.4, 0.4]), Some(0));
    }
}
