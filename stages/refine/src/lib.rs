//! Troupe's refinement (the paper's "Contact Map-based Refinement"): for each group of people
//! predicted to touch, minimise
//! `L_opt = lambda_c L_contact + lambda_p L_penet + lambda_g L_gmm + lambda_r L_reg`
//! over their pose, shape and translation, after a first phase that moves the translations
//! alone by L_contact. See the crate README for the definitions, choices and measurements.

pub mod config;
pub mod frame;
pub mod objective;
pub mod solve;

pub use config::{RefineConfig, SignatureWeighting};
pub mod log;
pub use frame::{
    load_prior, person_color, summary, FrameOutput, Group, GroupOutcome, RefineError, Refiner,
};
pub use objective::{
    normalise_by_faces, Objective, ObjectiveError, PairSignature, PoseEnergy, SignatureEntry,
    Terms, Topology, Weights, DEFAULT_CONTACT_TOLERANCE_M,
};
pub use solve::{
    refine_group, refine_group_with, GroupResult, IterationRecord, Phase, PhaseOptions,
    SolveOptions, Timings, DEEP_M,
};
