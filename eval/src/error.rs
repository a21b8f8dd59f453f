//! Why an evaluation could not run ([`EvalError`]).

use std::path::{Path, PathBuf};

/// Why an evaluation could not run.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// Bad command line.
    #[error("{0}")]
    Usage(String),
    /// SIGINT or SIGTERM arrived: the graph run was stopped (its stages and shared memory are
    /// gone) and nothing more was scored or written.
    #[error("stopped by a signal; {0}")]
    Stopped(String),
    /// The data set folder is missing or has nothing to evaluate.
    #[error("{path}: {why}")]
    Dataset {
        /// The folder.
        path: PathBuf,
        /// What is wrong and what is expected.
        why: String,
    },
    /// The graph file is unusable for evaluation.
    #[error("{path}: {why}")]
    Graph {
        /// The graph file.
        path: PathBuf,
        /// What is wrong.
        why: String,
    },
    /// `troupe run` failed.
    #[error("running {graph} failed ({status}); its output ends with:\n{tail}")]
    Run {
        /// The graph file.
        graph: PathBuf,
        /// Exit status.
        status: String,
        /// The last lines of its output.
        tail: String,
    },
    /// A file could not be read or written.
    #[error("{path}: {why}")]
    File {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        why: String,
    },
    /// Ground truth could not be read.
    #[error("{0}")]
    Truth(#[from] troupe_synth::SynthError),
    /// A metric failed.
    #[error("{scene}: {why}")]
    Metric {
        /// The scene.
        scene: String,
        /// What failed.
        why: String,
    },
}

pub(crate) fn file_error(path: &Path) -> impl Fn(String) -> EvalError + '_ {
    move |why| EvalError::File {
        path: path.to_path_buf(),
        why,
    }
}
