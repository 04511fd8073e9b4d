//! # chargran
//!
//! Plasticity of charged amorphous granular solids: 2D bidisperse Hertzian disks carrying ±1
//! charges with a damped, shifted and smoothed Coulomb interaction in a Lees–Edwards box,
//! driven quasi-statically by shear strain and by an electric field (Das, Hentschel, Procaccia,
//! *Plastic instabilities in charged granular systems*). The model and every convention are
//! fixed in MODEL.md. The modules form a layered graph without cycles, drawn in
//! ARCHITECTURE.md: the box ([`geometry`]), the state ([`state`], [`flat`], [`control`]), the
//! pair potential ([`potential`]), neighbour lists ([`neighbor`]), forces ([`observables`]),
//! the Hessian and its spectrum ([`hessian`], [`spectrum`]), the linear response
//! ([`response`]), minimizers ([`minimize`]), moduli ([`moduli`], [`numerical`]), branch
//! following and plastic events ([`branch`], [`events`]), protocols ([`protocols`]), files
//! ([`io`]) and the run directory, each of its files defined once ([`rundir`]); with the
//! default features, reports (`report`, feature `plot`) and the command-line program
//! (`commands`, feature `cli`). Progress goes to an [`observe::Observer`]: the library prints
//! nothing.
#![warn(missing_docs)]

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
pub mod testhook;

pub use error::{Error, Result};
