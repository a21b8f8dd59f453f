//! The stage's configuration (the `config` table of the refine stage in a graph file).

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::objective::{Objective, Weights, DEFAULT_CONTACT_TOLERANCE_M};
use crate::solve::{PhaseOptions, SolveOptions};

/// How signature entries weight L_contact's region pairs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SignatureWeighting {
    /// C(r1, r2) = 1 where the predicted probability is at least `signature_threshold`, else 0
    /// (the paper's binary signature).
    Threshold,
    /// C(r1, r2) = the predicted probability where it is at least `signature_threshold`.
    Probability,
}

/// Everything the refine stage can be told. Paths are relative to the folder the run starts in
/// (the repository root).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RefineConfig {
    /// Body model of the refinement and of the emitted meshes (the 12,272-vertex `notoes`).
    pub body_model: PathBuf,
    /// Body model of phase 1 (translations alone), e.g. the 1,229-vertex
    /// `models/body/anny_notoes_collapse10pc.safetensors`: a coarser topology of the same model,
    /// whose translations start phase 2 on `body_model`. Faster, less accurate (README); None
    /// (default): phase 1 on `body_model`.
    pub translation_body_model: Option<PathBuf>,
    /// GMM pose prior (`troupe_body::prior::PosePrior`); L_gmm is 0 when the file is missing
    /// (a warning says so).
    pub prior: PathBuf,
    /// The paper's lambda_c, lambda_p, lambda_g, lambda_r.
    pub weights: Weights,
    /// A pair is refined when its contact probability is at least this (else left as it is).
    pub pair_threshold: f32,
    /// Signature entries below this probability are 0.
    pub signature_threshold: f32,
    /// Binary signature (the paper) or weighting by the probability.
    pub signature_weighting: SignatureWeighting,
    /// false: D(r1, r2) is the paper's sum over both regions' face centres; true: divided by
    /// their number (a mean distance, independent of the regions' sizes).
    pub contact_mean: bool,
    /// Tolerance (metres) of L_contact's hinge: each face centre's distance counts as
    /// `max(0, d - tol)`, so regions that touch (closest distances under `tol`) are satisfied;
    /// 0 is the paper's D exactly.
    pub contact_tolerance_m: f64,
    /// Share of each region's face centres that D sums over (the closest to the other region,
    /// reweighted so that the sum keeps its scale); 1: all of them (the paper).
    pub contact_share: f64,
    /// Weight of each region pair's closest face-centre distance next to D (both directions,
    /// hinged; [`crate::Objective::contact_closest`]); 0: D alone (the paper).
    pub contact_closest: f64,
    /// Penetration depth along each vertex's own inward normal instead of to the closest surface
    /// point ([`crate::Objective::penetration_along_normal`]).
    pub penetration_along_normal: bool,
    /// Phase 1: translations alone by L_contact (the paper's first equation).
    pub translation: PhaseOptions,
    /// Phase 2: pose, shape and translation by L_opt.
    pub joint: PhaseOptions,
    /// Smallest distance (metres) of the reweighted L1 terms in the optimiser's model (the
    /// objective itself stays exact).
    pub distance_floor_m: f64,
    /// Initial Levenberg-Marquardt damping.
    pub initial_damping: f64,
    /// Phase 1 by lambda_c L_contact + lambda_p L_penet instead of L_contact alone (the paper).
    pub translation_penetration: bool,
    /// Phase 1 moves each person's root along its camera ray only (one depth value per person,
    /// keeping the image alignment) instead of a free 3D translation.
    pub translation_ray: bool,
    /// After an accepted step, up to this many tries of twice the step, kept while L_opt (or
    /// phase 1's objective) keeps falling; the next iteration's first trial starts at half the
    /// length reached.
    pub step_expansions: usize,
}

impl RefineConfig {
    /// The paper's L_contact and weights exactly (D summed over every face centre, no hinge,
    /// weights 500, 10, 0.001, 100), the rest as the defaults.
    pub fn paper() -> Self {
        Self {
            weights: Weights::paper(),
            contact_mean: false,
            contact_tolerance_m: 0.0,
            contact_share: 1.0,
            contact_closest: 0.0,
            penetration_along_normal: false,
            ..Self::default()
        }
    }

    /// `objective` with this config's L_contact and L_penet options (hinge, share, closest term,
    /// penetration direction); the signature normalisation of `contact_mean` is the caller's.
    pub fn configure<'a>(&self, objective: Objective<'a>) -> Objective<'a> {
        objective
            .with_contact_tolerance(self.contact_tolerance_m)
            .with_contact_share(self.contact_share)
            .with_contact_closest(self.contact_closest)
            .with_penetration_along_normal(self.penetration_along_normal)
    }

    /// The optimiser's options.
    pub fn solve(&self) -> SolveOptions {
        SolveOptions {
            translation: self.translation,
            joint: self.joint,
            distance_floor_m: self.distance_floor_m,
            initial_damping: self.initial_damping,
            translation_penetration: self.translation_penetration,
            translation_ray: self.translation_ray,
            step_expansions: self.step_expansions,
        }
    }
}

impl Default for RefineConfig {
    fn default() -> Self {
        let d = SolveOptions::default();
        Self {
            body_model: "models/body/anny_notoes.safetensors".into(),
            translation_body_model: None,
            prior: "models/prior/pose_gmm.safetensors".into(),
            weights: Weights::default(),
            pair_threshold: 0.5,
            signature_threshold: 0.5,
            signature_weighting: SignatureWeighting::Threshold,
            contact_mean: true,
            contact_tolerance_m: DEFAULT_CONTACT_TOLERANCE_M,
            contact_share: 1.0,
            contact_closest: 10.0,
            penetration_along_normal: true,
            translation: d.translation,
            joint: d.joint,
            distance_floor_m: d.distance_floor_m,
            initial_damping: d.initial_damping,
            translation_penetration: d.translation_penetration,
            translation_ray: d.translation_ray,
            step_expansions: d.step_expansions,
        }
    }
}
