//! Protocols of the paper (MODEL.md, "Protocols"): plain functions over a state that emit
//! records. `prepare` makes the initial packings.

pub mod prepare;
pub mod ramp;
