//! Studies beyond the paper (docs/studies.md, "Studies"): a study file describes packings, a chain of
//! protocols and an analysis, with lists that sweep; it expands into units (one packing and its
//! chain each) that run locally side by side (`study run`) or as a Slurm job array (`study
//! slurm`, each task `study unit`), and `collect` gathers their results into tables. A study
//! may also hold several named chains (`[[chain]]`), as the paper's own runs do
//! (`examples`: the bundled study files, `paper` among them).

pub(crate) mod collect;
pub(crate) mod examples;
pub mod expand;
pub(crate) mod file;
pub mod run;
pub(crate) mod slurm;

pub use expand::{expand, PackingParams, ProtocolParams, ResolvedStudy, Unit};
pub use file::{parse_study, read_study, Analysis, ChainSweep, PackingSweep, ProtocolSweep, StudyFile};
pub use run::{open_study, read_resolved, run_study, Tally};
pub(crate) use run::{run_unit, unit_state, Packings, UnitState};
