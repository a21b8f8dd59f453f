//! Errors of the body crate. Every message names the file and the problem and, where there is
//! one, the fix.

use std::path::PathBuf;

/// The fix for a damaged or outdated body model file.
pub const REEXPORT_HINT: &str =
    "re-create it with `python3 tools/export_body_model.py` (see tools/README.md)";

/// Loading a body model file failed.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    /// The file could not be read (missing, unreadable).
    #[error(
        "cannot read body model file {path}: {source}; the shipped models live in models/body/"
    )]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The file is not a valid safetensors file (for example truncated).
    #[error("body model file {path} is corrupt or truncated ({reason}); {REEXPORT_HINT}")]
    Corrupt { path: PathBuf, reason: String },
    /// The file is a safetensors file of another kind.
    #[error(
        "{path} is not a Troupe body model file (format {found:?}, expected \"troupe-body-model\")"
    )]
    WrongFormat {
        path: PathBuf,
        found: Option<String>,
    },
    /// The file was written by another version of the exporter.
    #[error("body model file {path} has format version {found}, this build reads version {expected}; {REEXPORT_HINT}")]
    WrongVersion {
        path: PathBuf,
        found: String,
        expected: u32,
    },
    /// A tensor or metadata entry is missing or has the wrong type or shape.
    #[error("body model file {path}: {what}; {REEXPORT_HINT}")]
    Invalid { path: PathBuf, what: String },
}

/// Parameters that do not fit the model.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParamsError {
    #[error("{what}: expected {expected} values, got {found}")]
    Count {
        what: &'static str,
        expected: usize,
        found: usize,
    },
    #[error("{what} contains a non-finite value")]
    NotFinite { what: &'static str },
    #[error("vertex index {index} out of range (the model has {count} vertices)")]
    VertexIndex { index: u32, count: usize },
    #[error("the rest body was made for another shape than params.shape")]
    ShapeMismatch,
}
