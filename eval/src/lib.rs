//! `troupe eval`: runs a graph over a data set of `troupe synth` scenes (or plain images) and scores
//! every export stage of the graph against the ground truth, in the paper's form (docs/eval.md).
//!
//! - [`Dataset::open`] lists the scenes (folders with `scene.json` and `rgb.png`) or the images
//!   (`dataset`).
//! - [`GraphPlan::new`] finds the graph's `troupe-source` and `troupe-export` stages;
//!   [`run_graph`] runs it once over every scene with `troupe run ... --set ...` (`graph_run`).
//! - [`evaluate_export`] reads one export stage's files back (glTF axes undone, `exported`),
//!   matches predicted to ground-truth people (`matching`) and computes the figures per scene
//!   (`scores`, `contact_scores`, [`joints`]); [`summarise`] aggregates them per category
//!   (`summary`); [`tables`] prints them (side by side for several graphs); [`write_outputs`]
//!   writes `eval.json`, `eval.csv` (`report`) and the comparison picture (`plot`).
//! - [`sequence`]: on `troupe synth --video` data, identity switches, fragmentations, motion,
//!   acceleration and root errors per sequence from the per-frame matches.
//! - [`evaluate`] does all of it for the binaries, for one graph or several (`evaluation`).

mod contact_scores;
mod dataset;
mod error;
mod evaluation;
mod exported;
mod graph_run;
pub mod joints;
mod matching;
mod plot;
mod report;
mod scores;
pub mod sequence;
mod summary;

pub use dataset::{Dataset, Item, Sequence};
pub use error::EvalError;
pub use evaluation::{evaluate, exit_code, graph_labels, load_model, run_dir, say, Evaluation};
pub use exported::{read_export, PredictedFrame, PredictedPerson};
pub use graph_run::{export_dir, run_graph, troupe_executable, GraphPlan};
pub use matching::{match_people, silhouette, silhouette_iou, similarities, MIN_MATCH_SIMILARITY};
pub use report::{tables, write_outputs, ExportResults, GraphResults, Report, REPORT_FORMAT};
pub use scores::{
    evaluate_export, evaluate_item, EvalOptions, PairScores, PenetrationScores, PersonScores,
    SceneScores, Scores,
};
pub use summary::{summarise, ContactSummary, Summary};
