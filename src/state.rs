//! The flat state of a simulation (MODEL.md): tracked positions, diameters, charges, the box
//! (L, γ), the field E, and the potential's parameters. Everything else is a function of it.

use crate::geometry::LeesEdwardsBox;
use crate::Error;

/// The potential's parameters and their ranges, and the two disk sizes, live with the
/// potential (they define the model); a state carries them.
pub use crate::potential::{PotentialParams, LARGE_DIAMETER, SMALL_DIAMETER};

/// Largest |γ| accepted: the minimum image subtracts m γ L, whose rounding ε|γ|L must stay far
/// below the contact overlaps (~10⁻³ d) and the forces' resolution.
pub(crate) const MAX_ABS_STRAIN: f64 = 100.0;
/// Largest field component |E^α| accepted [q/d²]: the packings flow at |E| ~ 20; beyond this the
/// field energy −Σ q r·E swamps the precision of the pair energies that the minimizers compare.
pub(crate) const MAX_ABS_FIELD: f64 = 1e6;
/// Largest tracked coordinate accepted, in box lengths: a separation r_j − r_i of coordinates of
/// size X loses ε X to rounding (2 × 10⁻¹⁶ X), here at most ~10⁻¹⁰ d for the paper's box.
pub(crate) const MAX_POSITION_IN_BOXES: f64 = 1e4;

/// `strain_xy` within [`MAX_ABS_STRAIN`], else the reason.
pub(crate) fn check_strain(g: f64) -> std::result::Result<(), String> {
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
pub(crate) fn check_field(e: f64) -> std::result::Result<(), String> {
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
pub(crate) fn check_coordinate(x: f64, length: f64) -> std::result::Result<(), String> {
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
    /// The diameter of this species [d].
    pub(crate) fn diameter(self) -> f64 {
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
    pub(crate) fn label(self) -> &'static str {
        match self {
            Species::A => "A",
            Species::B => "B",
        }
    }
    /// Parse "A" or "B".
    pub(crate) fn from_label(s: &str) -> Option<Self> {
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
    /// Tracked positions r_i \[d\] (never wrapped during a protocol).
    pub positions: Vec<[f64; 2]>,
    /// Diameters d_i \[d\].
    pub diameters: Vec<f64>,
    /// Charges q_i \[q\], ±1.
    pub charges: Vec<f64>,
    /// The Lees–Edwards box (L, γ).
    pub cell: LeesEdwardsBox,
    /// External field E = (E^x, E^y) [q/d²].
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
    pub(crate) fn species(&self, i: usize) -> Species {
        Species::from_diameter(self.diameters[i]).expect("validated state has only A/B diameters")
    }

    /// Total disk area Σ π d_i²/4 [d²].
    pub(crate) fn disk_area(&self) -> f64 {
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

    /// Check that this is a state of the model (MODEL.md, "Units and particles" and "Box"): one
    /// diameter and one charge per position; a box side L > 0, |γ| ≤ `MAX_ABS_STRAIN`, field
    /// components within `MAX_ABS_FIELD` and the potential's parameters positive and in their
    /// ranges; every coordinate within `MAX_POSITION_IN_BOXES` box lengths of the origin, every
    /// diameter 1.0 or 1.4, every charge ±1; N a positive multiple of 4, half small and half large,
    /// each size class neutral. The first fault found is returned with its place, so that a
    /// reader can name the line and the Python bindings the array element; the checks that need
    /// the neighbour machinery (the interaction range against the box, coincident particles)
    /// are `io::validate_state`'s.
    pub fn validate(&self) -> std::result::Result<(), StateFault> {
        let n = self.n();
        let fault = |place, message| Err(StateFault { place, message });
        if self.diameters.len() != n || self.charges.len() != n {
            let message = format!(
                "{n} positions, {} diameters and {} charges: one of each per particle",
                self.diameters.len(),
                self.charges.len()
            );
            return fault(Place::Lengths, message);
        }
        let length = self.cell.length;
        if !(length.is_finite() && length > 0.0) {
            return fault(Place::BoxLength, format!("box side L = {length:?} must be a positive finite number"));
        }
        check_strain(self.cell.strain_xy).or_else(|m| fault(Place::Strain, m))?;
        for &e in &self.field {
            check_field(e).or_else(|m| fault(Place::Field, m))?;
        }
        self.params.validate().map_err(|e| {
            let message = match e {
                Error::InvalidState(m) => m,
                other => other.to_string(),
            };
            StateFault { place: Place::Parameters, message }
        })?;
        self.params.check_range().or_else(|m| fault(Place::Parameters, m))?;
        for (i, p) in self.positions.iter().enumerate() {
            for (axis, &x) in p.iter().enumerate() {
                check_coordinate(x, length).or_else(|m| fault(Place::Position { particle: i, axis }, m))?;
            }
        }
        for (i, &d) in self.diameters.iter().enumerate() {
            if Species::from_diameter(d).is_none() {
                let message = format!(
                    "diameter {d:?} is not one of the model's two: a disk is small (diameter {SMALL_DIAMETER:?}, \
                     species A) or large (diameter {LARGE_DIAMETER:?}, species B)"
                );
                return fault(Place::Diameter(i), message);
            }
        }
        for (i, &q) in self.charges.iter().enumerate() {
            if q != 1.0 && q != -1.0 {
                return fault(Place::Charge(i), format!("charge {q:?} is not ±1: every disk carries +1 or -1"));
            }
        }
        State::check_count(n).or_else(|m| fault(Place::Count, m))?;
        self.check_composition().or_else(|m| fault(Place::Composition, m))
    }

    /// N a positive multiple of 4, the model's rule for a number of particles, else the
    /// reason: half the disks small and half large, each half +1 and half −1. What a state's
    /// [`validate`](Self::validate) checks, and what `prepare` and a study check of the N they
    /// are asked for.
    pub(crate) fn check_count(n: usize) -> std::result::Result<(), String> {
        let needs = "the model needs N/2 small and N/2 large disks, each half +1 and half -1";
        if n == 0 {
            Err(format!("N = 0 particles: N must be a positive multiple of 4 ({needs})"))
        } else if !n.is_multiple_of(4) {
            Err(format!("N = {n} particles is not a multiple of 4: {needs}"))
        } else {
            Ok(())
        }
    }

    /// 50:50 in size and neutral within each size class, for diameters and charges already
    /// checked one by one (each diameter one of the two, each charge ±1).
    fn check_composition(&self) -> std::result::Result<(), String> {
        let n = self.n();
        let (mut n_small, mut q_small, mut q_large) = (0usize, 0i64, 0i64);
        for (&d, &q) in self.diameters.iter().zip(&self.charges) {
            let q = if q > 0.0 { 1 } else { -1 };
            if Species::from_diameter(d) == Some(Species::A) {
                n_small += 1;
                q_small += q;
            } else {
                q_large += q;
            }
        }
        if 2 * n_small != n {
            return Err(format!(
                "composition is {n_small} small (A) and {} large (B) disks: it must be 50:50, {} of each",
                n - n_small,
                n / 2
            ));
        }
        if q_small != 0 || q_large != 0 {
            return Err(format!(
                "not neutral within each size class: the small (A) disks carry total charge {q_small}, the large \
                 (B) disks {q_large}; each class needs as many +1 as -1 charges"
            ));
        }
        Ok(())
    }
}

/// Where a state breaks the model ([`State::validate`]): what a reader of a file maps to a line
/// and the Python bindings to an argument.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Place {
    /// The lengths of the positions, diameters and charges.
    Lengths,
    /// The box side L.
    BoxLength,
    /// The shear strain γ.
    Strain,
    /// The field (E^x, E^y).
    Field,
    /// The potential's parameters (the message names them by their keys).
    Parameters,
    /// Coordinate `axis` (0: x, 1: y) of particle `particle`.
    Position {
        /// The particle (0-based).
        particle: usize,
        /// 0 for x, 1 for y.
        axis: usize,
    },
    /// The diameter of a particle (0-based).
    Diameter(usize),
    /// The charge of a particle (0-based).
    Charge(usize),
    /// The number of particles N.
    Count,
    /// The composition as a whole: 50:50 in size, neutral per size class.
    Composition,
    /// The interaction range against the box.
    Range,
    /// Two particles (0-based, the first the smaller) that coincide.
    Pair(usize, usize),
}

/// A fault of a state: where it is and what is wrong, in words a user can act on.
#[derive(Debug, Clone, PartialEq)]
pub struct StateFault {
    /// Where.
    pub place: Place,
    /// What is wrong.
    pub message: String,
}

impl std::fmt::Display for StateFault {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.place {
            Place::Position { particle, axis } => {
                write!(f, "particle {particle} ({}): {}", ["x", "y"][axis.min(1)], self.message)
            }
            Place::Diameter(i) | Place::Charge(i) => write!(f, "particle {i}: {}", self.message),
            Place::Pair(i, j) => write!(f, "particles {i} and {j}: {}", self.message),
            _ => f.write_str(&self.message),
        }
    }
}

impl From<StateFault> for Error {
    fn from(fault: StateFault) -> Self {
        Error::InvalidState(fault.to_string())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Eight disks of the model in a box of side 30: 4 small and 4 large, each class neutral.
    fn eight() -> State {
        State {
            positions: (0..8).map(|i| [3.0 * i as f64, 1.0 + i as f64]).collect(),
            diameters: [SMALL_DIAMETER, LARGE_DIAMETER].iter().flat_map(|&d| [d; 4]).collect(),
            charges: [1.0, -1.0].repeat(4),
            cell: LeesEdwardsBox::new(30.0, 0.0),
            field: [0.0, 0.0],
            params: PotentialParams::default(),
        }
    }

    fn place_of(s: &State) -> Place {
        s.validate().expect_err("a fault").place
    }

    #[test]
    fn each_fault_is_found_at_its_place() {
        assert_eq!(eight().validate(), Ok(()));
        let mut s = eight();
        s.charges.pop();
        assert_eq!(place_of(&s), Place::Lengths);
        let mut s = eight();
        s.cell = LeesEdwardsBox::new(0.0, 0.0);
        assert_eq!(place_of(&s), Place::BoxLength);
        let mut s = eight();
        s.cell = LeesEdwardsBox::new(30.0, 1e3);
        assert_eq!(place_of(&s), Place::Strain);
        let mut s = eight();
        s.field[1] = f64::INFINITY;
        assert_eq!(place_of(&s), Place::Field);
        let mut s = eight();
        s.positions[3][1] = f64::NAN;
        assert_eq!(place_of(&s), Place::Position { particle: 3, axis: 1 });
        let mut s = eight();
        s.diameters[6] = 1.2;
        assert_eq!(place_of(&s), Place::Diameter(6));
        let mut s = eight();
        s.charges[5] = 2.0;
        assert_eq!(place_of(&s), Place::Charge(5));
        let mut s = eight();
        s.positions.truncate(6);
        s.diameters.truncate(6);
        s.charges.truncate(6);
        assert_eq!(place_of(&s), Place::Count);
        // One small disk made large: 3 small and 5 large.
        let mut s = eight();
        s.diameters[0] = LARGE_DIAMETER;
        assert_eq!(place_of(&s), Place::Composition);
        // 50:50, but the small disks all +1 and the large all −1.
        let mut s = eight();
        s.charges = [[1.0; 4], [-1.0; 4]].concat();
        let fault = s.validate().unwrap_err();
        assert_eq!(fault.place, Place::Composition);
        assert!(fault.message.contains("small (A) disks carry total charge 4"), "{}", fault.message);
    }

    #[test]
    fn a_parameter_fault_names_its_key_and_a_particle_fault_its_particle() {
        let mut s = eight();
        s.params.kn = -1.0;
        let fault = s.validate().unwrap_err();
        assert_eq!(fault.place, Place::Parameters);
        // The parameters' own message, not wrapped in another error's.
        assert!(fault.message.starts_with("kn = -1 must be"), "{}", fault.message);
        let mut s = eight();
        s.charges[5] = 2.0;
        let e: Error = s.validate().unwrap_err().into();
        assert_eq!(e.to_string(), "invalid state: particle 5: charge 2.0 is not ±1: every disk carries +1 or -1");
    }

    #[test]
    fn the_count_rule_is_a_positive_multiple_of_4() {
        assert!(State::check_count(4).is_ok() && State::check_count(1000).is_ok());
        for n in [2, 6, 1002] {
            let m = State::check_count(n).unwrap_err();
            assert!(m.starts_with(&format!("N = {n} particles is not a multiple of 4")), "{m}");
        }
        assert!(State::check_count(0).unwrap_err().contains("positive multiple of 4"));
    }
}
