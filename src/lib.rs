//! # chargran
//!
//! Plasticity of charged amorphous granular solids: 2D bidisperse Hertzian disks carrying ±1
//! charges with a damped, shifted and smoothed Coulomb interaction in a Lees–Edwards box,
//! driven quasi-statically by shear strain and by an electric field (Das, Hentschel, Procaccia,
//! *Plastic instabilities in charged granular systems*). The model and every convention are
//! fixed in MODEL.md; the module layout follows the paper:
//!
//! - [`potential`]: the pair potential Φ = Φ_elas + Φ_elec (paper Eqs. 1–5);
//! - [`geometry`]: the Lees–Edwards box and its minimum image;
//! - [`neighbor`]: cell lists and Verlet lists;
//! - [`state`]: the flat state (positions, diameters, charges, box, field);
//! - [`observables`]: energies, forces, stress, polarization;
//! - [`io`]: extended XYZ and `.npy`;
//! - [`rundir`]: the files of a run directory, each defined once.
#![warn(missing_docs)]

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
pub mod potential;
pub mod protocols;
pub mod report;
pub mod response;
pub mod rundir;
pub mod spectrum;
pub mod state;
pub mod testhook;

pub use error::{Error, Result};
