//! The stage's configuration (the `config` table of the refine stage in a graph file).

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::objective::{Objective, Weights, DEFAULT_CONTACT_TOLERANCE_M};
use crate::solve::SolveOptions;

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
    /// The optimiser's options ([`SolveOptions`]: `translation`, `joint`, `distance_floor_m`,
    /// `initial_damping`, `translation_penetration`, `translation_ray`, `step_expansions`,
    /// `expansion_ratio`), keys of this table itself (flattened), not a `solve` table.
    #[serde(flatten)]
    pub solve: SolveOptions,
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
}

impl Default for RefineConfig {
    fn default() -> Self {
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
            solve: SolveOptions::default(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::solve::PhaseOptions;

    #[test]
    fn the_solve_options_are_keys_of_the_config_table_itself() {
        let json = serde_json::to_value(RefineConfig::default()).unwrap();
        let keys: Vec<&str> = json
            .as_object()
            .unwrap()
            .keys()
            .map(|k| k.as_str())
            .collect();
        for key in [
            "translation",
            "joint",
            "distance_floor_m",
            "initial_damping",
            "translation_penetration",
            "translation_ray",
            "step_expansions",
            "expansion_ratio",
        ] {
            assert!(keys.contains(&key), "{key} in {keys:?}");
        }
        assert!(!keys.contains(&"solve"), "{keys:?}");
        let config: RefineConfig = serde_json::from_value(serde_json::json!({
            "joint": { "iterations": 30 },
            "step_expansions": 1,
            "contact_closest": 3,
        }))
        .unwrap();
        assert_eq!(config.solve.joint.iterations, 30);
        // Keys left out take the defaults (a table's missing keys its own type's, as before;
        // graph files arrive with every key, the graph check fills them in from `--describe`).
        assert_eq!(
            config.solve.translation,
            SolveOptions::default().translation
        );
        assert_eq!(
            config.solve.joint.max_damping,
            PhaseOptions::default().max_damping
        );
        assert_eq!(config.solve.step_expansions, 1);
        assert_eq!(config.contact_closest, 3.0);
        assert_eq!(
            serde_json::from_value::<RefineConfig>(json).unwrap(),
            RefineConfig::default()
        );
    }

    #[test]
    fn an_unknown_key_is_refused() {
        for bad in [
            serde_json::json!({ "step_expansion": 1 }),
            serde_json::json!({ "solve": { "step_expansions": 1 } }),
            serde_json::json!({ "joint": { "iteration": 1 } }),
        ] {
            let e = serde_json::from_value::<RefineConfig>(bad.clone());
            assert!(e.is_err(), "{bad} accepted");
        }
    }
}
