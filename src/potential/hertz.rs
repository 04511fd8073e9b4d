//! Φ_elas, the Hertzian contact of two disks (MODEL.md, "Pair potential"; paper Eq. 1).

use super::{Pair, PairTerm, PairTerms, Parameter};

/// Hertzian contact (paper Eq. 1; Johnson, *Contact Mechanics*, for disks as used in granular
/// simulations): Φ_elas = (2/5) K_n sqrt(R_eff) (R_ij − r)^{5/2} for r < R_ij, else 0, with
/// R_ij = (d_i + d_j)/2 and R_eff = d_i d_j / (2 (d_i + d_j)).
///
/// ```
/// use chargran::potential::{Hertz, Pair, PairTerm};
/// // Two small disks (R_ij = 1, R_eff = 1/4) overlapping by δ = 0.01: Φ' = −K_n √R_eff δ^{3/2}.
/// let t = Hertz { kn: 20000.0 }.terms(0.99, &Pair { di: 1.0, dj: 1.0, qi: 1.0, qj: -1.0 });
/// assert!((t.d1 + 10.0).abs() < 1e-12);
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hertz {
    /// K_n [q²/d⁴].
    pub kn: f64,
}

impl Hertz {
    /// The parameter K_n and its info-line key `kn`.
    pub(crate) const KN: Parameter =
        Parameter { key: "kn", symbol: "K_n", unit: "q²/d⁴", default: 20000.0, doc: "Hertz stiffness" };

    /// Contact distance R_ij = (d_i + d_j)/2.
    #[inline(always)]
    pub fn contact(di: f64, dj: f64) -> f64 {
        0.5 * (di + dj)
    }

    /// sqrt(R_eff) with R_eff = d_i d_j / (2 (d_i + d_j)).
    #[inline(always)]
    pub(crate) fn sqrt_reff(di: f64, dj: f64) -> f64 {
        (di * dj / (2.0 * (di + dj))).sqrt()
    }

    /// Φ_elas and its derivatives at overlap δ = R_ij − r > 0, given k = K_n sqrt(R_eff):
    /// Φ = (2/5) k δ^{5/2}, Φ' = −k δ^{3/2}, Φ'' = (3/2) k δ^{1/2}.
    #[inline(always)]
    pub(crate) fn terms_at_overlap(k: f64, overlap: f64) -> PairTerms {
        let s = overlap.sqrt();
        let d32 = overlap * s;
        PairTerms { energy: 0.4 * k * overlap * d32, d1: -k * d32, d2: 1.5 * k * s }
    }
}

impl PairTerm for Hertz {
    /// Φ_elas(r) and derivatives for disks of diameters d_i, d_j at distance r.
    #[inline(always)]
    fn terms(&self, r: f64, pair: &Pair) -> PairTerms {
        let overlap = Self::contact(pair.di, pair.dj) - r;
        if overlap > 0.0 {
            Self::terms_at_overlap(self.kn * Self::sqrt_reff(pair.di, pair.dj), overlap)
        } else {
            PairTerms::default()
        }
    }

    /// R_ij: disks interact only while they overlap.
    #[inline(always)]
    fn cutoff(&self, pair: &Pair) -> f64 {
        Self::contact(pair.di, pair.dj)
    }
}
