//! The pair potential of MODEL.md, "Pair potential": Φ = Φ_elas + Φ_elec (paper Eq. 5).
//!
//! A potential is built from terms, each a [`PairTerm`]: the energy and its first and second
//! radial derivatives (`d1` = dΦ/dr, `d2` = d²Φ/dr², [`PairTerms`]) of one pair at distance r,
//! and the distance beyond which it vanishes. Forces, stress, the Hessian, Ξ and the Born terms
//! are written once over [`PairTerm`] ([`crate::observables::evaluate_reference`],
//! [`crate::hessian`]), so any potential has them; only the paper's Hertz + Coulomb has, beside
//! them, the specialised energy/force loop of [`crate::observables::evaluate`].
//!
//! The module mirrors the physics:
//! - `hertz`: Φ_elas, Hertzian contact (paper Eq. 1);
//! - `coulomb`: Φ_elec, damped Coulomb shifted and smoothed at R_c (paper Eqs. 3–4), exact;
//! - `table`: Φ_elec tabulated in r and in s = r², the fast path beside the exact formula;
//! - `harmonic`: a second contact law (soft disks), not the paper's;
//! - `paper`: the paper's Φ, Hertz + Coulomb with a choice of Coulomb kernel ([`PairPotential`]);
//! - `params`: the parameters, their info-line keys, defaults and ranges ([`PotentialParams`]);
//! - `registry`: the registered potentials, the one place where a potential is added.

mod coulomb;
mod harmonic;
mod hertz;
mod paper;
mod params;
mod registry;
mod table;

pub use coulomb::DampedShiftedCoulomb;
pub use harmonic::Harmonic;
pub use hertz::Hertz;
pub use paper::{Kernel, PairPotential};
pub use params::{Parameter, PotentialParams};
pub use registry::{lookup, ContactLaw, ElectrostaticLaw, Model, Registration, REGISTRY};
/// Small-disk diameter (species A) \[d\] (MODEL.md, "Model": the 50:50 bidisperse mixture).
pub const SMALL_DIAMETER: f64 = 1.0;
/// Large-disk diameter (species B) \[d\].
pub const LARGE_DIAMETER: f64 = 1.4;

pub use table::CoulombTable;
pub(crate) use table::{SquaredDistanceTable, SQ_DEGREE, SQ_FORCE, SQ_STRIDE};

/// Energy and its first two radial derivatives of one pair term at one distance.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PairTerms {
    /// Φ(r) [qÂ²/d].
    pub energy: f64,
    /// dΦ/dr [qÂ²/dÂ²].
    pub d1: f64,
    /// d²Φ/dr² [q²/d³].
    pub d2: f64,
}

impl std::ops::Add for PairTerms {
    type Output = PairTerms;
    fn add(self, o: PairTerms) -> PairTerms {
        PairTerms { energy: self.energy + o.energy, d1: self.d1 + o.d1, d2: self.d2 + o.d2 }
    }
}

impl PairTerms {
    /// Every component times `factor` (a charge product q_i q_j, for a term given per unit charge).
    #[inline(always)]
    pub fn scaled(self, factor: f64) -> PairTerms {
        PairTerms { energy: factor * self.energy, d1: factor * self.d1, d2: factor * self.d2 }
    }
}

/// What a pair term may depend on besides the distance: the two disks' diameters and charges.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pair {
    /// Diameter d_i \[d\].
    pub di: f64,
    /// Diameter d_j \[d\].
    pub dj: f64,
    /// Charge q_i \[q\].
    pub qi: f64,
    /// Charge q_j \[q\].
    pub qj: f64,
}

impl Pair {
    /// Particles i and j of a state given by its diameters and charges.
    #[inline(always)]
    pub fn of(diameters: &[f64], charges: &[f64], i: usize, j: usize) -> Pair {
        Pair { di: diameters[i], dj: diameters[j], qi: charges[i], qj: charges[j] }
    }

    /// The charge product q_i q_j.
    #[inline(always)]
    pub(crate) fn qq(&self) -> f64 {
        self.qi * self.qj
    }
}

/// One term of a pair potential (or a whole one): Φ(r), Φ'(r), Φ''(r) of a pair, and the
/// distance at and beyond which all three vanish.
///
/// Implementations must be exact (closed forms or tables tested against them), continuous with
/// their first derivative, and zero with their derivatives for r ≥ `cutoff(pair)`; a loop may
/// skip such pairs without calling [`PairTerm::terms`].
pub trait PairTerm {
    /// Φ, dΦ/dr, d²Φ/dr² at distance r > 0 for `pair`.
    fn terms(&self, r: f64, pair: &Pair) -> PairTerms;
    /// The distance \[d\] at and beyond which the term vanishes for `pair`.
    fn cutoff(&self, pair: &Pair) -> f64;
}

impl<T: PairTerm + ?Sized> PairTerm for &T {
    #[inline(always)]
    fn terms(&self, r: f64, pair: &Pair) -> PairTerms {
        (**self).terms(r, pair)
    }
    #[inline(always)]
    fn cutoff(&self, pair: &Pair) -> f64 {
        (**self).cutoff(pair)
    }
}

/// A pair potential Φ = Φ_elas + Φ_elec (paper Eq. 5) as two terms, kept apart because MODEL.md
/// reports U_elas and U_elec apart.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Composite<E, C> {
    /// Φ_elas: the contact term.
    pub elastic: E,
    /// Φ_elec: the electrostatic term.
    pub electrostatic: C,
}

impl<E: PairTerm, C: PairTerm> Composite<E, C> {
    /// (Φ_elas, Φ_elec) and their derivatives for one pair.
    #[inline(always)]
    pub fn split_terms(&self, r: f64, pair: &Pair) -> (PairTerms, PairTerms) {
        (self.elastic.terms(r, pair), self.electrostatic.terms(r, pair))
    }
}

impl<E: PairTerm, C: PairTerm> PairTerm for Composite<E, C> {
    #[inline(always)]
    fn terms(&self, r: f64, pair: &Pair) -> PairTerms {
        let (e, c) = self.split_terms(r, pair);
        e + c
    }
    #[inline(always)]
    fn cutoff(&self, pair: &Pair) -> f64 {
        self.elastic.cutoff(pair).max(self.electrostatic.cutoff(pair))
    }
}

/// The largest [`PairTerm::cutoff`] over every pair of particles with these diameters and
/// charges (each distinct kind of particle against each): the range a neighbour list for `term`
/// must cover.
pub fn interaction_range(term: &impl PairTerm, diameters: &[f64], charges: &[f64]) -> f64 {
    let mut kinds: Vec<(f64, f64)> = Vec::new();
    for (&d, &q) in diameters.iter().zip(charges) {
        if !kinds.contains(&(d, q)) {
            kinds.push((d, q));
        }
    }
    let mut range = 0.0f64;
    for &(di, qi) in &kinds {
        for &(dj, qj) in &kinds {
            range = range.max(term.cutoff(&Pair { di, dj, qi, qj }));
        }
    }
    range
}

// The unit tests below use these through `super::*`.
#[cfg(test)]
use coulomb::{erfc_over_r_derivatives, erfc_over_r_derivatives_012};
#[cfg(test)]
use table::SQ_BITS;

#[cfg(test)]
mod tests {
    use super::*;

    /// Central difference with one Richardson step: (4 D(h/2) − D(h))/3, error O(h⁴).
    fn richardson<F: Fn(f64) -> f64>(f: F, x: f64, h: f64) -> f64 {
        let d = |h: f64| (f(x + h) - f(x - h)) / (2.0 * h);
        (4.0 * d(h / 2.0) - d(h)) / 3.0
    }

    #[test]
    fn closed_form_derivatives_of_erfc_over_r_match_finite_differences() {
        let alpha = 0.1;
        for &r in &[0.5, 1.0, 3.7, 8.0, 12.5] {
            let f = erfc_over_r_derivatives(alpha, r);
            for n in 1..5 {
                let fd = richardson(|x| erfc_over_r_derivatives(alpha, x)[n - 1], r, 1e-3);
                let scale = f[n].abs().max(1e-300);
                assert!((fd - f[n]).abs() / scale < 1e-8, "n={n} r={r}: fd {fd} vs {}", f[n]);
            }
            let f012 = erfc_over_r_derivatives_012(alpha, r);
            for k in 0..3 {
                assert!((f012[k] - f[k]).abs() <= 1e-15 * f[k].abs(), "k={k} r={r}");
            }
        }
    }

    #[test]
    fn coulomb_and_four_derivatives_vanish_at_cutoff() {
        let c = DampedShiftedCoulomb::new(0.1, 12.5);
        let t = c.unit_terms(12.5 - 1e-12);
        let s = c.unit_scale(12.5);
        assert!(t.energy.abs() < 1e-15 * s.energy && t.d1.abs() < 1e-14 * s.d1 && t.d2.abs() < 1e-13 * s.d2);
        // Third and fourth derivatives of Φ_elec at R_c: f'''(R_c) − P'''(0) and f⁗(R_c) − P⁗(0),
        // where P''' = c3 + x c4 and P⁗ = c4: zero by construction; check by finite differences
        // of the exact d2 (which must be ~ (R_c − r)³).
        let h = 1e-2;
        let d2_left = c.unit_terms(12.5 - h).d2;
        let d2_left2 = c.unit_terms(12.5 - 2.0 * h).d2;
        // d2(R_c − h) ≈ C h³ → ratio d2(2h)/d2(h) ≈ 8
        let ratio = d2_left2 / d2_left;
        assert!((ratio - 8.0).abs() < 0.05, "d2 vanishes like (R_c - r)^3 ratio {ratio}");
        assert_eq!(c.unit_terms(12.5), PairTerms::default());
        assert_eq!(c.unit_terms(13.0), PairTerms::default());
    }

    #[test]
    fn coulomb_derivatives_match_finite_differences() {
        let c = DampedShiftedCoulomb::new(0.1, 12.5);
        for &r in &[0.8, 1.2, 2.0, 6.25, 10.0, 12.0, 12.4] {
            let t = c.unit_terms(r);
            let fd1 = richardson(|x| c.unit_terms(x).energy, r, 1e-3);
            let fd2 = richardson(|x| c.unit_terms(x).d1, r, 1e-3);
            let s = c.unit_scale(r);
            assert!((fd1 - t.d1).abs() < 1e-9 * s.d1, "d1 r={r}: {fd1} vs {}", t.d1);
            assert!((fd2 - t.d2).abs() < 1e-9 * s.d2, "d2 r={r}: {fd2} vs {}", t.d2);
        }
    }

    #[test]
    fn hertz_derivatives_match_finite_differences() {
        let h = Hertz { kn: 20000.0 };
        for &(di, dj) in &[(1.0, 1.0), (1.0, 1.4), (1.4, 1.4)] {
            let pair = Pair { di, dj, qi: 1.0, qj: -1.0 };
            let contact = Hertz::contact(di, dj);
            assert_eq!(h.cutoff(&pair), contact);
            for &frac in &[0.999, 0.99, 0.95, 0.9] {
                let r = contact * frac;
                let t = h.terms(r, &pair);
                let fd1 = richardson(|x| h.terms(x, &pair).energy, r, 1e-5);
                let fd2 = richardson(|x| h.terms(x, &pair).d1, r, 1e-5);
                assert!((fd1 - t.d1).abs() < 1e-8 * t.d1.abs(), "{di},{dj} r={r}: {fd1} vs {}", t.d1);
                assert!((fd2 - t.d2).abs() < 1e-7 * t.d2.abs(), "{di},{dj} r={r}: {fd2} vs {}", t.d2);
            }
            assert_eq!(h.terms(contact, &pair), PairTerms::default());
            assert_eq!(h.terms(contact + 0.1, &pair), PairTerms::default());
        }
    }

    #[test]
    fn erfc_is_accurate_to_a_few_ulp() {
        // Reference values of erfc from high-precision tables (Abramowitz & Stegun 7.1 / mpmath).
        let cases = [
            (0.1, 0.887537083981715_f64),
            (0.5, 0.479500122186953_f64),
            (1.0, 0.157299207050285_f64),
            (1.25, 0.0770998717435417_f64),
        ];
        for (x, v) in cases {
            assert!((libm::erfc(x) - v).abs() < 2e-15 * v, "erfc({x})");
        }
    }

    /// Fast path vs exact on a fine grid from 0.3 to R_c, every species pair and charge sign.
    #[test]
    fn tabulated_coulomb_agrees_with_exact_to_1e12() {
        let params = PotentialParams::default();
        let exact = PairPotential::new(&params).with_kernel(Kernel::Exact);
        let fast = PairPotential::new(&params).with_kernel(Kernel::Tabulated);
        let scale_of = DampedShiftedCoulomb::new(params.alpha, params.rc);
        let n = 200_000;
        let mut worst = 0.0f64;
        for &(di, dj) in &[(1.0, 1.0), (1.0, 1.4), (1.4, 1.4)] {
            for &qq in &[1.0, -1.0] {
                let pair = Pair { di, dj, qi: 1.0, qj: qq };
                for k in 0..=n {
                    let r = 0.3 + (params.rc - 0.3) * k as f64 / n as f64;
                    let (he, ce) = exact.split_terms(r, &pair);
                    let (hf, cf) = fast.split_terms(r, &pair);
                    assert_eq!(he, hf);
                    let s = scale_of.unit_scale(r);
                    for (a, b, sc) in [(ce.energy, cf.energy, s.energy), (ce.d1, cf.d1, s.d1), (ce.d2, cf.d2, s.d2)] {
                        let rel = (a - b).abs() / a.abs().max(sc);
                        worst = worst.max(rel);
                        assert!(rel <= 1e-12, "r={r} qq={qq}: exact {a} fast {b} rel {rel}");
                    }
                }
            }
        }
        eprintln!("worst relative difference tabulated vs exact: {worst:e}");
    }

    /// The s = r² tabulation vs exact on the same fine grid and tolerance: Φ_elec and Φ' = r·(Φ'/r)
    /// for both signs, plus the Φ'/r it returns relative to its own scale.
    #[test]
    fn tabulated_squared_coulomb_agrees_with_exact_to_1e12() {
        let params = PotentialParams::default();
        let exact = DampedShiftedCoulomb::new(params.alpha, params.rc);
        let table = SquaredDistanceTable::new(exact);
        let n = 200_000;
        let mut worst = 0.0f64;
        for &qq in &[1.0, -1.0] {
            for k in 0..=n {
                let r = 0.3 + (params.rc - 0.3) * k as f64 / n as f64;
                let (e, g) = table.unit_energy_force(r * r);
                let t = exact.unit_terms(r);
                let s = exact.unit_scale(r);
                for (a, b, sc) in [
                    (qq * t.energy, qq * e, s.energy),
                    (qq * t.d1, qq * g * r, s.d1),
                    (qq * t.d1 / r, qq * g, s.d1 / r),
                ] {
                    let rel = (a - b).abs() / a.abs().max(sc);
                    worst = worst.max(rel);
                    assert!(rel <= 1e-12, "r={r} qq={qq}: exact {a} tabulated in r² {b} rel {rel}");
                }
            }
        }
        // Beyond the cutoff the term is exactly zero; below the table the exact formula is used.
        assert_eq!(table.unit_energy_force(params.rc * params.rc), (0.0, 0.0));
        assert_eq!(table.unit_energy_force(200.0), (0.0, 0.0));
        let r = 0.2;
        let t = exact.unit_terms(r);
        assert_eq!(table.unit_energy_force(r * r), (t.energy, t.d1 / (r * r).sqrt()));
        eprintln!("worst relative difference tabulated (in r²) vs exact: {worst:e}");
    }

    /// Bins are contiguous and the local variable stays within half a bin.
    #[test]
    fn squared_table_bins_tile_the_range() {
        let table = SquaredDistanceTable::new(DampedShiftedCoulomb::new(0.1, 12.5));
        let half_bin = 0.5f64.powi(SQ_BITS as i32 + 1);
        let mut last = 0;
        let mut s = table.s_lo();
        while s < table.rc2() {
            let (row, u) = table.locate(s);
            assert!(row == last || row == last + 1, "s={s}");
            assert!(u.abs() <= half_bin, "s={s} u={u}");
            last = row;
            s *= 1.0007;
        }
        assert_eq!(last + 1, table.rows().len());
    }
}
