//! Synthetic interacting, dressed people with exact ground truth (`troupe synth`).
//!
//! - [`garment`]: MakeHuman `.mhclo` clothing and hair bound to Anny's `notoes` body.
//! - [`loose`]: loose procedural garments (skirts, dresses, coats, wide trousers, hoodies, long
//!   hair) draped on the posed body by an XPBD cloth solver.
//! - [`scene`]: the deterministic scene generator (the paper's five categories, and `contact`:
//!   interactions composed procedurally from the pose prior, with hard negatives), its
//!   rendering and its ground truth.
//! - [`output`]: [`output::write_scene`] writes the folder layout of `docs/synth.md`.
//! - [`truth`]: [`truth::SceneTruth`] reads a scene folder back into the camera frame;
//!   [`truth::region_contacts`] is the contact definition, for evaluating predictions.

// Index loops over small fixed arrays (x, y, z; corners) read better than zipped iterators here.
#![allow(clippy::needless_range_loop)]

pub mod garment;
pub mod loose;
pub mod output;
pub mod rng;
pub mod scene;
pub mod truth;

use std::path::PathBuf;

/// Why synthetic data could not be made.
#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    /// A file could not be read or written.
    #[error("{path}: {message}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
    /// An asset file is malformed.
    #[error("{path}: {what}")]
    Asset {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        what: String,
    },
    /// The body model failed.
    #[error("body model: {0}")]
    Body(String),
    /// Rendering failed.
    #[error("rendering: {0}")]
    Render(String),
    /// A bad argument.
    #[error("{0}")]
    Usage(String),
}
