//! Φ_elec, the damped Coulomb interaction shifted and smoothed to four derivatives at R_c
//! (MODEL.md, "Pair potential"; paper Eqs. 3–4), by exact closed forms.

use super::{Pair, PairTerm, PairTerms, Parameter};

/// Damped, shifted Coulomb potential smoothed to four derivatives at R_c (paper Eqs. 3–4;
/// damping after Fennell & Gezelter, J. Chem. Phys. 124, 234104 (2006)), per unit charge
/// product q_i q_j:
///
/// Φ_elec(r)/(q_i q_j) = f(r) − P(r − R_c),  P(x) = Σ_{n=0..4} xⁿ/n! f⁽ⁿ⁾(R_c),  f(r) = erfc(αr)/r,
///
/// for r < R_c, else 0. P is f's Taylor polynomial at R_c, so Φ_elec and its first four
/// derivatives vanish there, as the Hessian needs (paper, after Eq. 3). The derivatives f⁽ⁿ⁾ are
/// closed forms: with E = exp(−α²r²), dᵏE/drᵏ = h_k(r) E (h₀ = 1, h_{k+1} = h_k' − 2α²r h_k),
/// erfc⁽ᵏ⁾(αr) = −(2α/√π) h_{k−1} E, and Leibniz's rule on erfc(αr)·r⁻¹.
///
/// ```
/// use chargran::potential::DampedShiftedCoulomb;
/// let c = DampedShiftedCoulomb::new(0.1, 12.5);
/// assert_eq!(c.unit_terms(12.5).energy, 0.0);
/// // At r = 1: f(1) = erfc(0.1) = 0.88754, shifted by P(−11.5) to 0.657579372136620 (mpmath).
/// assert!((c.unit_terms(1.0).energy - 0.657579372136620).abs() < 1e-14);
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DampedShiftedCoulomb {
    /// Damping α [1/d].
    pub alpha: f64,
    /// Cutoff R_c \[d\].
    pub rc: f64,
    /// f(R_c), f'(R_c), …, f⁗(R_c): the shift polynomial's coefficients.
    pub f_at_rc: [f64; 5],
}

impl DampedShiftedCoulomb {
    /// The damping α and its info-line key `alpha`.
    pub(crate) const ALPHA: Parameter =
        Parameter { key: "alpha", symbol: "α", unit: "1/d", default: 0.1, doc: "Coulomb damping" };
    /// The cutoff R_c and its info-line key `rc`.
    pub(crate) const RC: Parameter =
        Parameter { key: "rc", symbol: "R_c", unit: "d", default: 12.5, doc: "Coulomb cutoff" };

    /// The potential for damping `alpha` and cutoff `rc`.
    pub fn new(alpha: f64, rc: f64) -> Self {
        Self { alpha, rc, f_at_rc: erfc_over_r_derivatives(alpha, rc) }
    }

    /// The shift polynomial P(x) = Σ_{n=0..4} c_n xⁿ/n! (c_n = f⁽ⁿ⁾(R_c)) and its first two
    /// derivatives at x = r − R_c, in Horner form: the one place this polynomial is written.
    #[inline(always)]
    pub(crate) fn shift_polynomial(&self, x: f64) -> [f64; 3] {
        let c = &self.f_at_rc;
        let p0 = c[0] + x * (c[1] + x * (c[2] / 2.0 + x * (c[3] / 6.0 + x * c[4] / 24.0)));
        let p1 = c[1] + x * (c[2] + x * (c[3] / 2.0 + x * c[4] / 6.0));
        let p2 = c[2] + x * (c[3] + x * c[4] / 2.0);
        [p0, p1, p2]
    }

    /// f(r) − P(r − R_c) and its first two derivatives at any r > 0, without the cut at R_c:
    /// the analytic continuation beyond R_c, which the tables' last bins are fitted to.
    #[inline(always)]
    pub(crate) fn unit_terms_unclipped(&self, r: f64) -> PairTerms {
        let f = erfc_over_r_derivatives_012(self.alpha, r);
        let p = self.shift_polynomial(r - self.rc);
        PairTerms { energy: f[0] - p[0], d1: f[1] - p[1], d2: f[2] - p[2] }
    }

    /// Φ_elec/(q_i q_j) and its first two derivatives at r (exact path).
    #[inline]
    pub fn unit_terms(&self, r: f64) -> PairTerms {
        if r >= self.rc {
            return PairTerms::default();
        }
        self.unit_terms_unclipped(r)
    }

    /// The floating-point scale of [`Self::unit_terms`] at r: the magnitudes of the quantities
    /// it subtracts (|f⁽ᵏ⁾(r)| + |P⁽ᵏ⁾ terms|). No formula for Φ_elec evaluated as a difference
    /// of these can be closer to the true value than ~1e-16 of this scale, so two paths are
    /// compared relative to it near R_c, where Φ_elec itself vanishes like (R_c − r)⁵.
    pub fn unit_scale(&self, r: f64) -> PairTerms {
        let f = erfc_over_r_derivatives_012(self.alpha, r);
        let c = &self.f_at_rc;
        let x = (r - self.rc).abs();
        let fac = [1.0, 1.0, 2.0, 6.0, 24.0];
        let mut s = [f[0].abs(), f[1].abs(), f[2].abs()];
        for k in 0..3 {
            for n in k..5 {
                s[k] += c[n].abs() * x.powi((n - k) as i32) / fac[n - k];
            }
        }
        PairTerms { energy: s[0], d1: s[1], d2: s[2] }
    }
}

impl PairTerm for DampedShiftedCoulomb {
    /// q_i q_j times [`DampedShiftedCoulomb::unit_terms`].
    #[inline(always)]
    fn terms(&self, r: f64, pair: &Pair) -> PairTerms {
        self.unit_terms(r).scaled(pair.qq())
    }

    /// R_c, for every pair.
    #[inline(always)]
    fn cutoff(&self, _pair: &Pair) -> f64 {
        self.rc
    }
}

/// f(r) = erfc(αr)/r and its first two derivatives, exact.
#[inline]
pub(crate) fn erfc_over_r_derivatives_012(alpha: f64, r: f64) -> [f64; 3] {
    let inv_r = 1.0 / r;
    let g0 = libm::erfc(alpha * r);
    let e = (-alpha * alpha * r * r).exp();
    let c = 2.0 * alpha / std::f64::consts::PI.sqrt();
    let a2 = alpha * alpha;
    // erfc' = −c E, erfc'' = 2α²r c E.
    let g1 = -c * e;
    let g2 = 2.0 * a2 * r * c * e;
    let u0 = inv_r;
    let u1 = -inv_r * inv_r;
    let u2 = 2.0 * inv_r * inv_r * inv_r;
    [g0 * u0, g1 * u0 + g0 * u1, g2 * u0 + 2.0 * g1 * u1 + g0 * u2]
}

/// f⁽ⁿ⁾(r) for n = 0..4, f(r) = erfc(αr)/r, by the closed forms in [`DampedShiftedCoulomb`]'s doc.
pub(crate) fn erfc_over_r_derivatives(alpha: f64, r: f64) -> [f64; 5] {
    let a2 = alpha * alpha;
    let e = (-a2 * r * r).exp();
    let c = 2.0 * alpha / std::f64::consts::PI.sqrt();
    // h_k(r): d^k E/dr^k = h_k E.
    let h =
        [1.0, -2.0 * a2 * r, -2.0 * a2 + 4.0 * a2 * a2 * r * r, 12.0 * a2 * a2 * r - 8.0 * a2 * a2 * a2 * r * r * r];
    let mut g = [0.0; 5];
    g[0] = libm::erfc(alpha * r);
    for k in 1..5 {
        g[k] = -c * h[k - 1] * e;
    }
    // u^(m) = (−1)^m m! / r^{m+1}
    let mut u = [0.0; 5];
    let mut fact = 1.0;
    for m in 0..5 {
        if m > 0 {
            fact *= m as f64;
        }
        let sign = if m % 2 == 0 { 1.0 } else { -1.0 };
        u[m] = sign * fact / r.powi(m as i32 + 1);
    }
    let binom = [
        [1.0, 0.0, 0.0, 0.0, 0.0],
        [1.0, 1.0, 0.0, 0.0, 0.0],
        [1.0, 2.0, 1.0, 0.0, 0.0],
        [1.0, 3.0, 3.0, 1.0, 0.0],
        [1.0, 4.0, 6.0, 4.0, 1.0],
    ];
    let mut f = [0.0; 5];
    for n in 0..5 {
        for k in 0..=n {
            f[n] += binom[n][k] * g[k] * u[n - k];
        }
    }
    f
}
