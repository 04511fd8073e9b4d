//! Run directories (docs/run-directories.md, "Run directories"): the one definition of every file chargran
//! writes there and reads back.
//!
//! - [`steps`]: `steps.csv`, one [`StepRow`] per step, its header [`STEP_COLUMNS`], the
//!   reader [`read_steps`] and the appender that the checkpoint describes (`StepsFile`);
//! - `events`: `events.json` ([`EventRecord`], [`read_events`], `write_events`) and
//!   `stopped.json` ([`Stopped`]);
//! - `settings`: `run.toml` ([`RampSettings`], [`Provenance`], `RUN_FORMAT`);
//! - `checkpoint`: `checkpoint.json` (`Checkpoint`), and how a resume checks it and
//!   restores the files it covers;
//! - `directory`: which files are chargran's, the lock, and the rules for reusing a
//!   directory;
//! - [`trajectory`]: the snapshots as one multi-frame extended XYZ ([`write_trajectory`]);
//! - `json`: how the JSON files are written and read (key order, NaN as `null`, errors that
//!   name the key).
//!
//! Every file is written by the one atomic writer, `crate::io::write_text` (a temporary
//! beside the file, synced, then renamed over it); `steps.csv` is appended to and flushed row
//! by row.

pub(crate) mod checkpoint;
pub(crate) mod directory;
pub(crate) mod events;
pub(crate) mod json;
pub(crate) mod settings;
pub mod steps;
pub mod trajectory;

pub(crate) use checkpoint::{Checkpoint, CheckpointStates, CHECKPOINT_FILE};
pub use directory::RunLock;
pub(crate) use directory::{
    fingerprint, fingerprint_bytes, is_run_directory, prepare_new_run, remove_run_files, LOCK_FILE,
};
pub use events::{read_events, stopped_reason, write_stopped, EventFiles, EventRecord, Stopped};
pub(crate) use events::{read_vector_field, write_event_files, write_events, EVENTS_FILE, STOPPED_FILE};
pub(crate) use settings::{input_fingerprint, RUN_FORMAT, SETTINGS_FILE};
pub use settings::{read_settings, write_settings, Provenance, RampSettings, INPUT_FILE};
pub(crate) use steps::{analysed_note, detected_events, read_complete_steps, StepsFile, STEPS_FILE};
pub use steps::{read_steps, StepColumn, StepQuantity, StepRow, Steps, STEP_COLUMNS};
pub use trajectory::{snapshot_files, write_trajectory, Trajectory};
