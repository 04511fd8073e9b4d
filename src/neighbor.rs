//! Neighbour lists.

/// Default Verlet skin [length]: pairs within cutoff + skin are listed.
pub const DEFAULT_SKIN: f64 = 0.5;
