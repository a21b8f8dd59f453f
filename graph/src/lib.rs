//! Troupe's graph layer: graph files and their checking ([`file`]), stage config and its deep merge
//! ([`config`]), what stages say about themselves ([`describe`]), the launcher ([`launch`]), and the runtime that every stage binary uses
//! ([`stage`]) with its shared-memory edges ([`transport`]) and Rerun recording ([`recording`]).
//!
//! A run is a set of processes, one per stage. The launcher checks the graph file against each
//! stage's `--describe`, gives the run an id, and starts each stage with a [`stage::Launch`] in the
//! `TROUPE_LAUNCH` environment variable. Stages exchange messages of `troupe-schemas` through
//! iceoryx2 shared memory, one set of services per graph edge, all under the run's own file prefix.

pub mod cli;
pub mod config;
pub mod describe;
pub mod file;
pub mod launch;
pub mod layout;
pub mod recording;
pub mod remote;
pub mod signal;
pub mod stage;
pub mod transport;

pub use file::{load_graph, Override, QueuePolicy, ResolvedGraph};
pub use stage::{Context, Joined, Port, Stage, StageSpec};
