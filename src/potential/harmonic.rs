//! A second contact law: harmonic (linear-spring) repulsion between overlapping disks, the
//! soft-disk model of jammed packings (Durian, Phys. Rev. Lett. 75, 4780 (1995); O'Hern et al.,
//! Phys. Rev. E 68, 011306 (2003)). It is not the paper's model: it exists beside Hertz so that
//! the contact law is a choice, and every loop written over [`PairTerm`] runs it unchanged.

use super::{Pair, PairTerm, PairTerms, Parameter};

/// Harmonic contact: Φ = (k/2) (R_ij − r)² for r < R_ij, else 0, with R_ij = (d_i + d_j)/2 as
/// for [`super::Hertz`]. Φ' = −k (R_ij − r) and Φ'' = k inside contact; Φ is C¹ at r = R_ij
/// (Φ'' jumps from k to 0 there, where Hertz's Φ'' = (3/2) K_n √R_eff δ^{1/2} goes to zero
/// continuously).
///
/// ```
/// use chargran::potential::{Harmonic, Pair, PairTerm};
/// let t = Harmonic { k: 100.0 }.terms(0.9, &Pair { di: 1.0, dj: 1.0, qi: 1.0, qj: 1.0 });
/// assert!((t.energy - 0.5).abs() < 1e-12 && (t.d1 + 10.0).abs() < 1e-12 && t.d2 == 100.0);
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Harmonic {
    /// Spring constant k [q²/d³].
    pub k: f64,
}

impl Harmonic {
    /// The spring constant k and its info-line key `k_harmonic`.
    pub(crate) const K: Parameter = Parameter {
        key: "k_harmonic",
        symbol: "k",
        unit: "q²/d³",
        // A contact as stiff as Hertz's at the packings' typical overlap δ ~ 10⁻²:
        // (3/2) K_n √R_eff δ^{1/2} ≈ 1.5 · 2×10⁴ · 0.5 · 0.1 = 1.5×10³.
        default: 1500.0,
        doc: "harmonic contact stiffness",
    };
}

impl PairTerm for Harmonic {
    #[inline(always)]
    fn terms(&self, r: f64, pair: &Pair) -> PairTerms {
        let overlap = super::Hertz::contact(pair.di, pair.dj) - r;
        if overlap > 0.0 {
            PairTerms { energy: 0.5 * self.k * overlap * overlap, d1: -self.k * overlap, d2: self.k }
        } else {
            PairTerms::default()
        }
    }

    /// R_ij: disks interact only while they overlap.
    #[inline(always)]
    fn cutoff(&self, pair: &Pair) -> f64 {
        super::Hertz::contact(pair.di, pair.dj)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Central difference with one Richardson step, (4 D(h/2) − D(h))/3.
    fn richardson<F: Fn(f64) -> f64>(f: F, x: f64, h: f64) -> f64 {
        let d = |h: f64| (f(x + h) - f(x - h)) / (2.0 * h);
        (4.0 * d(h / 2.0) - d(h)) / 3.0
    }

    /// d1 against central differences of the energy and d2 against those of d1, for every
    /// species pair from deep overlap to just inside contact (the steps stay inside: Φ'' jumps
    /// at R_ij); zero at and beyond contact.
    #[test]
    fn harmonic_derivatives_match_finite_differences() {
        let t = Harmonic { k: Harmonic::K.default };
        let h = 1e-5;
        for &(di, dj) in &[(1.0, 1.0), (1.0, 1.4), (1.4, 1.4)] {
            let pair = Pair { di, dj, qi: 1.0, qj: -1.0 };
            let contact = super::super::Hertz::contact(di, dj);
            assert_eq!(t.cutoff(&pair), contact);
            for &frac in &[0.9999, 0.999, 0.99, 0.95, 0.8, 0.5] {
                let r = contact * frac;
                assert!(contact - r > 2.0 * h);
                let v = t.terms(r, &pair);
                let fd1 = richardson(|x| t.terms(x, &pair).energy, r, h);
                let fd2 = richardson(|x| t.terms(x, &pair).d1, r, h);
                // Φ is quadratic in r inside contact, so the differences are exact up to the
                // rounding of Φ (ε |Φ| / h) and of d1 (ε |Φ'| / h).
                let tol1 = 1e-9 * v.d1.abs() + 10.0 * f64::EPSILON * v.energy / h;
                let tol2 = 1e-9 * v.d2 + 10.0 * f64::EPSILON * v.d1.abs() / h;
                assert!((fd1 - v.d1).abs() <= tol1, "{di},{dj} r={r}: d1 {} vs {fd1}", v.d1);
                assert!((fd2 - v.d2).abs() <= tol2, "{di},{dj} r={r}: d2 {} vs {fd2}", v.d2);
            }
            assert_eq!(t.terms(contact, &pair), PairTerms::default());
            assert_eq!(t.terms(contact + 0.1, &pair), PairTerms::default());
        }
    }
}
