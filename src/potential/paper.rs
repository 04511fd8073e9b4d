//! The paper's pair potential Φ = Φ_elas + Φ_elec (paper Eq. 5; MODEL.md, "Pair potential"):
//! Hertz contacts and the damped shifted Coulomb term, with the Coulomb term's kernel chosen
//! between the exact formula and its tables. This is the potential the protocols run, and the
//! one the energy/force loop of [`crate::observables::evaluate`] specialises on (tables in
//! s = r², AVX2); every other loop reaches it through [`PairTerm`].

use super::{CoulombTable, DampedShiftedCoulomb, Hertz, Pair, PairTerm, PairTerms, PotentialParams};

/// Which implementation of the Coulomb term the pair loops use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Kernel {
    /// erfc and exp evaluated per pair: the reference.
    Exact,
    /// Piecewise Chebyshev interpolants of the exact Φ_elec, Φ', Φ'' ([`CoulombTable`]); the force
    /// loops use its tabulation in s = r² (`super::SquaredDistanceTable`), vectorized where the
    /// CPU allows.
    #[default]
    Tabulated,
}

/// The paper's pair potential Φ = Φ_elas + Φ_elec (paper Eq. 5), statically composed: Hertz
/// ([`Hertz`]) plus damped shifted Coulomb ([`DampedShiftedCoulomb`]) by the selected [`Kernel`].
#[derive(Debug, Clone)]
pub struct PairPotential {
    /// The contact term.
    pub hertz: Hertz,
    /// The exact Coulomb term.
    pub coulomb: DampedShiftedCoulomb,
    /// The tabulated Coulomb term.
    pub table: CoulombTable,
    /// Which Coulomb path the pair loops use.
    pub kernel: Kernel,
}

impl PairPotential {
    /// The potential for the given parameters, with the tabulated kernel.
    pub fn new(params: &PotentialParams) -> Self {
        let coulomb = DampedShiftedCoulomb::new(params.alpha, params.rc);
        Self { hertz: Hertz { kn: params.kn }, coulomb, table: CoulombTable::new(coulomb), kernel: Kernel::default() }
    }

    /// The same potential with another kernel.
    pub fn with_kernel(mut self, kernel: Kernel) -> Self {
        self.kernel = kernel;
        self
    }

    /// Largest distance at which any term of any pair of the model's disks is non-zero:
    /// max(R_c, largest contact distance). The range a neighbour list must cover (the cutoff of
    /// one pair is [`PairTerm::cutoff`]).
    pub fn cutoff(&self) -> f64 {
        Self::cutoff_at(self.coulomb.rc)
    }

    /// [`PairPotential::cutoff`] of the potential with these parameters, without building it
    /// (its Coulomb tables take milliseconds): what validation needs.
    pub(crate) fn cutoff_of(params: &PotentialParams) -> f64 {
        Self::cutoff_at(params.rc)
    }

    fn cutoff_at(rc: f64) -> f64 {
        rc.max(super::LARGE_DIAMETER)
    }

    /// Φ_elec and derivatives for charge product `qq` at r, by the selected kernel.
    #[inline(always)]
    pub fn coulomb_terms(&self, r: f64, qq: f64) -> PairTerms {
        let u = match self.kernel {
            Kernel::Exact => self.coulomb.unit_terms(r),
            Kernel::Tabulated => self.table.unit_terms(r),
        };
        u.scaled(qq)
    }

    /// (Φ_elas, Φ_elec) and their derivatives for one pair.
    #[inline(always)]
    pub fn split_terms(&self, r: f64, pair: &Pair) -> (PairTerms, PairTerms) {
        (self.hertz.terms(r, pair), self.coulomb_terms(r, pair.qq()))
    }
}

impl PairTerm for PairPotential {
    /// Φ_elas + Φ_elec, in that order.
    #[inline(always)]
    fn terms(&self, r: f64, pair: &Pair) -> PairTerms {
        let (h, c) = self.split_terms(r, pair);
        h + c
    }

    /// max(R_ij, R_c).
    #[inline(always)]
    fn cutoff(&self, pair: &Pair) -> f64 {
        self.hertz.cutoff(pair).max(self.coulomb.rc)
    }
}
