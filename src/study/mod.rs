//! Studies beyond the paper (README, "Studies"): a study file describes packings, a chain of
//! protocols and an analysis, with lists that sweep; it expands into units (one packing and its
//! chain each) that run locally side by side (`study run`) or as a Slurm job array (`study
//! slurm`, each task `study unit`), and `collect` gathers their results into tables. A study
//! may also hold several named chains (`[[chain]]`), as the paper's own runs do
//! ([`examples`]: the bundled study files, `paper` among them).

pub mod collect;
pub mod examples;
pub mod expand;
pub mod file;
pub mod run;
pub mod slurm;

pub use expand::{expand, PackingParams, ProtocolParams, ResolvedStudy, Unit};
pub use file::{parse_study, read_study, StudyFile};
pub use run::{open_study, read_resolved, run_study, run_unit, unit_state, Outcome, Packings, Tally, UnitState};
