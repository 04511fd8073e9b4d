//! The flat state of a simulation (MODEL.md): tracked positions, diameters, charges, the box
//! (L, γ), the field E, and the potential's parameters. Everything else is a function of it.

use crate::geometry::LeesEdwardsBox;
use crate::{Error, Result};

/// The potential's parameters and their ranges, and the two disk sizes, live with the
/// potential (they define the model); a state carries them.
pub use crate::potential::{PotentialParams, LARGE_DIAMETER, MAX_ALPHA_RC, MAX_KN, MIN_RC, SMALL_DIAMETER};

/// Largest |γ| accepted: the minimum image subtracts m γ L, whose rounding ε|γ|L must stay far
/// below the contact overlaps (~10⁻³ d) and the forces' resolution.
pub const MAX_ABS_STRAIN: f64 = 100.0;
/// Largest field component |E^α| accepted [q/d²]: the packings flow at |E| ~ 20; beyond this the
/// field energy −Σ q r·E swamps the precision of the pair energies that the minimizers compare.
pub const MAX_ABS_FIELD: f64 = 1e6;
/// Largest tracked coordinate accepted, in box lengths: a separation r_j − r_i of coordinates of
/// size X loses ε X to rounding (2 × 10⁻¹⁶ X), here at most ~10⁻¹⁰ d for the paper's box.
pub const MAX_POSITION_IN_BOXES: f64 = 1e4;

/// `strain_xy` within [`MAX_ABS_STRAIN`], else the reason.
pub fn check_strain(g: f64) -> std::result::Result<(), String> {
    if g.is_finite() && g.abs() <= MAX_ABS_STRAIN {
        Ok(())
    } else {
        Err(format!(
            "strain γ = {g:?} is outside |γ| ≤ {MAX_ABS_STRAIN:?}, the range where the minimum image m γ L keeps \
             f64 precision"
        ))
    }
}

/// A field component within [`MAX_ABS_FIELD`], else the reason.
pub fn check_field(e: f64) -> std::result::Result<(), String> {
    if e.is_finite() && e.abs() <= MAX_ABS_FIELD {
        Ok(())
    } else {
        Err(format!(
            "field component {e:?} is outside |E| ≤ {MAX_ABS_FIELD:e} q/d², the range where the field energy \
             leaves the pair energies their f64 precision (the packings flow at |E| ~ 20)"
        ))
    }
}

/// A tracked coordinate within [`MAX_POSITION_IN_BOXES`] box lengths of the origin, else the reason.
pub fn check_coordinate(x: f64, length: f64) -> std::result::Result<(), String> {
    let limit = MAX_POSITION_IN_BOXES * length;
    if x.is_finite() && x.abs() <= limit {
        Ok(())
    } else {
        Err(format!(
            "coordinate {x:?} is outside |x| ≤ {MAX_POSITION_IN_BOXES:e} L = {limit:?}: so far from the origin a \
             separation loses more than 1e-16·|x| to rounding, beyond what the contacts resolve"
        ))
    }
}

/// Particle species: A (small, d = 1.0) or B (large, d = 1.4).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Species {
    /// Small disk, diameter 1.0.
    A,
    /// Large disk, diameter 1.4.
    B,
}

impl Species {
    /// The diameter of this species [length].
    pub fn diameter(self) -> f64 {
        match self {
            Species::A => SMALL_DIAMETER,
            Species::B => LARGE_DIAMETER,
        }
    }
    /// The value of the `Z` column of extended XYZ (MODEL.md): 1 for A, 2 for B.
    pub fn atomic_number(self) -> i64 {
        // Not elements: ASE needs some atomic number to build its Atoms (it refuses the labels
        // A and B as chemical symbols), and 1 and 2 keep the two sizes apart there.
        match self {
            Species::A => 1,
            Species::B => 2,
        }
    }

    /// The label written in the `species` column.
    pub fn label(self) -> &'static str {
        match self {
            Species::A => "A",
            Species::B => "B",
        }
    }
    /// Parse "A" or "B".
    pub fn from_label(s: &str) -> Option<Self> {
        match s {
            "A" => Some(Species::A),
            "B" => Some(Species::B),
            _ => None,
        }
    }
    /// The species of a diameter, if it is one of the two.
    pub fn from_diameter(d: f64) -> Option<Self> {
        if d == SMALL_DIAMETER {
            Some(Species::A)
        } else if d == LARGE_DIAMETER {
            Some(Species::B)
        } else {
            None
        }
    }
}

/// The complete state: what an extended XYZ file holds.
#[derive(Debug, Clone, PartialEq)]
pub struct State {
    /// Tracked positions r_i [length] (never wrapped during a protocol).
    pub positions: Vec<[f64; 2]>,
    /// Diameters d_i [length].
    pub diameters: Vec<f64>,
    /// Charges q_i [q], ±1.
    pub charges: Vec<f64>,
    /// The Lees–Edwards box (L, γ).
    pub cell: LeesEdwardsBox,
    /// External field E = (E^x, E^y) [q / length²].
    pub field: [f64; 2],
    /// Parameters of the paper's pair potential ([`crate::potential::PairPotential`]).
    pub params: PotentialParams,
}

impl State {
    /// Number of particles.
    pub fn n(&self) -> usize {
        self.positions.len()
    }

    /// Species of particle i (from its diameter).
    pub fn species(&self, i: usize) -> Species {
        Species::from_diameter(self.diameters[i]).expect("validated state has only A/B diameters")
    }

    /// Total disk area Σ π d_i²/4 [length²].
    pub fn disk_area(&self) -> f64 {
        self.diameters.iter().map(|d| std::f64::consts::PI * d * d / 4.0).sum()
    }

    /// Packing fraction φ = Σ π d_i²/4 / L².
    pub fn packing_fraction(&self) -> f64 {
        self.disk_area() / self.cell.area()
    }

    /// Positions flattened to the 2N vector of MODEL.md (index 2i + α).
    pub fn flat_positions(&self) -> Vec<f64> {
        self.positions.iter().flat_map(|p| [p[0], p[1]]).collect()
    }

    /// Check the physics invariants of MODEL.md: N a multiple of 4; diameters 1.0/1.4 in a 50:50
    /// ratio; charges ±1 and neutral within each size class; finite numbers; parameters positive.
    /// The cutoff-vs-box check lives with the neighbour list (it needs the skin).
    pub fn validate_composition(&self) -> Result<()> {
        let n = self.n();
        if self.diameters.len() != n || self.charges.len() != n {
            return Err(Error::InvalidState("positions, diameters and charges differ in length".into()));
        }
        if n == 0 || n % 4 != 0 {
            return Err(Error::InvalidState(format!(
                "N = {n} particles: N must be a positive multiple of 4 (50:50 sizes, each neutral)"
            )));
        }
        let (mut n_small, mut q_small, mut q_large) = (0usize, 0.0f64, 0.0f64);
        for i in 0..n {
            let d = self.diameters[i];
            let q = self.charges[i];
            if q != 1.0 && q != -1.0 {
                return Err(Error::InvalidState(format!("particle {i}: charge {q} is not ±1")));
            }
            match Species::from_diameter(d) {
                Some(Species::A) => {
                    n_small += 1;
                    q_small += q;
                }
                Some(Species::B) => q_large += q,
                None => {
                    return Err(Error::InvalidState(format!(
                        "particle {i}: diameter {d} is neither {SMALL_DIAMETER} nor {LARGE_DIAMETER}"
                    )))
                }
            }
        }
        if 2 * n_small != n {
            return Err(Error::InvalidState(format!(
                "composition is {n_small} small and {} large disks: it must be 50:50",
                n - n_small
            )));
        }
        if q_small != 0.0 || q_large != 0.0 {
            return Err(Error::InvalidState(format!(
                "not neutral within each size: total charge {q_small} on small disks, {q_large} on large"
            )));
        }
        if !(self.cell.length.is_finite() && self.cell.length > 0.0) {
            return Err(Error::InvalidState(format!("box length {} must be positive", self.cell.length)));
        }
        check_strain(self.cell.strain_xy).map_err(Error::InvalidState)?;
        for &e in &self.field {
            check_field(e).map_err(Error::InvalidState)?;
        }
        for p in &self.positions {
            for &x in p {
                check_coordinate(x, self.cell.length).map_err(Error::InvalidState)?;
            }
        }
        self.params.validate()?;
        self.params.check_range().map_err(Error::InvalidState)
    }
}
