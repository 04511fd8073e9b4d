//! Protocols of the paper (MODEL.md, "Protocols"): plain functions over a state that emit
//! records. `prepare` makes the initial packings; `ramp` runs the AQS ramps, `request` resolves
//! a request for a new one (its defaults and its steps) into a ramp's settings.

pub mod prepare;
pub mod ramp;
pub mod request;
