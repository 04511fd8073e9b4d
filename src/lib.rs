//! # chargran
//!
//! Plasticity of charged amorphous granular solids: 2D bidisperse Hertzian disks carrying ±1
//! charges with a damped, shifted and smoothed Coulomb interaction in a Lees–Edwards box,
//! driven quasi-statically by shear strain and by an electric field (Das, Hentschel, Procaccia,
//! *Plastic instabilities in charged granular systems*). The model and every convention are
//! fixed in MODEL.md.
//!
//! ## The face
//!
//! The crate root re-exports what a caller needs to read a configuration, relax it, run the
//! protocols and studies and read their results:
//!
//! - the state and its parameters: [`State`], [`PotentialParams`], [`Control`] (the driving
//!   parameter: γ, E^x or E^y);
//! - configurations: [`read_extxyz`], [`write_extxyz`];
//! - forces and relaxation: [`ForceField`] (potential and neighbour list), [`Solver`] (how the
//!   Hessian is factorized), [`relax`] with [`RelaxOptions`], giving [`Relaxed`] and its
//!   [`MinReport`];
//! - packings: [`prepare`] with [`PrepareOptions`], giving a [`PrepareSummary`];
//! - AQS ramps into run directories: [`RampRequest`] (a new shear or field ramp, resolved to
//!   [`RampSettings`]), [`start_ramp`], [`resume_ramp`], giving a [`RampSummary`];
//! - studies: [`read_study`] ([`StudyFile`]), [`open_study`] ([`ResolvedStudy`]),
//!   [`run_study`] ([`Tally`]);
//! - run directories: [`read_steps`] ([`Steps`] of [`StepRow`]s), [`read_events`]
//!   ([`EventRecord`]s), [`read_settings`];
//! - progress: [`Observer`] ([`Silent`] ignores it): the library prints nothing;
//! - errors: [`Error`], [`Result`].
//!
//! ```
//! use chargran::{read_extxyz, read_steps, relax, start_ramp, write_extxyz};
//! use chargran::{Control, ForceField, RampRequest, RelaxOptions, Silent, Solver};
//!
//! // A packing of N = 1000 disks, relaxed.
//! let input = std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/examples/packing_seed21.xyz"));
//! let mut state = read_extxyz(input)?;
//! let mut ff = ForceField::new(&state)?;
//! let relaxed = relax(&mut state, &mut ff, &Solver::default(), &RelaxOptions::default(), None)?;
//! println!("U = {:.6}, λ_min = {:.4e}", relaxed.report.energy, relaxed.report.lambda_min);
//!
//! // One AQS shear step (Δγ = 10⁻⁴, the default) from it, into a run directory.
//! let base = std::env::temp_dir().join(format!("chargran-face-{}", std::process::id()));
//! let (start, run) = (base.with_extension("xyz"), base.join("shear"));
//! let _ = std::fs::remove_dir_all(&base);
//! write_extxyz(&start, &state)?;
//! let request = RampRequest { steps: Some(1), ..RampRequest::new(Control::StrainXy, start.clone()) };
//! let summary = start_ramp(&request.resolve(&state)?, &run, false, &Silent)?;
//! let steps = read_steps(&run.join("steps.csv"))?;
//! let last = steps.rows().last().expect("a row per step");
//! println!("γ = {:e}, σ_xy = {:.6}, events: {}", last.strain_xy, last.stress_xy, summary.events);
//! # std::fs::remove_dir_all(&base).ok();
//! # std::fs::remove_file(&start).ok();
//! # Ok::<(), chargran::Error>(())
//! ```
//!
//! Everything else is in the modules, which form a layered graph without cycles, drawn in
//! ARCHITECTURE.md: the box ([`geometry`]), the state ([`state`], [`flat`], [`control`]), the
//! pair potential ([`potential`]), neighbour lists ([`neighbor`]), forces ([`observables`]),
//! the Hessian and its spectrum ([`hessian`], [`spectrum`]), the linear response
//! ([`response`]), minimizers ([`minimize`]), moduli ([`moduli`], [`numerical`]), branch
//! following and plastic events ([`branch`], [`events`]), protocols ([`protocols`]), studies
//! ([`study`]), files ([`io`]) and the run directory, each of its files defined once
//! ([`rundir`]); with the default features, reports (`report`, feature `plot`) and the
//! command-line program (`commands`, feature `cli`). Progress goes to an [`observe::Observer`]:
//! the library prints nothing.
#![warn(missing_docs)]
// Without the program (`cli`), the items of the library that only the program drives (study
// summaries and Slurm arrays, sparse Hessian files, …) are unused.
#![cfg_attr(not(feature = "cli"), allow(dead_code, unused_imports))]

pub mod branch;
#[cfg(feature = "cli")]
pub mod commands;
pub mod control;
pub mod error;
pub mod events;
pub mod flat;
pub mod geometry;
pub mod hessian;
pub mod io;
pub mod minimize;
pub mod moduli;
pub mod neighbor;
pub mod numerical;
pub mod observables;
pub mod observe;
pub mod potential;
pub mod protocols;
#[cfg(feature = "plot")]
pub mod report;
pub mod response;
pub mod rundir;
pub mod sparse;
pub mod spectrum;
pub mod state;
pub mod study;
#[doc(hidden)]
pub mod testhook;

pub use control::Control;
pub use error::{Error, Result};
pub use io::{read_extxyz, write_extxyz};
pub use minimize::{relax, MinReport, RelaxOptions, Relaxed};
pub use observables::ForceField;
pub use observe::{Observer, Silent};
pub use potential::PotentialParams;
pub use protocols::prepare::{prepare, PrepareOptions, PrepareSummary};
pub use protocols::ramp::{resume as resume_ramp, start as start_ramp, RampSummary};
pub use protocols::request::RampRequest;
pub use rundir::{read_events, read_settings, read_steps, EventRecord, RampSettings, StepRow, Steps};
pub use spectrum::Solver;
pub use state::State;
pub use study::{open_study, read_study, run_study, ResolvedStudy, StudyFile, Tally};
