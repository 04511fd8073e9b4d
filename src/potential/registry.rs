//! The registered pair potentials: the one place where a potential is added.
//!
//! A pair potential is Φ = Φ_elas + Φ_elec (MODEL.md, "Pair potential" and "Energy"): a contact
//! law and an electrostatic law, each a [`PairTerm`], kept apart because U_elas and U_elec are
//! reported apart. [`ContactLaw`] and [`ElectrostaticLaw`] list the laws (static dispatch, one
//! `match` per pair), [`REGISTRY`] the potentials: a name, the parameters (their info-line keys,
//! units and defaults) and how to build the potential from their values.
//!
//! To add a law (Yukawa instead of damped shifted Coulomb, say): write it as a [`PairTerm`] in a
//! module of its own beside `hertz.rs` and `harmonic.rs`, then here add its variant and the two
//! `match` arms, and a [`Registration`]. Every loop written over [`PairTerm`] then runs it: energy,
//! forces and stress by [`crate::observables::evaluate_reference`], the Hessian, the non-affine
//! force Ξ and μ_Born by [`crate::hessian`].
//!
//! What a registered potential reaches: those generic loops. The protocols, the minimizers and
//! the configuration files run the paper's model ([`super::PairPotential`], whose parameters are
//! [`PotentialParams`]); the registry's `hertz-dsf` is that same model through the generic loops,
//! the reference that the fast path is tested against.

use super::{Composite, DampedShiftedCoulomb, Harmonic, Hertz, Pair, PairTerm, PairTerms, Parameter, PotentialParams};

/// A contact law Φ_elas: one variant per law.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ContactLaw {
    /// Hertzian contact (paper Eq. 1).
    Hertz(Hertz),
    /// Harmonic contact (soft disks).
    Harmonic(Harmonic),
}

impl PairTerm for ContactLaw {
    #[inline(always)]
    fn terms(&self, r: f64, pair: &Pair) -> PairTerms {
        match self {
            ContactLaw::Hertz(t) => t.terms(r, pair),
            ContactLaw::Harmonic(t) => t.terms(r, pair),
        }
    }
    #[inline(always)]
    fn cutoff(&self, pair: &Pair) -> f64 {
        match self {
            ContactLaw::Hertz(t) => t.cutoff(pair),
            ContactLaw::Harmonic(t) => t.cutoff(pair),
        }
    }
}

/// An electrostatic law Φ_elec: one variant per law.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ElectrostaticLaw {
    /// Damped Coulomb shifted and smoothed at R_c (paper Eqs. 3–4), exact.
    DampedShiftedCoulomb(DampedShiftedCoulomb),
}

impl PairTerm for ElectrostaticLaw {
    #[inline(always)]
    fn terms(&self, r: f64, pair: &Pair) -> PairTerms {
        match self {
            ElectrostaticLaw::DampedShiftedCoulomb(t) => t.terms(r, pair),
        }
    }
    #[inline(always)]
    fn cutoff(&self, pair: &Pair) -> f64 {
        match self {
            ElectrostaticLaw::DampedShiftedCoulomb(t) => t.cutoff(pair),
        }
    }
}

/// A registered potential as built: a contact law plus an electrostatic law.
pub type Model = Composite<ContactLaw, ElectrostaticLaw>;

/// One registered potential.
#[derive(Debug)]
pub struct Registration {
    /// Its name.
    pub name: &'static str,
    /// What it is, with the reference.
    pub summary: &'static str,
    /// Its parameters, in the order [`Registration::build`] takes their values.
    pub parameters: &'static [Parameter],
    build: fn(&[f64]) -> Model,
}

/// The paper's model from (K_n, α, R_c).
fn hertz_dsf(v: &[f64]) -> Model {
    Composite {
        elastic: ContactLaw::Hertz(Hertz { kn: v[0] }),
        electrostatic: ElectrostaticLaw::DampedShiftedCoulomb(DampedShiftedCoulomb::new(v[1], v[2])),
    }
}

/// Harmonic contacts with the paper's Coulomb term, from (k, α, R_c).
fn harmonic_dsf(v: &[f64]) -> Model {
    Composite {
        elastic: ContactLaw::Harmonic(Harmonic { k: v[0] }),
        electrostatic: ElectrostaticLaw::DampedShiftedCoulomb(DampedShiftedCoulomb::new(v[1], v[2])),
    }
}

/// Every registered potential. The first is the paper's.
pub static REGISTRY: [Registration; 2] = [
    Registration {
        name: "hertz-dsf",
        summary: "Hertz contacts (paper Eq. 1) + damped shifted Coulomb smoothed at R_c (paper Eqs. 3-4): \
                  the paper's model, exact kernel",
        parameters: &PotentialParams::PARAMETERS,
        build: hertz_dsf,
    },
    Registration {
        name: "harmonic-dsf",
        summary: "harmonic contacts (Durian 1995; O'Hern et al. 2003) + the paper's damped shifted Coulomb",
        parameters: &[Harmonic::K, DampedShiftedCoulomb::ALPHA, DampedShiftedCoulomb::RC],
        build: harmonic_dsf,
    },
];

/// The registered potential called `name`.
pub fn lookup(name: &str) -> Option<&'static Registration> {
    REGISTRY.iter().find(|r| r.name == name)
}

impl Registration {
    /// The potential for `values`, one per [`Registration::parameters`] in order, each a
    /// positive finite number; otherwise the reason, naming the key.
    pub fn build(&self, values: &[f64]) -> std::result::Result<Model, String> {
        if values.len() != self.parameters.len() {
            let keys: Vec<&str> = self.parameters.iter().map(|p| p.key).collect();
            return Err(format!(
                "potential '{}' takes {} parameters ({}), got {} values",
                self.name,
                keys.len(),
                keys.join(", "),
                values.len()
            ));
        }
        for (p, &v) in self.parameters.iter().zip(values) {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("key '{}' = {v:?} must be a positive finite number", p.key));
            }
        }
        Ok((self.build)(values))
    }

    /// The potential at its parameters' default values.
    pub fn build_default(&self) -> Model {
        (self.build)(&self.parameters.iter().map(|p| p.default).collect::<Vec<_>>())
    }
}

impl PotentialParams {
    /// The paper's model at these parameters as a [`Model`] of the registry (`hertz-dsf`, exact
    /// Coulomb): what the generic loops evaluate.
    pub fn model(&self) -> Model {
        hertz_dsf(&self.values())
    }
}
