//! Tabulated Φ_elec: the fast path beside the exact [`DampedShiftedCoulomb`] (MODEL.md, "Pair
//! potential"). Two tabulations of the unit term Φ_elec/(q_i q_j): in r ([`CoulombTable`], Φ, Φ',
//! Φ'' for the Hessian and its relatives) and in s = r² ([`SquaredDistanceTable`], Φ and Φ'/r for
//! energies, forces and stress). Both are piecewise Chebyshev interpolants of the exact formula,
//! tested against it on a fine grid to 1e-12 of the floating-point scale of Φ_elec.

use super::{DampedShiftedCoulomb, Pair, PairTerm, PairTerms};

/// Piecewise polynomial interpolants of the exact unit Coulomb term on [r_lo, R_c]:
/// `N_INTERVALS` uniform intervals, each with degree-`DEGREE` interpolants (sampled at Chebyshev
/// points of the exact function and converted to a monomial basis in the local variable
/// t ∈ [−1, 1]) of Φ_elec, Φ' and Φ'' separately. Below r_lo the exact path is used.
#[derive(Debug, Clone)]
pub struct CoulombTable {
    r_lo: f64,
    rc: f64,
    inv_width: f64,
    /// Per interval: [energy coefs; d1 coefs; d2 coefs], each DEGREE + 1 long, highest first.
    coefs: Vec<[[f64; DEGREE + 1]; 3]>,
    exact: DampedShiftedCoulomb,
    /// The same term tabulated in s = r² for energy + forces + stress.
    squared: SquaredDistanceTable,
}

const DEGREE: usize = 8;
const N_INTERVALS: usize = 512;

impl CoulombTable {
    /// Lowest tabulated distance [d]; closer pairs (never at K_n = 2×10⁴) use the exact path.
    pub(crate) const R_LO: f64 = 0.3;

    /// Build the table for an exact potential.
    pub(crate) fn new(exact: DampedShiftedCoulomb) -> Self {
        let r_lo = Self::R_LO.min(0.5 * exact.rc);
        let width = (exact.rc - r_lo) / N_INTERVALS as f64;
        let m = DEGREE + 1;
        // Chebyshev points of the first kind on [-1, 1] and the DCT that gives coefficients.
        let nodes: Vec<f64> = (0..m).map(|k| (std::f64::consts::PI * (k as f64 + 0.5) / m as f64).cos()).collect();
        let mut coefs = Vec::with_capacity(N_INTERVALS);
        for iv in 0..N_INTERVALS {
            let a = r_lo + iv as f64 * width;
            let center = a + 0.5 * width;
            let half = 0.5 * width;
            let samples: Vec<PairTerms> = nodes.iter().map(|&t| exact.unit_terms(center + half * t)).collect();
            let mut out = [[0.0; DEGREE + 1]; 3];
            for (which, row) in out.iter_mut().enumerate() {
                let vals: Vec<f64> = samples
                    .iter()
                    .map(|s| match which {
                        0 => s.energy,
                        1 => s.d1,
                        _ => s.d2,
                    })
                    .collect();
                let cheb = chebyshev_coefficients(&vals, &nodes);
                let mono = chebyshev_to_monomial(&cheb);
                // store highest degree first for Horner
                for k in 0..m {
                    row[k] = mono[m - 1 - k];
                }
            }
            coefs.push(out);
        }
        Self { r_lo, rc: exact.rc, inv_width: 1.0 / width, coefs, exact, squared: SquaredDistanceTable::new(exact) }
    }

    /// The tabulation in s = r² that the energy/force/stress loops use.
    pub(crate) fn squared(&self) -> &SquaredDistanceTable {
        &self.squared
    }

    /// Φ_elec/(q_i q_j) and Φ'/(r q_i q_j) at squared distance s = r² (no square root, no
    /// division on the tabulated range); see [`SquaredDistanceTable::unit_energy_force`].
    #[inline(always)]
    pub(crate) fn unit_energy_force_sq(&self, s: f64) -> (f64, f64) {
        self.squared.unit_energy_force(s)
    }

    #[inline(always)]
    fn locate(&self, r: f64) -> (usize, f64) {
        let u = (r - self.r_lo) * self.inv_width;
        let iv = (u as usize).min(N_INTERVALS - 1);
        // local t in [-1, 1]
        let t = 2.0 * (u - iv as f64) - 1.0;
        (iv, t)
    }

    /// Φ_elec/(q_i q_j) and its first two derivatives at r.
    #[inline(always)]
    pub(crate) fn unit_terms(&self, r: f64) -> PairTerms {
        if r >= self.rc {
            return PairTerms::default();
        }
        if r < self.r_lo {
            return self.exact.unit_terms(r);
        }
        let (iv, t) = self.locate(r);
        let c = &self.coefs[iv];
        PairTerms { energy: horner(&c[0], t), d1: horner(&c[1], t), d2: horner(&c[2], t) }
    }
}

#[inline(always)]
fn horner(c: &[f64; DEGREE + 1], t: f64) -> f64 {
    let mut acc = c[0];
    for &ck in &c[1..] {
        acc = acc * t + ck;
    }
    acc
}

/// Bins per octave of s in [`SquaredDistanceTable`] is 2^`SQ_BITS`: the bin of s is read off the
/// exponent and the top `SQ_BITS` mantissa bits of its IEEE-754 representation.
pub(crate) const SQ_BITS: u32 = 6;
/// Degree of the polynomials of [`SquaredDistanceTable`].
pub(crate) const SQ_DEGREE: usize = 5;
/// f64s per row of [`SquaredDistanceTable`]: energy coefficients c₀..c₅, force coefficients
/// c₀..c₅, padding to 128 bytes (two cache lines, row-aligned).
pub(crate) const SQ_STRIDE: usize = 16;
/// Offset of the force coefficients within a row.
pub(crate) const SQ_FORCE: usize = SQ_DEGREE + 1;
/// Number of low mantissa bits below the bin index.
const SQ_SHIFT: u32 = 52 - SQ_BITS;
const MANTISSA_MASK: u64 = (1u64 << 52) - 1;

/// One row of [`SquaredDistanceTable`], aligned so that it spans exactly two cache lines.
#[derive(Debug, Clone, Copy)]
#[repr(C, align(128))]
pub(crate) struct SquaredRow(pub [f64; SQ_STRIDE]);

/// The unit Coulomb term tabulated in s = r²: per bin, degree-[`SQ_DEGREE`] interpolants of
/// Φ_elec/(q_i q_j) and of Φ'/(r q_i q_j), the two quantities energy, forces
/// (F = Φ'/r · d) and virial (Φ'/r · d dᵀ) need. Working in s removes the square root and the
/// division by r from every non-contact pair.
///
/// Bins are non-uniform: 2^[`SQ_BITS`] equal bins per octave [2^e, 2^(e+1)) of s. Φ_elec ~ 1/√s has
/// its only singularity at s = 0, so the ratio bin width / distance to the singularity, which
/// decides the interpolation error, is the same in every octave; 64 bins per octave at degree 5
/// give ~2e-14 of the scale everywhere (the accuracy test prints the worst). The bin index is the
/// float's bits shifted: `(s.to_bits() >> SQ_SHIFT) − base`, exact and branch-free; IEEE-754
/// orders positive floats like their bit patterns, so bins are contiguous and ordered.
///
/// The local variable is u = (s − c)/2^e with c the bin centre. It is formed from the bits too:
/// y = s/2^e ∈ [1, 2) is the mantissa with exponent 0, y_c = c/2^e the same with the bits below
/// the bin index replaced by a single half-bin bit, and u = y − y_c is exact (Sterbenz: y and y_c
/// are within a factor 2). So the row holds only coefficients, u ∈ [−2^−7, 2^−7].
///
/// The bin that holds R_c² is fitted over its whole width to the analytic continuation of the
/// formula beyond R_c (smooth there), not to the kink at R_c; s ≥ R_c² is cut to zero by the caller
/// or [`Self::unit_energy_force`]. Below the first tabulated s (a bin start ≤ R_LO²) the exact
/// formula is used.
#[derive(Debug, Clone)]
pub(crate) struct SquaredDistanceTable {
    rows: Vec<SquaredRow>,
    /// Bin-index bits of the first bin, `first_bin_start.to_bits() >> SQ_SHIFT`.
    base: u64,
    /// First tabulated s (start of the first bin).
    s_lo: f64,
    /// R_c².
    rc2: f64,
    exact: DampedShiftedCoulomb,
}

impl SquaredDistanceTable {
    /// Build the table for an exact potential, covering s from (a bin start below)
    /// min(R_LO, R_c/2)² to R_c².
    pub(crate) fn new(exact: DampedShiftedCoulomb) -> Self {
        let r_lo = CoulombTable::R_LO.min(0.5 * exact.rc);
        let rc2 = exact.rc * exact.rc;
        let base = (r_lo * r_lo).to_bits() >> SQ_SHIFT;
        // The last bin is the one that holds the largest s below R_c².
        let top = (rc2.to_bits() - 1) >> SQ_SHIFT;
        let m = SQ_DEGREE + 1;
        let nodes: Vec<f64> = (0..m).map(|k| (std::f64::consts::PI * (k as f64 + 0.5) / m as f64).cos()).collect();
        let rows = (base..=top)
            .map(|bin| {
                let sa = f64::from_bits(bin << SQ_SHIFT);
                let sb = f64::from_bits((bin + 1) << SQ_SHIFT);
                // 2^e of the octave (sa and sb − ulp share it).
                let octave = f64::from_bits((bin << SQ_SHIFT) & !MANTISSA_MASK);
                let (center, half) = (0.5 * (sa + sb), 0.5 * (sb - sa));
                let (mut ev, mut gv) = (Vec::with_capacity(m), Vec::with_capacity(m));
                for &t in &nodes {
                    let r = (center + half * t).sqrt();
                    let t = exact.unit_terms_unclipped(r);
                    ev.push(t.energy);
                    gv.push(t.d1 / r);
                }
                // Monomial coefficients in t = (s − c)/half, rescaled to u = (s − c)/2^e = t·half/2^e.
                let scale = half / octave;
                let mut row = [0.0; SQ_STRIDE];
                for (which, vals) in [ev, gv].iter().enumerate() {
                    let mono = chebyshev_to_monomial(&chebyshev_coefficients(vals, &nodes));
                    for (k, c) in mono.iter().enumerate() {
                        row[which * SQ_FORCE + k] = c / scale.powi(k as i32);
                    }
                }
                SquaredRow(row)
            })
            .collect();
        Self { rows, base, s_lo: f64::from_bits(base << SQ_SHIFT), rc2, exact }
    }

    /// The rows, [`SQ_STRIDE`] f64s each: energy coefficients at 0..=SQ_DEGREE, force
    /// coefficients at [`SQ_FORCE`].., lowest power first.
    pub(crate) fn rows(&self) -> &[SquaredRow] {
        &self.rows
    }

    /// `base`: the bin of s is `(s.to_bits() >> (52 − SQ_BITS)) − base`.
    pub(crate) fn base(&self) -> u64 {
        self.base
    }

    /// Smallest tabulated s; below it use the exact formula.
    pub(crate) fn s_lo(&self) -> f64 {
        self.s_lo
    }

    /// R_c²: at and beyond it the term is zero.
    pub(crate) fn rc2(&self) -> f64 {
        self.rc2
    }

    /// A tabulated s (any, used to keep vector lanes that are out of range in bounds).
    pub(crate) fn s_inside(&self) -> f64 {
        0.5 * (self.s_lo + self.rc2)
    }

    /// Row index and local variable u of a tabulated s (s_lo ≤ s < R_c²).
    #[inline(always)]
    pub(crate) fn locate(&self, s: f64) -> (usize, f64) {
        let bits = s.to_bits();
        let row = ((bits >> SQ_SHIFT) - self.base) as usize;
        let (y, yc) = Self::local_pair(bits);
        (row, y - yc)
    }

    /// The bit patterns behind u = y − y_c (see the type's doc), shared with the vector kernel.
    #[inline(always)]
    fn local_pair(bits: u64) -> (f64, f64) {
        let one = 1.0f64.to_bits();
        let y = f64::from_bits((bits & MANTISSA_MASK) | one);
        let yc = f64::from_bits((bits & MANTISSA_MASK & !((1u64 << SQ_SHIFT) - 1)) | one | (1u64 << (SQ_SHIFT - 1)));
        (y, yc)
    }

    /// The constants the vector kernel forms u with: (mantissa mask, bin-bits mask of the
    /// mantissa, bits of 1.0, half-bin bit). y = (bits & m) | one, y_c = (bits & b) | one | h.
    pub(crate) fn local_masks() -> (u64, u64, u64, u64) {
        (MANTISSA_MASK, MANTISSA_MASK & !((1u64 << SQ_SHIFT) - 1), 1.0f64.to_bits(), 1u64 << (SQ_SHIFT - 1))
    }

    /// Shift from the bits of s to its bin index.
    pub(crate) const SHIFT: u32 = SQ_SHIFT;

    /// Φ_elec/(q_i q_j) and Φ'/(r q_i q_j) at s = r² (r = √s): tabulated on [s_lo, R_c²), zero at
    /// and beyond R_c², exact below s_lo. Portable scalar code (plain multiply and add, no FMA);
    /// the vector kernel evaluates the same polynomials with FMA, which differs in the last bits.
    #[inline(always)]
    // `!(s < R_c²)` also sends NaN to the zero branch instead of into the table.
    #[allow(clippy::neg_cmp_op_on_partial_ord)]
    pub(crate) fn unit_energy_force(&self, s: f64) -> (f64, f64) {
        if !(s < self.rc2) {
            return (0.0, 0.0);
        }
        if s < self.s_lo {
            let r = s.sqrt();
            let t = self.exact.unit_terms(r);
            return (t.energy, t.d1 / r);
        }
        let (row, u) = self.locate(s);
        let c = &self.rows[row].0;
        (estrin5(&c[..SQ_FORCE], u), estrin5(&c[SQ_FORCE..2 * SQ_FORCE], u))
    }
}

/// c₀ + c₁u + … + c₅u⁵ in Estrin's form (c₀ + c₁u) + u²((c₂ + c₃u) + u²(c₄ + c₅u)): three
/// independent linear pieces and two dependent steps instead of Horner's five.
#[inline(always)]
fn estrin5(c: &[f64], u: f64) -> f64 {
    let u2 = u * u;
    (c[0] + c[1] * u) + u2 * ((c[2] + c[3] * u) + u2 * (c[4] + c[5] * u))
}

/// Chebyshev coefficients c_k of the interpolant through values at first-kind nodes.
fn chebyshev_coefficients(vals: &[f64], nodes: &[f64]) -> Vec<f64> {
    let m = vals.len();
    (0..m)
        .map(|k| {
            let s: f64 =
                (0..m).map(|j| vals[j] * (std::f64::consts::PI * k as f64 * (j as f64 + 0.5) / m as f64).cos()).sum();
            let _ = nodes;
            if k == 0 {
                s / m as f64
            } else {
                2.0 * s / m as f64
            }
        })
        .collect()
}

/// Monomial coefficients (lowest first) of Σ c_k T_k(t).
fn chebyshev_to_monomial(cheb: &[f64]) -> Vec<f64> {
    let m = cheb.len();
    let mut out = vec![0.0; m];
    // T_0 = 1, T_1 = t, T_{k+1} = 2t T_k − T_{k−1}
    let mut t_prev = vec![0.0; m];
    let mut t_cur = vec![0.0; m];
    t_prev[0] = 1.0;
    if m > 1 {
        t_cur[1] = 1.0;
    }
    for k in 0..m {
        let tk = if k == 0 { &t_prev } else { &t_cur };
        for i in 0..m {
            out[i] += cheb[k] * tk[i];
        }
        if k >= 1 {
            let mut next = vec![0.0; m];
            for i in 0..m {
                if i + 1 < m {
                    next[i + 1] += 2.0 * t_cur[i];
                }
                next[i] -= t_prev[i];
            }
            t_prev = std::mem::replace(&mut t_cur, next);
        }
    }
    out
}

impl PairTerm for CoulombTable {
    /// q_i q_j times `CoulombTable::unit_terms`.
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
