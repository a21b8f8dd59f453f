//! The paper's L_opt, one file per term, and their derivatives through the body model:
//!
//! * [`contact`]: `L_contact = sum_(r1, r2) C(r1, r2) D(r1, r2)`, `D(r1, r2) = sum_(f1 in r1)
//!   min_(f2 in r2) |c(f1) - c(f2)| + sum_(f2 in r2) min_(f1 in r1) |c(f1) - c(f2)|`, `c(f)` the
//!   centre (mean of the three corners) of face `f`, for each pair of people with a signature (the
//!   paper's form: `contact_tolerance_m` 0, all face centres). Defaults of the stage: each summand
//!   hinged, `max(0, |c(f1) - c(f2)| - tol)`, and C divided by the regions' face counts
//!   ([`normalise_by_faces`]), so that D is a mean distance; optionally only the closest share of
//!   each region's face centres ([`Objective::with_contact_share`]); each region pair's closest
//!   distance added with weight `contact_closest` ([`Objective::with_contact_closest`]).
//! * [`penetration`]: `L_penet = sum_(v of a inside b) depth_b(v) + sum_(v of b inside a)
//!   depth_a(v)`, the depth being the distance to the closest point of the other surface (parry3d's
//!   inside test, the distance itself recomputed in f64 on the closest triangle), or along the
//!   vertex's own inward normal ([`Objective::with_penetration_along_normal`]).
//! * [`prior`]: `L_gmm = PosePrior::energy(body pose)` (through [`PoseEnergy`]).
//! * [`regularisation`]: `L_reg = |theta - theta_init|^2 + s |beta - beta_init|^2 + s_t |t -
//!   t_init|^2`, theta = global rotation and the 23 body bones (SMPL's 72 pose values), beta = the
//!   6 phenotypes, t the translation (s = 1, s_t = 0: the paper; [`Weights`]).
//!
//! This file holds what the terms share: the weights and their weighted sum ([`Terms::total`]),
//! the signatures, the posed people, one evaluation of the terms and the assembly of their
//! gradients and model Hessians per person.

use parry3d::shape::TriMesh as ParryMesh;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::sync::Mutex;
use troupe_body::{BodyModel, BodyParams, ParamsError, RestBody};

use rayon::prelude::*;

pub mod contact;
pub mod penetration;
pub mod prior;
pub mod regularisation;

use contact::Correspondence;
pub use contact::{normalise_by_faces, region_pair_faces, DEFAULT_CONTACT_TOLERANCE_M};
pub use penetration::Topology;
use penetration::{Hints, Inside, Snapshot};
pub use prior::PoseEnergy;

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
        self.weighted(w, TermMask::ALL)
    }

    /// The sum of the weighted terms in `mask`, in the order contact, penetration, prior,
    /// regularisation (0 when the mask is empty): L_opt with every term, a phase's objective with
    /// its own. The one place the weights meet the terms' values.
    pub(crate) fn weighted(&self, w: &Weights, mask: TermMask) -> f64 {
        [
            (mask.contact, w.contact * self.contact),
            (mask.penetration, w.penetration * self.penetration),
            (mask.prior, w.prior * self.prior),
            (mask.regularisation, w.regularisation * self.regularisation),
        ]
        .into_iter()
        .filter_map(|(on, v)| on.then_some(v))
        .reduce(|sum, v| sum + v)
        .unwrap_or(0.0)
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

/// Per person and vertex of a group: the gradient of the weighted vertex terms (L_contact, L_penet)
/// with respect to the vertex, the curvature of the optimiser's model there, and whether any term
/// acts on it (only those vertices' Jacobians are computed).
pub(crate) struct VertexForces {
    force: Vec<Vec<[f64; 3]>>,
    curvature: Vec<Vec<f64>>,
    touched: Vec<Vec<bool>>,
}

impl VertexForces {
    fn new(people: usize, vertices: usize) -> Self {
        Self {
            force: vec![vec![[0.0f64; 3]; vertices]; people],
            curvature: vec![vec![0.0f64; vertices]; people],
            touched: vec![vec![false; vertices]; people],
        }
    }

    /// Adds force `f` and curvature `s` to vertex `v` of person `p`.
    fn add(&mut self, p: usize, v: u32, f: [f64; 3], s: f64) {
        let v = v as usize;
        for (x, fd) in self.force[p][v].iter_mut().zip(f) {
            *x += fd;
        }
        self.curvature[p][v] += s;
        self.touched[p][v] = true;
    }
}

/// The value of the objective at one point, with the correspondences it found.
pub(crate) struct Evaluation {
    pub terms: Terms,
    pub correspondences: Vec<Correspondence>,
    pub inside: Vec<Inside>,
    pub contact_ms: f64,
    pub penetration_ms: f64,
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
    /// Per ordered pair, each vertex's last closest and exit triangles (bounds of the next
    /// queries; they never change a result).
    hints: Mutex<HashMap<(usize, usize), Hints>>,
}

// Vector arithmetic shared by the terms.

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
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
            hints: Mutex::new(HashMap::new()),
        }
    }

    /// Poses every person.
    pub(crate) fn states(
        &self,
        params: &[BodyParams],
        previous: Option<&[BodyState]>,
    ) -> Result<Vec<BodyState>, ObjectiveError> {
        // One person per task; the first error in the people's order.
        (0..params.len())
            .into_par_iter()
            .map(|i| BodyState::new(self.model, params[i].clone(), previous.map(|s| &s[i])))
            .collect::<Vec<_>>()
            .into_iter()
            .collect()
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
        terms.contact = self.contact_value(&correspondences);
        let contact_ms = t.elapsed().as_secs_f64() * 1e3;
        if mask.prior {
            if let Some(prior) = self.prior_value(states) {
                terms.prior = prior;
            }
        }
        if mask.regularisation {
            terms.regularisation = self.regularisation_value(states);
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
        terms.penetration = penetration::penetration_value(&inside);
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
        let mut forces = VertexForces::new(n, nv);
        if mask.contact {
            self.contact_forces(&eval.correspondences, floor, &mut forces);
        }
        if mask.penetration {
            self.penetration_forces(&eval.inside, floor, &mut forces);
        }
        let VertexForces {
            force,
            curvature,
            touched,
        } = forces;
        let cols = self.model.parameter_count();
        let m = columns.len();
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
            // L_reg and L_gmm act on the pose and shape columns directly (each entry of g and h
            // gains L_reg's part, then L_gmm's).
            if mask.regularisation {
                self.add_regularisation_derivatives(p, &states[p].params, columns, &mut g, &mut h);
            }
            if mask.prior {
                self.add_prior_derivatives(&states[p].params, columns, &mut g, &mut h);
            }
            Ok((g, h))
        };
        // One person per task; the first error in the people's order.
        (0..n)
            .into_par_iter()
            .map(per_person)
            .collect::<Vec<_>>()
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

    #[test]
    fn the_weighted_sum_takes_the_terms_of_its_mask_in_order() {
        let t = Terms {
            contact: 0.3,
            penetration: 0.7,
            prior: -11.0,
            regularisation: 0.05,
        };
        let w = Weights::default();
        let (c, p, g, r) = (
            w.contact * t.contact,
            w.penetration * t.penetration,
            w.prior * t.prior,
            w.regularisation * t.regularisation,
        );
        assert_eq!(t.total(&w).to_bits(), (c + p + g + r).to_bits());
        assert_eq!(
            t.weighted(&w, TermMask::ALL).to_bits(),
            t.total(&w).to_bits()
        );
        assert_eq!(
            t.weighted(&w, TermMask::CONTACT_PENETRATION).to_bits(),
            (c + p).to_bits()
        );
        assert_eq!(t.weighted(&w, TermMask::CONTACT).to_bits(), c.to_bits());
        let none = TermMask {
            contact: false,
            penetration: false,
            prior: false,
            regularisation: false,
        };
        assert_eq!(t.weighted(&w, none).to_bits(), 0.0f64.to_bits());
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
