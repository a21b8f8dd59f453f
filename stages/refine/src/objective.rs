//! The terms of the paper's L_opt and their derivatives through the body model.
//!
//! * `L_contact = sum_(r1, r2) C(r1, r2) D(r1, r2)`, `D(r1, r2) = sum_(f1 in r1) min_(f2 in r2)
//!   |c(f1) - c(f2)| + sum_(f2 in r2) min_(f1 in r1) |c(f1) - c(f2)|`, `c(f)` the centre (mean of the
//!   three corners) of face `f`, for each pair of people with a signature (the paper's form:
//!   `contact_tolerance_m` 0, all face centres). Defaults of the stage: each summand hinged,
//!   `max(0, |c(f1) - c(f2)| - tol)`, and C divided by the regions' face counts
//!   ([`normalise_by_faces`]), so that D is a mean distance; optionally only the closest share of
//!   each region's face centres ([`Objective::with_contact_share`]); each region pair's closest
//!   distance added with weight `contact_closest` ([`Objective::with_contact_closest`]).
//! * `L_penet = sum_(v of a inside b) depth_b(v) + sum_(v of b inside a) depth_a(v)`, the depth being
//!   the distance to the closest point of the other surface (parry3d's inside test through
//!   [`MeshSdf`], the distance itself recomputed in f64 on the closest triangle).
//! * `L_gmm = PosePrior::energy(body pose)` (through [`PoseEnergy`]).
//! * `L_reg = |theta - theta_init|^2 + s |beta - beta_init|^2 + s_t |t - t_init|^2`, theta = global
//!   rotation and the 23 body bones (SMPL's 72 pose values), beta = the 6 phenotypes, t the
//!   translation (s = 1, s_t = 0: the paper; [`Weights`]).

use parry3d::math::Vector as ParryVector;
use parry3d::query::{PointQueryWithLocation, Ray, RayCast};
use parry3d::shape::{TriMesh as ParryMesh, TriMeshFlags};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::sync::Mutex;
use troupe_body::{BodyModel, BodyParams, ParamsError, RestBody, SHAPE_COUNT};

use crate::par::par_map;

/// Number of contact regions of the body model.
pub const REGION_COUNT: usize = 75;

/// Default tolerance of L_contact's hinge (metres), chosen by measurement (README).
pub const DEFAULT_CONTACT_TOLERANCE_M: f64 = 0.01;

/// The weights of L_opt (the paper's lambda_c, lambda_p, lambda_g, lambda_r).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Weights {
    /// lambda_c, weight of L_contact (metres summed over face centres).
    pub contact: f64,
    /// lambda_p, weight of L_penet (metres summed over penetrating vertices).
    pub penetration: f64,
    /// lambda_g, weight of L_gmm (the pose prior's negative log-likelihood).
    pub prior: f64,
    /// lambda_r, weight of L_reg (squared radians and squared phenotype units).
    pub regularisation: f64,
    /// Weight of the shape part of L_reg relative to the pose part: L_reg = |theta - theta_0|^2 +
    /// shape_regularisation |beta - beta_0|^2 (1: the paper's L_reg).
    pub shape_regularisation: f64,
    /// Weight of a translation part of L_reg, `|t - t_0|^2` (metres squared) per person, relative
    /// to the pose part; 0: translation free (the paper).
    pub translation_regularisation: f64,
}

impl Default for Weights {
    /// The measured defaults (README): the paper's lambda_c = 500, lambda_g = 0.001 and
    /// lambda_r = 100, lambda_p = 1000 instead of the paper's 10, the shape part of L_reg weighted
    /// 25, a translation part weighted 100 (for L_contact with D a mean distance,
    /// `contact_mean`, the 1 cm hinge and the closest-distance term `contact_closest` 10).
    fn default() -> Self {
        Self {
            contact: 500.0,
            penetration: 1000.0,
            prior: 0.001,
            regularisation: 100.0,
            shape_regularisation: 25.0,
            translation_regularisation: 100.0,
        }
    }
}

impl Weights {
    /// The paper's weights exactly: 500, 10, 0.001, 100, shape part 1.
    pub fn paper() -> Self {
        Self {
            contact: 500.0,
            penetration: 10.0,
            prior: 0.001,
            regularisation: 100.0,
            shape_regularisation: 1.0,
            translation_regularisation: 0.0,
        }
    }
}

/// The unweighted terms of L_opt.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Terms {
    pub contact: f64,
    pub penetration: f64,
    pub prior: f64,
    pub regularisation: f64,
}

impl Terms {
    /// L_opt = sum of the weighted terms.
    pub fn total(&self, w: &Weights) -> f64 {
        w.contact * self.contact
            + w.penetration * self.penetration
            + w.prior * self.prior
            + w.regularisation * self.regularisation
    }
}

/// One non-zero entry of a contact signature: region of person a, region of person b, weight C.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SignatureEntry {
    pub region_a: u8,
    pub region_b: u8,
    pub weight: f64,
}

/// The contact signature of two people of a group (indices into the group's people).
#[derive(Debug, Clone, PartialEq)]
pub struct PairSignature {
    pub a: usize,
    pub b: usize,
    pub entries: Vec<SignatureEntry>,
}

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

/// A pose prior over the 69 body-pose values (23 bones x 3, `BodyParams::body_pose` flattened).
/// Implemented for `troupe_body::prior::PosePrior`; tests may bring their own.
pub trait PoseEnergy: Send + Sync {
    /// Number of pose values (69).
    fn dim(&self) -> usize;
    /// Energy and gradient.
    fn energy(&self, pose: &[f64]) -> (f64, Vec<f64>);
    /// Residuals r and their Jacobian (dim x dim, row-major) with 0.5 |r|^2 = energy + const,
    /// for a Gauss-Newton Hessian; `None` when the prior has no residual form.
    fn residuals(&self, pose: &[f64]) -> Option<(Vec<f64>, Vec<f64>)> {
        let _ = pose;
        None
    }
}

/// Why an evaluation failed.
#[derive(Debug, thiserror::Error)]
pub enum ObjectiveError {
    #[error("body model: {0}")]
    Params(#[from] ParamsError),
    #[error("parry3d rejected person {person}'s body mesh: {message}")]
    Mesh { person: usize, message: String },
}

/// One posed person of a group.
pub(crate) struct BodyState {
    pub params: BodyParams,
    rest: RestBody,
    pub vertices: Vec<[f64; 3]>,
    pub centres: Vec<[f64; 3]>,
    lo: [f64; 3],
    hi: [f64; 3],
}

/// `params.shape` clamped to [0, 1] (the body model clamps too, with a zero derivative outside).
pub(crate) fn clamp_shape(params: &mut BodyParams) {
    for s in &mut params.shape {
        *s = s.clamp(0.0, 1.0);
    }
}

impl BodyState {
    /// Poses `params`, reusing `previous`'s rest body when the shape did not change.
    pub fn new(
        model: &BodyModel,
        mut params: BodyParams,
        previous: Option<&BodyState>,
    ) -> Result<Self, ObjectiveError> {
        clamp_shape(&mut params);
        let rest = match previous {
            Some(p) if p.params.shape == params.shape => p.rest.clone(),
            _ => model.rest(&params.shape)?,
        };
        let posed = model.pose_rest(&rest, &params)?;
        let centres = model.face_centres(&posed.vertices);
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for v in &posed.vertices {
            for d in 0..3 {
                lo[d] = lo[d].min(v[d]);
                hi[d] = hi[d].max(v[d]);
            }
        }
        Ok(Self {
            params,
            rest,
            vertices: posed.vertices,
            centres,
            lo,
            hi,
        })
    }

    fn overlaps(&self, other: &BodyState) -> bool {
        (0..3).all(|d| self.lo[d] <= other.hi[d] && other.lo[d] <= self.hi[d])
    }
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

/// A vertex of one person inside another's body.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Inside {
    pub person: usize,
    pub vertex: u32,
    pub other: usize,
    pub triangle: u32,
    /// Barycentric coordinates of the point of `triangle` the depth is measured to (the optimiser's
    /// model spreads the curvature over the corners by them).
    pub bary: [f64; 3],
    /// d depth / d vertex (unit length).
    pub direction: [f64; 3],
    /// d depth / d corner of `triangle`, in its order.
    pub corner_gradients: [[f64; 3]; 3],
    pub depth: f64,
}

/// One person's gradient (m values) and model Hessian (m x m, row-major) over the free columns.
pub(crate) type GradientHessian = (Vec<f64>, Vec<f64>);

/// Which terms an evaluation computes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct TermMask {
    pub contact: bool,
    pub penetration: bool,
    pub prior: bool,
    pub regularisation: bool,
}

impl TermMask {
    pub const ALL: TermMask = TermMask {
        contact: true,
        penetration: true,
        prior: true,
        regularisation: true,
    };
    pub const CONTACT_PENETRATION: TermMask = TermMask {
        contact: true,
        penetration: true,
        prior: false,
        regularisation: false,
    };
    pub const CONTACT: TermMask = TermMask {
        contact: true,
        penetration: false,
        prior: false,
        regularisation: false,
    };
}

/// The value of the objective at one point, with the correspondences it found.
pub(crate) struct Evaluation {
    pub terms: Terms,
    pub correspondences: Vec<Correspondence>,
    pub inside: Vec<Inside>,
    pub contact_ms: f64,
    pub penetration_ms: f64,
}

/// Adjacency of the body model's faces, for the angle-weighted pseudo-normals that decide inside
/// and outside (exact for a closed, outward-wound mesh).
pub struct Topology {
    vertex_faces: Vec<Vec<u32>>,
    edge_faces: HashMap<(u32, u32), [u32; 2]>,
}

impl Topology {
    pub fn new(model: &BodyModel) -> Self {
        let mut vertex_faces = vec![Vec::new(); model.vertex_count()];
        let mut edge_faces: HashMap<(u32, u32), [u32; 2]> = HashMap::new();
        for (f, t) in model.faces().iter().enumerate() {
            for k in 0..3 {
                vertex_faces[t[k] as usize].push(f as u32);
                let (a, b) = (t[k], t[(k + 1) % 3]);
                let key = (a.min(b), a.max(b));
                edge_faces
                    .entry(key)
                    .and_modify(|e| e[1] = f as u32)
                    .or_insert([f as u32, f as u32]);
            }
        }
        Self {
            vertex_faces,
            edge_faces,
        }
    }
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn unit_normal(faces: &[[u32; 3]], vertices: &[[f64; 3]], f: u32) -> [f64; 3] {
    let t = faces[f as usize];
    let [a, b, c] = t.map(|k| vertices[k as usize]);
    let n = cross(sub(b, a), sub(c, a));
    let l = norm(n);
    if l > 0.0 {
        n.map(|x| x / l)
    } else {
        [0.0; 3]
    }
}

impl Topology {
    /// Pseudo-normal of the feature of face `f` that barycentric coordinates `bary` lie on: the
    /// face normal inside the face, the sum of both faces' normals on an edge, the angle-weighted
    /// normal at a vertex.
    fn pseudo_normal(
        &self,
        faces: &[[u32; 3]],
        vertices: &[[f64; 3]],
        f: u32,
        bary: [f64; 3],
    ) -> [f64; 3] {
        let t = faces[f as usize];
        let zeros = bary.iter().filter(|&&b| b == 0.0).count();
        match zeros {
            0 => unit_normal(faces, vertices, f),
            1 => {
                let k = (0..3).find(|&k| bary[k] == 0.0).unwrap_or(0);
                let (a, b) = (t[(k + 1) % 3], t[(k + 2) % 3]);
                let [f1, f2] = self
                    .edge_faces
                    .get(&(a.min(b), a.max(b)))
                    .copied()
                    .unwrap_or([f, f]);
                let n1 = unit_normal(faces, vertices, f1);
                let n2 = unit_normal(faces, vertices, f2);
                [n1[0] + n2[0], n1[1] + n2[1], n1[2] + n2[2]]
            }
            _ => {
                let k = (0..3).find(|&k| bary[k] != 0.0).unwrap_or(0);
                let v = t[k];
                let mut n = [0.0; 3];
                for &g in &self.vertex_faces[v as usize] {
                    let tg = faces[g as usize];
                    let i = (0..3).find(|&i| tg[i] == v).unwrap_or(0);
                    let p = vertices[v as usize];
                    let e1 = sub(vertices[tg[(i + 1) % 3] as usize], p);
                    let e2 = sub(vertices[tg[(i + 2) % 3] as usize], p);
                    let (l1, l2) = (norm(e1), norm(e2));
                    if l1 == 0.0 || l2 == 0.0 {
                        continue;
                    }
                    let angle = (dot(e1, e2) / (l1 * l2)).clamp(-1.0, 1.0).acos();
                    let fn_ = unit_normal(faces, vertices, g);
                    for d in 0..3 {
                        n[d] += angle * fn_[d];
                    }
                }
                n
            }
        }
    }
}

/// The objective of one group: the people's model, initial parameters, signatures and weights.
pub struct Objective<'a> {
    pub model: &'a BodyModel,
    pub prior: Option<&'a dyn PoseEnergy>,
    pub initial: Vec<BodyParams>,
    pub pairs: Vec<PairSignature>,
    pub weights: Weights,
    /// Tolerance of L_contact's hinge (metres): each face centre's summand of D is
    /// `max(0, d - tol)`, so that touching regions (closest distances under `tol`) are satisfied.
    /// 0 gives the paper's D exactly. Set by [`Objective::new`] to
    /// [`DEFAULT_CONTACT_TOLERANCE_M`]; change it with [`Objective::with_contact_tolerance`].
    pub contact_tolerance_m: f64,
    /// Share of each region's face centres that D sums over: the closest `ceil(share n)` to the
    /// other region, each weighted `n / kept` (so that with `contact_mean` D stays a mean
    /// distance). 1 (default) sums over every face centre (the paper).
    pub contact_share: f64,
    /// Weight of each region pair's closest face-centre distance (hinged), added to D in each
    /// direction as `contact_closest * n * max(0, min_f d(f) - tol)` with `n` the region's face
    /// count, so that with `contact_mean` it is about `contact_closest` x the mean of the two
    /// directions' closest distances, whatever the regions' sizes. 0 (default): the paper's D.
    pub contact_closest: f64,
    /// false (default): a vertex's depth inside the other body is its distance to the closest
    /// surface point (pushed along that). true: the distance to the plane of the other surface's
    /// triangle where a ray from the vertex along its own inward normal leaves that body, so that
    /// both bodies of an overlap are pushed back the way they came (the closest surface of a
    /// thin part, such as a hand sunk into a neck, can lie on its far side).
    pub penetration_along_normal: bool,
    topology: &'a Topology,
    /// One parry3d mesh per person, refitted to each evaluated pose (a refit costs a
    /// thirtieth of a rebuild).
    meshes: Mutex<Vec<Option<ParryMesh>>>,
    /// Per ordered pair (vertex owner, mesh owner), the last full query's distances.
    snapshots: Mutex<HashMap<(usize, usize), Snapshot>>,
}

/// Distances of one person's vertices to another's surface at reference poses of both: a vertex
/// that was `d` outside stays outside while the two bodies' vertices have moved less than `d` in
/// all (every surface point is a convex combination of vertices), so it needs no query.
struct Snapshot {
    reference_own: Vec<[f64; 3]>,
    reference_other: Vec<[f64; 3]>,
    /// Bounds of the distance to the other surface at the reference.
    lower: Vec<f64>,
    upper: Vec<f64>,
    /// Inside the other at the reference (always queried).
    inside: Vec<bool>,
}

/// A vertex is skipped only when it was more than `moved + SKIP_MARGIN_M` outside at the snapshot
/// (metres). The distance bound alone (margin 0) is exact for a closed, non-self-intersecting
/// surface, but posed bodies self-intersect (armpits, crotch, crossed limbs), where the closest
/// feature's pseudo-normal can call a point outside and, after a motion of a few millimetres,
/// inside 2-3 cm deep. Measured (bench seed 7, every skipped vertex re-queried): margin 0 and 3 cm
/// skipped such vertices (L_penet under-counted by up to 15 %, phase 2 then rejected every step),
/// 6 cm none, with results equal to querying every vertex.
const SKIP_MARGIN_M: f64 = 0.06;

/// Candidate vertices queried between checks of an evaluation's L_penet budget.
const PENETRATION_BLOCK: usize = 1024;

/// Longest ray of [`Objective::penetration_along_normal`] (metres).
const RAY_LENGTH_M: f32 = 0.5;

/// Smallest cosine between that ray and the normal of the triangle it leaves through (below: the
/// closest-point depth is used).
const GRAZING_COSINE: f64 = 0.2;

/// Refresh a snapshot when the bodies have moved more than this since it (metres).
const SNAPSHOT_MOVE_M: f64 = 0.02;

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

fn max_move(a: &[[f64; 3]], b: &[[f64; 3]]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(p, q)| norm(sub(*p, *q)))
        .fold(0.0, f64::max)
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn norm(a: [f64; 3]) -> f64 {
    dot(a, a).sqrt()
}

/// Closest point of triangle (a, b, c) to p as barycentric coordinates (Ericson, Real-Time
/// Collision Detection, 5.1.5), in f64.
pub(crate) fn closest_barycentric(p: [f64; 3], a: [f64; 3], b: [f64; 3], c: [f64; 3]) -> [f64; 3] {
    let ab = sub(b, a);
    let ac = sub(c, a);
    let ap = sub(p, a);
    let d1 = dot(ab, ap);
    let d2 = dot(ac, ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return [1.0, 0.0, 0.0];
    }
    let bp = sub(p, b);
    let d3 = dot(ab, bp);
    let d4 = dot(ac, bp);
    if d3 >= 0.0 && d4 <= d3 {
        return [0.0, 1.0, 0.0];
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let v = d1 / (d1 - d3);
        return [1.0 - v, v, 0.0];
    }
    let cp = sub(p, c);
    let d5 = dot(ab, cp);
    let d6 = dot(ac, cp);
    if d6 >= 0.0 && d5 <= d6 {
        return [0.0, 0.0, 1.0];
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let w = d2 / (d2 - d6);
        return [1.0 - w, 0.0, w];
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        return [0.0, 1.0 - w, w];
    }
    let denom = 1.0 / (va + vb + vc);
    let v = vb * denom;
    let w = vc * denom;
    [1.0 - v - w, v, w]
}

/// Pose values (global rotation then body pose) and shape of `p`, the variables of L_reg.
fn reg_values(p: &BodyParams) -> Vec<f64> {
    let mut v = Vec::with_capacity(3 + 3 * p.body_pose.len() + SHAPE_COUNT);
    v.extend_from_slice(&p.global_rotation);
    for r in &p.body_pose {
        v.extend_from_slice(r);
    }
    v.extend_from_slice(&p.shape);
    v
}

/// Body pose flattened (the prior's input).
pub(crate) fn pose_values(p: &BodyParams) -> Vec<f64> {
    p.body_pose.iter().flatten().copied().collect()
}

impl<'a> Objective<'a> {
    /// The objective of a group: `initial` parameters (also L_reg's reference), the signatures of
    /// its pairs (indices into `initial`), weights, and the model's topology
    /// ([`Topology::new`], built once per model).
    pub fn new(
        model: &'a BodyModel,
        topology: &'a Topology,
        prior: Option<&'a dyn PoseEnergy>,
        initial: Vec<BodyParams>,
        pairs: Vec<PairSignature>,
        weights: Weights,
    ) -> Self {
        let n = initial.len();
        Self {
            model,
            prior,
            initial,
            pairs,
            weights,
            contact_tolerance_m: DEFAULT_CONTACT_TOLERANCE_M,
            contact_share: 1.0,
            contact_closest: 0.0,
            penetration_along_normal: false,
            topology,
            meshes: Mutex::new((0..n).map(|_| None).collect()),
            snapshots: Mutex::new(HashMap::new()),
        }
    }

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

    /// The same objective with penetration depths along the vertices' own normals (see
    /// [`Objective::penetration_along_normal`]).
    pub fn with_penetration_along_normal(mut self, on: bool) -> Self {
        self.penetration_along_normal = on;
        self
    }

    /// One summand of D after the hinge: `max(0, d - tol)`.
    pub(crate) fn hinge(&self, distance: f64) -> f64 {
        (distance - self.contact_tolerance_m).max(0.0)
    }

    /// Poses every person.
    pub(crate) fn states(
        &self,
        params: &[BodyParams],
        previous: Option<&[BodyState]>,
    ) -> Result<Vec<BodyState>, ObjectiveError> {
        // One person per core.
        let people: Vec<usize> = (0..params.len()).collect();
        par_map(&people, 1, |&i| {
            BodyState::new(self.model, params[i].clone(), previous.map(|s| &s[i]))
        })
        .into_iter()
        .collect()
    }

    /// L_contact's summands for every pair and signature entry.
    fn contact(&self, states: &[BodyState]) -> Vec<Correspondence> {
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
        let parts = par_map(&jobs, 2, |&(p, q, rp, rq, weight)| {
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
        });
        parts.into_iter().flatten().collect()
    }

    /// Vertices of each person of a pair inside the other, both ways; None as soon as their
    /// depths sum to more than `budget` (checked after each block of candidates; the snapshot of
    /// a pair cut short is left as it was).
    fn penetration(
        &self,
        states: &[BodyState],
        budget: f64,
    ) -> Result<Option<Vec<Inside>>, ObjectiveError> {
        let mut ordered = Vec::new();
        for pair in &self.pairs {
            if states[pair.a].overlaps(&states[pair.b]) {
                ordered.push((pair.a, pair.b));
                ordered.push((pair.b, pair.a));
            }
        }
        let mut meshes = self
            .meshes
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        let mut refitted = vec![false; states.len()];
        for &(_, j) in &ordered {
            if refitted[j] {
                continue;
            }
            refitted[j] = true;
            let points: Vec<ParryVector> = states[j]
                .vertices
                .iter()
                .map(|v| ParryVector::new(v[0] as f32, v[1] as f32, v[2] as f32))
                .collect();
            match &mut meshes[j] {
                Some(m) => m.set_vertices(&points),
                slot => {
                    let m = ParryMesh::with_flags(
                        points,
                        self.model.faces().to_vec(),
                        TriMeshFlags::empty(),
                    )
                    .map_err(|e| ObjectiveError::Mesh {
                        person: j,
                        message: format!("{e:?}"),
                    })?;
                    *slot = Some(m);
                }
            }
        }
        let faces = self.model.faces();
        let mut snapshots = self
            .snapshots
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        let mut out = Vec::new();
        let mut total = 0.0;
        for (i, j) in ordered {
            let (si, sj) = (&states[i], &states[j]);
            let Some(mesh) = meshes[j].as_ref() else {
                continue;
            };
            let previous = snapshots.get(&(i, j));
            let moved = previous
                .map(|s| {
                    max_move(&si.vertices, &s.reference_own)
                        + max_move(&sj.vertices, &s.reference_other)
                })
                .unwrap_or(0.0);
            // Per candidate: the bound of its query (None: unbounded).
            let mut candidates: Vec<(u32, Option<f32>)> = Vec::new();
            for v in 0..si.vertices.len() as u32 {
                let p = si.vertices[v as usize];
                if !(0..3).all(|d| p[d] >= sj.lo[d] && p[d] <= sj.hi[d]) {
                    continue;
                }
                match previous {
                    Some(s) => {
                        let k = v as usize;
                        if !s.inside[k] && s.lower[k] > moved + SKIP_MARGIN_M {
                            continue;
                        }
                        let upper = s.upper[k] + moved;
                        candidates.push((v, upper.is_finite().then_some(upper as f32 + 1e-4)));
                    }
                    None => candidates.push((v, None)),
                }
            }
            if let Some(s) = previous {
                // Vertices inside at the snapshot first: a trial step that is rejected for its
                // L_penet usually passes the budget within the first block.
                candidates.sort_by_key(|&(v, _)| !s.inside[v as usize]);
            }
            let query = |&(v, bound): &(u32, Option<f32>)| {
                let p = si.vertices[v as usize];
                let q = ParryVector::new(p[0] as f32, p[1] as f32, p[2] as f32);
                let located = bound
                    .and_then(|b| {
                        mesh.project_local_point_and_get_location_with_max_dist(q, false, b)
                    })
                    .unwrap_or_else(|| mesh.project_local_point_and_get_location(q, false));
                let (_, (triangle, _)) = located;
                let t = faces[triangle as usize];
                let corners = t.map(|k| sj.vertices[k as usize]);
                let bary = closest_barycentric(p, corners[0], corners[1], corners[2]);
                let mut c = [0.0; 3];
                for k in 0..3 {
                    for d in 0..3 {
                        c[d] += bary[k] * corners[k][d];
                    }
                }
                let delta = sub(p, c);
                let depth = norm(delta);
                let n = self
                    .topology
                    .pseudo_normal(faces, &sj.vertices, triangle, bary);
                if depth <= 0.0 || dot(delta, n) >= 0.0 {
                    return (depth, None);
                }
                let closest = Inside {
                    person: i,
                    vertex: v,
                    other: j,
                    triangle,
                    bary,
                    direction: delta.map(|x| x / depth),
                    corner_gradients: bary.map(|b| delta.map(|x| -b * x / depth)),
                    depth,
                };
                if !self.penetration_along_normal {
                    return (depth, Some(closest));
                }
                (
                    depth,
                    Some(
                        self.depth_along_normal(mesh, (i, si), (j, sj), v)
                            .unwrap_or(closest),
                    ),
                )
            };
            let mut found = Vec::with_capacity(candidates.len());
            for block in candidates.chunks(PENETRATION_BLOCK) {
                let part = par_map(block, 256, query);
                total += part
                    .iter()
                    .filter_map(|(_, inside)| inside.as_ref().map(|v| v.depth))
                    .sum::<f64>();
                found.extend(part);
                if total > budget {
                    return Ok(None);
                }
            }
            let refresh = previous.is_none_or(|_| moved > SNAPSHOT_MOVE_M);
            if refresh {
                // Bounds relative to the new reference: exact where queried, widened by the
                // motion where skipped, unknown outside the bounding box.
                let nv = si.vertices.len();
                let mut next = Snapshot {
                    reference_own: si.vertices.clone(),
                    reference_other: sj.vertices.clone(),
                    lower: vec![0.0; nv],
                    upper: vec![f64::INFINITY; nv],
                    inside: vec![false; nv],
                };
                if let Some(s) = previous {
                    for k in 0..nv {
                        if !s.inside[k] {
                            next.lower[k] = (s.lower[k] - moved).max(0.0);
                            next.upper[k] = s.upper[k] + moved;
                        }
                    }
                }
                for (&(v, _), (d, inside)) in candidates.iter().zip(&found) {
                    let k = v as usize;
                    next.lower[k] = *d;
                    next.upper[k] = *d;
                    next.inside[k] = inside.is_some();
                }
                for v in 0..nv {
                    let p = si.vertices[v];
                    if !(0..3).all(|d| p[d] >= sj.lo[d] && p[d] <= sj.hi[d]) {
                        next.lower[v] = 0.0;
                        next.upper[v] = f64::INFINITY;
                        next.inside[v] = false;
                    }
                }
                snapshots.insert((i, j), next);
            }
            out.extend(found.into_iter().filter_map(|(_, inside)| inside));
        }
        Ok(Some(out))
    }

    /// Vertex `v` of `si`, inside `sj`: the distance to the plane of `sj`'s triangle where the
    /// ray from the vertex along its own inward normal leaves `sj` (None when the ray misses or
    /// grazes that triangle).
    fn depth_along_normal(
        &self,
        mesh: &ParryMesh,
        (i, si): (usize, &BodyState),
        (j, sj): (usize, &BodyState),
        v: u32,
    ) -> Option<Inside> {
        let faces = self.model.faces();
        let first = *self.topology.vertex_faces[v as usize].first()?;
        let corner = faces[first as usize].iter().position(|&k| k == v)?;
        let mut one_hot = [0.0; 3];
        one_hot[corner] = 1.0;
        let n = self
            .topology
            .pseudo_normal(faces, &si.vertices, first, one_hot);
        let length = norm(n);
        if length == 0.0 {
            return None;
        }
        let ray_dir = n.map(|x| -x / length);
        let p = si.vertices[v as usize];
        let ray = Ray::new(
            ParryVector::new(p[0] as f32, p[1] as f32, p[2] as f32),
            ParryVector::new(ray_dir[0] as f32, ray_dir[1] as f32, ray_dir[2] as f32),
        );
        let hit = mesh.cast_local_ray_and_get_normal(&ray, RAY_LENGTH_M, false)?;
        let triangle = hit.subshape;
        let corners = faces[triangle as usize].map(|k| sj.vertices[k as usize]);
        let m = unit_normal(faces, &sj.vertices, triangle);
        let depth = dot(m, sub(corners[0], p));
        let along = dot(m, ray_dir);
        if depth <= 0.0 || along < GRAZING_COSINE {
            return None;
        }
        let t = depth / along;
        let h = [0, 1, 2].map(|d| p[d] + t * ray_dir[d]);
        // depth = n.(q0 - p) / |n| with n = e1 x e2; g = d depth / d n.
        let (e1, e2) = (sub(corners[1], corners[0]), sub(corners[2], corners[0]));
        let area2 = norm(cross(e1, e2));
        let w = sub(corners[0], p);
        let g = [0, 1, 2].map(|d| (w[d] - depth * m[d]) / area2);
        let q1 = cross(e2, g);
        let q2 = cross(g, e1);
        let q0 = [0, 1, 2].map(|d| m[d] - q1[d] - q2[d]);
        Some(Inside {
            person: i,
            vertex: v,
            other: j,
            triangle,
            bary: closest_barycentric(h, corners[0], corners[1], corners[2]),
            direction: m.map(|x| -x),
            corner_gradients: [q0, q1, q2],
            depth,
        })
    }

    /// Evaluates the terms in `mask` (the others are 0).
    pub(crate) fn evaluate(
        &self,
        states: &mut [BodyState],
        mask: TermMask,
    ) -> Result<Evaluation, ObjectiveError> {
        match self.evaluate_below(states, mask, f64::INFINITY)? {
            Some(eval) => Ok(eval),
            // Nothing (not even NaN) compares above infinity.
            None => unreachable!("an evaluation without a limit is never cut short"),
        }
    }

    /// [`Objective::evaluate`], or None when the weighted sum of the terms in `mask` is above
    /// `limit`: the cheap terms come first, and L_penet (never negative) stops as soon as it
    /// would pass the rest of `limit`, so that a rejected trial step rarely pays for all of it.
    pub(crate) fn evaluate_below(
        &self,
        states: &mut [BodyState],
        mask: TermMask,
        limit: f64,
    ) -> Result<Option<Evaluation>, ObjectiveError> {
        let mut terms = Terms::default();
        let t = std::time::Instant::now();
        let correspondences = if mask.contact {
            self.contact(states)
        } else {
            Vec::new()
        };
        // `+ 0.0`: an empty float sum is -0.0.
        terms.contact = correspondences
            .iter()
            .map(|c| c.weight * self.hinge(c.distance))
            .sum::<f64>()
            + 0.0;
        let contact_ms = t.elapsed().as_secs_f64() * 1e3;
        if mask.prior {
            if let Some(prior) = self.prior {
                terms.prior = states
                    .iter()
                    .map(|s| prior.energy(&pose_values(&s.params)).0)
                    .sum();
            }
        }
        if mask.regularisation {
            terms.regularisation = states
                .iter()
                .zip(&self.initial)
                .map(|(s, p0)| {
                    let a = reg_values(&s.params);
                    let b = reg_values(p0);
                    let shape = self.model.shape_column();
                    a.iter()
                        .zip(&b)
                        .enumerate()
                        .map(|(k, (x, y))| {
                            // The shape part weighted as in the gradient.
                            let f = if k >= shape {
                                self.weights.shape_regularisation
                            } else {
                                1.0
                            };
                            f * (x - y) * (x - y)
                        })
                        .sum::<f64>()
                        + self.weights.translation_regularisation
                            * (0..3)
                                .map(|d| (s.params.translation[d] - p0.translation[d]).powi(2))
                                .sum::<f64>()
                })
                .sum();
        }
        let w = &self.weights;
        // L_penet is still 0 here.
        let cheap = terms.total(w);
        if cheap > limit {
            return Ok(None);
        }
        let t = std::time::Instant::now();
        let inside = if mask.penetration {
            let budget = if w.penetration > 0.0 {
                (limit - cheap) / w.penetration
            } else {
                f64::INFINITY
            };
            match self.penetration(states, budget)? {
                Some(inside) => inside,
                None => return Ok(None),
            }
        } else {
            Vec::new()
        };
        terms.penetration = inside.iter().map(|v| v.depth).sum::<f64>() + 0.0;
        let penetration_ms = t.elapsed().as_secs_f64() * 1e3;
        Ok(Some(Evaluation {
            terms,
            correspondences,
            inside,
            contact_ms,
            penetration_ms,
        }))
    }

    /// Gradient of the weighted objective (terms in `mask`) and a Gauss-Newton-type majoriser
    /// Hessian per person (81 x 81, row-major): block-diagonal over people, from
    /// `|J_a dx_a - J_b dx_b|^2 <= 2 |J_a dx_a|^2 + 2 |J_b dx_b|^2` and
    /// `|sum_k b_k J_k dx|^2 <= sum_k b_k |J_k dx|^2` (convex weights), with the L1 terms
    /// reweighted as `|d| <= |d0| / 2 + |d|^2 / (2 |d0|)` (|d0| floored at `floor`).
    pub(crate) fn derivatives(
        &self,
        states: &[BodyState],
        eval: &Evaluation,
        mask: TermMask,
        floor: f64,
        columns: &[usize],
    ) -> Result<Vec<GradientHessian>, ObjectiveError> {
        let n = states.len();
        let nv = self.model.vertex_count();
        let faces = self.model.faces();
        let w = &self.weights;
        let mut force = vec![vec![[0.0f64; 3]; nv]; n];
        let mut curvature = vec![vec![0.0f64; nv]; n];
        let mut touched = vec![vec![false; nv]; n];
        let mut add = |p: usize, v: u32, f: [f64; 3], s: f64| {
            let v = v as usize;
            for d in 0..3 {
                force[p][v][d] += f[d];
            }
            curvature[p][v] += s;
            touched[p][v] = true;
        };
        if mask.contact {
            for c in &eval.correspondences {
                // Inside the hinge's tolerance (>= 0) the summand is 0 and so is its derivative.
                if c.distance <= self.contact_tolerance_m {
                    continue;
                }
                let u = c.delta.map(|x| w.contact * c.weight * x / c.distance / 3.0);
                let s = 2.0 * w.contact * c.weight / c.distance.max(floor) / 3.0;
                for &k in &faces[c.face as usize] {
                    add(c.person, k, u, s);
                }
                let neg = u.map(|x| -x);
                for &k in &faces[c.other_face as usize] {
                    add(c.other, k, neg, s);
                }
            }
        }
        if mask.penetration {
            for v in &eval.inside {
                let f = v.direction.map(|x| w.penetration * x);
                let s = 2.0 * w.penetration / v.depth.max(floor);
                add(v.person, v.vertex, f, s);
                let tri = faces[v.triangle as usize];
                for ((&corner, &b), g) in tri.iter().zip(&v.bary).zip(&v.corner_gradients) {
                    if b > 0.0 || g.iter().any(|&x| x != 0.0) {
                        add(v.other, corner, g.map(|x| w.penetration * x), s * b);
                    }
                }
            }
        }
        let cols = self.model.parameter_count();
        let m = columns.len();
        let people: Vec<usize> = (0..n).collect();
        let per_person = |p: usize| -> Result<GradientHessian, ObjectiveError> {
            let list: Vec<u32> = (0..nv as u32).filter(|&v| touched[p][v as usize]).collect();
            let mut g = vec![0.0; m];
            let mut h = vec![0.0; m * m];
            if !list.is_empty() {
                let jac = self.model.vertex_jacobian(&states[p].params, Some(&list))?;
                // Rows sqrt(s_v) J_v restricted to `columns`, then A^T A.
                let mut a = nalgebra::DMatrix::<f64>::zeros(3 * list.len(), m);
                for (i, &v) in list.iter().enumerate() {
                    let block = jac.jacobian.point(i);
                    let f = force[p][v as usize];
                    let s = curvature[p][v as usize].sqrt();
                    for d in 0..3 {
                        let row = &block[d * cols..(d + 1) * cols];
                        for (k, &c) in columns.iter().enumerate() {
                            g[k] += row[c] * f[d];
                            a[(3 * i + d, k)] = s * row[c];
                        }
                    }
                }
                let ata = a.transpose() * &a;
                for r in 0..m {
                    for c in 0..m {
                        h[r * m + c] = ata[(r, c)];
                    }
                }
            }
            // L_reg and L_gmm act on the pose and shape columns directly.
            let values = reg_values(&states[p].params);
            let initial = reg_values(&self.initial[p]);
            let shape_end = self.model.shape_column() + SHAPE_COUNT;
            let prior = if mask.prior {
                self.prior.map(|prior| {
                    let pose = pose_values(&states[p].params);
                    (prior.energy(&pose).1, prior.residuals(&pose))
                })
            } else {
                None
            };
            for (k, &c) in columns.iter().enumerate() {
                if mask.regularisation && c < shape_end {
                    let f = if c >= self.model.shape_column() {
                        w.shape_regularisation
                    } else {
                        1.0
                    };
                    g[k] += w.regularisation * f * 2.0 * (values[c] - initial[c]);
                    h[k * m + k] += w.regularisation * f * 2.0;
                }
                let tc = self.model.translation_column();
                if mask.regularisation
                    && w.translation_regularisation > 0.0
                    && (tc..tc + 3).contains(&c)
                {
                    let d = c - tc;
                    let f = w.regularisation * w.translation_regularisation;
                    g[k] += f
                        * 2.0
                        * (states[p].params.translation[d] - self.initial[p].translation[d]);
                    h[k * m + k] += f * 2.0;
                }
                if let Some((grad, residuals)) = &prior {
                    if (3..3 + grad.len()).contains(&c) {
                        g[k] += w.prior * grad[c - 3];
                        if let Some((r, jr)) = residuals {
                            let dim = r.len();
                            for (k2, &c2) in columns.iter().enumerate() {
                                if (3..3 + dim).contains(&c2) {
                                    let (i1, i2) = (c - 3, c2 - 3);
                                    let mut s = 0.0;
                                    for row in 0..dim {
                                        s += jr[row * dim + i1] * jr[row * dim + i2];
                                    }
                                    h[k * m + k2] += w.prior * s;
                                }
                            }
                        }
                    }
                }
            }
            Ok((g, h))
        };
        // One person per core.
        par_map(&people, 1, |&p| per_person(p))
            .into_iter()
            .collect()
    }
}

impl Objective<'_> {
    /// L_opt's terms at `params` and the gradient of the weighted L_opt with respect to every
    /// person's 81 parameters (columns of `BodyParams::to_vector`), as the optimiser computes
    /// it; for checks against finite differences.
    pub fn value_and_gradient(
        &self,
        params: &[BodyParams],
    ) -> Result<(Terms, Vec<Vec<f64>>), ObjectiveError> {
        let mut states = self.states(params, None)?;
        let eval = self.evaluate(&mut states, TermMask::ALL)?;
        let columns: Vec<usize> = (0..self.model.parameter_count()).collect();
        let d = self.derivatives(&states, &eval, TermMask::ALL, 0.005, &columns)?;
        Ok((eval.terms, d.into_iter().map(|(g, _)| g).collect()))
    }

    /// L_opt's terms at `params`.
    pub fn terms(&self, params: &[BodyParams]) -> Result<Terms, ObjectiveError> {
        let mut states = self.states(params, None)?;
        Ok(self.evaluate(&mut states, TermMask::ALL)?.terms)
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

    /// Two neutral bodies 10 cm apart (overlapping), with one signature entry.
    fn overlapping_pair(model: &BodyModel) -> (Vec<BodyParams>, Vec<PairSignature>) {
        let a = model.neutral_params();
        let mut b = a.clone();
        b.translation[0] += 0.1;
        let pairs = vec![PairSignature {
            a: 0,
            b: 1,
            entries: vec![SignatureEntry {
                region_a: 3,
                region_b: 7,
                weight: 1.0,
            }],
        }];
        (vec![a, b], pairs)
    }

    #[test]
    fn an_evaluation_is_cut_short_exactly_when_it_passes_its_limit() {
        let model = BodyModel::load("../../models/body/anny_notoes.safetensors").expect("model");
        let topology = Topology::new(&model);
        let (params, pairs) = overlapping_pair(&model);
        let fresh = || {
            Objective::new(
                &model,
                &topology,
                None,
                params.clone(),
                pairs.clone(),
                Weights::default(),
            )
            .with_penetration_along_normal(true)
        };
        let objective = fresh();
        let mut states = objective.states(&params, None).expect("states");
        let full = objective
            .evaluate(&mut states, TermMask::ALL)
            .expect("evaluate");
        let value = full.terms.total(&objective.weights);
        assert!(full.terms.penetration > 0.0, "the bodies overlap");
        let cheap = value - objective.weights.penetration * full.terms.penetration;
        // Below the limit: the same terms as without one.
        let objective = fresh();
        let within = objective
            .evaluate_below(&mut states, TermMask::ALL, value * 1.000001)
            .expect("evaluate")
            .expect("within its limit");
        assert_eq!(within.terms, full.terms);
        assert_eq!(within.inside.len(), full.inside.len());
        // Above it: cut short, whether by the cheap terms or within L_penet.
        for limit in [cheap * 0.5, cheap + 0.5 * (value - cheap), value * 0.999999] {
            let objective = fresh();
            let cut = objective
                .evaluate_below(&mut states, TermMask::ALL, limit)
                .expect("evaluate");
            assert!(cut.is_none(), "limit {limit} under the value {value}");
        }
    }
}
