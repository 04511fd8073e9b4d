//! Pictures and reports: the configuration picture (the paper's Fig. 1).

pub mod figures;
pub mod picture;
pub mod reproduce;
