//! The pair potential of MODEL.md: Hertz contact + damped, shifted Coulomb smoothed to four
//! derivatives at R_c. A term is a small type with the exact energy and first and second radial
//! derivatives (`d1` = dΦ/dr, `d2` = d²Φ/dr²); forces, stress, Hessian, Ξ and Born terms are
//! written once in terms of them.
//!
//! The Coulomb part has a fast tabulated path ([`CoulombTable`]) beside the exact one; both are
//! tested against each other on a fine grid and on whole packings.

/// Energy and its first two radial derivatives of one pair term at one distance.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PairTerms {
    /// Φ(r) [energy].
    pub energy: f64,
    /// dΦ/dr [energy/length].
    pub d1: f64,
    /// d²Φ/dr² [energy/length²].
    pub d2: f64,
}

impl std::ops::Add for PairTerms {
    type Output = PairTerms;
    fn add(self, o: PairTerms) -> PairTerms {
        PairTerms { energy: self.energy + o.energy, d1: self.d1 + o.d1, d2: self.d2 + o.d2 }
    }
}

/// Hertzian contact (paper Eq. 1; Johnson, *Contact Mechanics*, for disks as used in granular
/// simulations): Φ_elas = (2/5) K_n sqrt(R_eff) (R_ij − r)^{5/2} for r < R_ij, else 0, with
/// R_ij = (d_i + d_j)/2 and R_eff = d_i d_j / (2 (d_i + d_j)).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hertz {
    /// K_n [energy / length^{5/2}].
    pub kn: f64,
}

impl Hertz {
    /// Contact distance R_ij = (d_i + d_j)/2.
    #[inline(always)]
    pub fn contact(di: f64, dj: f64) -> f64 {
        0.5 * (di + dj)
    }

    /// sqrt(R_eff) with R_eff = d_i d_j / (2 (d_i + d_j)).
    #[inline(always)]
    pub fn sqrt_reff(di: f64, dj: f64) -> f64 {
        (di * dj / (2.0 * (di + dj))).sqrt()
    }

    /// Φ_elas and its derivatives at overlap δ = R_ij − r > 0, given k = K_n sqrt(R_eff):
    /// Φ = (2/5) k δ^{5/2}, Φ' = −k δ^{3/2}, Φ'' = (3/2) k δ^{1/2}.
    #[inline(always)]
    pub fn terms_at_overlap(k: f64, overlap: f64) -> PairTerms {
        let s = overlap.sqrt();
        let d32 = overlap * s;
        PairTerms { energy: 0.4 * k * overlap * d32, d1: -k * d32, d2: 1.5 * k * s }
    }

    /// Φ_elas(r) and derivatives for disks of diameters d_i, d_j at distance r.
    #[inline]
    pub fn terms(&self, r: f64, di: f64, dj: f64) -> PairTerms {
        let overlap = Self::contact(di, dj) - r;
        if overlap > 0.0 {
            Self::terms_at_overlap(self.kn * Self::sqrt_reff(di, dj), overlap)
        } else {
            PairTerms::default()
        }
    }
}

/// Damped, shifted Coulomb potential smoothed to four derivatives at R_c (paper Eqs. 3–4;
/// damping after Fennell & Gezelter, J. Chem. Phys. 124, 234104 (2006)), per unit charge
/// product q_i q_j:
///
/// Φ_elec(r)/(q_i q_j) = f(r) − f(R_c) − Σ_{n=1..4} (r − R_c)^n/n! f⁽ⁿ⁾(R_c),  f(r) = erfc(αr)/r,
///
/// for r < R_c, else 0. The derivatives f⁽ⁿ⁾ are closed forms: with E = exp(−α²r²),
/// dᵏE/drᵏ = h_k(r) E (h₀ = 1, h_{k+1} = h_k' − 2α²r h_k), erfc⁽ᵏ⁾(αr) = −(2α/√π) h_{k−1} E,
/// and Leibniz's rule on erfc(αr)·r⁻¹.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DampedShiftedCoulomb {
    /// Damping α [1/length].
    pub alpha: f64,
    /// Cutoff R_c [length].
    pub rc: f64,
    /// f(R_c), f'(R_c), …, f⁗(R_c): the shift polynomial's coefficients.
    pub f_at_rc: [f64; 5],
}

impl DampedShiftedCoulomb {
    /// The potential for damping `alpha` and cutoff `rc`.
    pub fn new(alpha: f64, rc: f64) -> Self {
        Self { alpha, rc, f_at_rc: erfc_over_r_derivatives(alpha, rc) }
    }

    /// Φ_elec/(q_i q_j) and its first two derivatives at r (exact path).
    #[inline]
    pub fn unit_terms(&self, r: f64) -> PairTerms {
        if r >= self.rc {
            return PairTerms::default();
        }
        let f = erfc_over_r_derivatives_012(self.alpha, r);
        let c = &self.f_at_rc;
        let x = r - self.rc;
        // Shift polynomial P(x) = Σ_{n=0..4} c_n x^n/n! and its derivatives, in Horner form.
        let p0 = c[0] + x * (c[1] + x * (c[2] / 2.0 + x * (c[3] / 6.0 + x * c[4] / 24.0)));
        let p1 = c[1] + x * (c[2] + x * (c[3] / 2.0 + x * c[4] / 6.0));
        let p2 = c[2] + x * (c[3] + x * c[4] / 2.0);
        PairTerms { energy: f[0] - p0, d1: f[1] - p1, d2: f[2] - p2 }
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

/// f(r) = erfc(αr)/r and its first two derivatives, exact.
#[inline]
pub fn erfc_over_r_derivatives_012(alpha: f64, r: f64) -> [f64; 3] {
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

/// f⁽ⁿ⁾(r) for n = 0..4, f(r) = erfc(αr)/r, by the closed forms in the type's doc.
pub fn erfc_over_r_derivatives(alpha: f64, r: f64) -> [f64; 5] {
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

/// Which implementation of the Coulomb term the pair loops use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Kernel {
    /// erfc and exp evaluated per pair: the reference.
    Exact,
    /// Piecewise Chebyshev interpolants of the exact Φ_elec, Φ', Φ'' ([`CoulombTable`]); the force
    /// loops use its tabulation in s = r² ([`SquaredDistanceTable`]), vectorized where the CPU allows.
    #[default]
    Tabulated,
}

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
    /// Lowest tabulated distance [length]; closer pairs (never at K_n = 2×10⁴) use the exact path.
    pub const R_LO: f64 = 0.3;

    /// Build the table for an exact potential.
    pub fn new(exact: DampedShiftedCoulomb) -> Self {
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
    pub fn squared(&self) -> &SquaredDistanceTable {
        &self.squared
    }

    /// Φ_elec/(q_i q_j) and Φ'/(r q_i q_j) at squared distance s = r² (no square root, no
    /// division on the tabulated range); see [`SquaredDistanceTable::unit_energy_force`].
    #[inline(always)]
    pub fn unit_energy_force_sq(&self, s: f64) -> (f64, f64) {
        self.squared.unit_energy_force(s)
    }

    /// The exact potential this table interpolates.
    pub fn exact(&self) -> &DampedShiftedCoulomb {
        &self.exact
    }

    #[inline(always)]
    fn locate(&self, r: f64) -> (usize, f64) {
        let u = (r - self.r_lo) * self.inv_width;
        let iv = (u as usize).min(N_INTERVALS - 1);
        // local t in [-1, 1]
        let t = 2.0 * (u - iv as f64) - 1.0;
        (iv, t)
    }

    /// Φ_elec/(q_i q_j) and Φ'/(q_i q_j) at r (forces and stress need no more).
    #[inline(always)]
    pub fn unit_energy_d1(&self, r: f64) -> (f64, f64) {
        if r >= self.rc {
            return (0.0, 0.0);
        }
        if r < self.r_lo {
            let e = self.exact.unit_terms(r);
            return (e.energy, e.d1);
        }
        let (iv, t) = self.locate(r);
        let c = &self.coefs[iv];
        (horner(&c[0], t), horner(&c[1], t))
    }

    /// Φ_elec/(q_i q_j) and its first two derivatives at r.
    #[inline(always)]
    pub fn unit_terms(&self, r: f64) -> PairTerms {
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
pub const SQ_BITS: u32 = 6;
/// Degree of the polynomials of [`SquaredDistanceTable`].
pub const SQ_DEGREE: usize = 5;
/// f64s per row of [`SquaredDistanceTable`]: energy coefficients c₀..c₅, force coefficients
/// c₀..c₅, padding to 128 bytes (two cache lines, row-aligned).
pub const SQ_STRIDE: usize = 16;
/// Offset of the force coefficients within a row.
pub const SQ_FORCE: usize = SQ_DEGREE + 1;
/// Number of low mantissa bits below the bin index.
const SQ_SHIFT: u32 = 52 - SQ_BITS;
const MANTISSA_MASK: u64 = (1u64 << 52) - 1;

/// One row of [`SquaredDistanceTable`], aligned so that it spans exactly two cache lines.
#[derive(Debug, Clone, Copy)]
#[repr(C, align(128))]
pub struct SquaredRow(pub [f64; SQ_STRIDE]);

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
pub struct SquaredDistanceTable {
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
    pub fn new(exact: DampedShiftedCoulomb) -> Self {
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
                    let (e, d1) = unit_energy_d1_unclipped(&exact, r);
                    ev.push(e);
                    gv.push(d1 / r);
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
    pub fn rows(&self) -> &[SquaredRow] {
        &self.rows
    }

    /// `base`: the bin of s is `(s.to_bits() >> (52 − SQ_BITS)) − base`.
    pub fn base(&self) -> u64 {
        self.base
    }

    /// Smallest tabulated s; below it use the exact formula.
    pub fn s_lo(&self) -> f64 {
        self.s_lo
    }

    /// R_c²: at and beyond it the term is zero.
    pub fn rc2(&self) -> f64 {
        self.rc2
    }

    /// A tabulated s (any, used to keep vector lanes that are out of range in bounds).
    pub fn s_inside(&self) -> f64 {
        0.5 * (self.s_lo + self.rc2)
    }

    /// Row index and local variable u of a tabulated s (s_lo ≤ s < R_c²).
    #[inline(always)]
    pub fn locate(&self, s: f64) -> (usize, f64) {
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
    pub fn local_masks() -> (u64, u64, u64, u64) {
        (MANTISSA_MASK, MANTISSA_MASK & !((1u64 << SQ_SHIFT) - 1), 1.0f64.to_bits(), 1u64 << (SQ_SHIFT - 1))
    }

    /// Shift from the bits of s to its bin index.
    pub const SHIFT: u32 = SQ_SHIFT;

    /// Φ_elec/(q_i q_j) and Φ'/(r q_i q_j) at s = r² (r = √s): tabulated on [s_lo, R_c²), zero at
    /// and beyond R_c², exact below s_lo. Portable scalar code (plain multiply and add, no FMA);
    /// the vector kernel evaluates the same polynomials with FMA, which differs in the last bits.
    #[inline(always)]
    // `!(s < R_c²)` also sends NaN to the zero branch instead of into the table.
    #[allow(clippy::neg_cmp_op_on_partial_ord)]
    pub fn unit_energy_force(&self, s: f64) -> (f64, f64) {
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

/// Φ_elec/(q_i q_j) and Φ'/(q_i q_j) by the formula of [`DampedShiftedCoulomb::unit_terms`] without
/// its cut at R_c: the analytic continuation beyond R_c, which the last bin is fitted to.
fn unit_energy_d1_unclipped(exact: &DampedShiftedCoulomb, r: f64) -> (f64, f64) {
    let f = erfc_over_r_derivatives_012(exact.alpha, r);
    let c = &exact.f_at_rc;
    let x = r - exact.rc;
    let p0 = c[0] + x * (c[1] + x * (c[2] / 2.0 + x * (c[3] / 6.0 + x * c[4] / 24.0)));
    let p1 = c[1] + x * (c[2] + x * (c[3] / 2.0 + x * c[4] / 6.0));
    (f[0] - p0, f[1] - p1)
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

/// The full pair potential Φ = Φ_elas + Φ_elec (paper Eq. 5), statically composed.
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
    pub fn new(params: &crate::state::PotentialParams) -> Self {
        let coulomb = DampedShiftedCoulomb::new(params.alpha, params.rc);
        Self { hertz: Hertz { kn: params.kn }, coulomb, table: CoulombTable::new(coulomb), kernel: Kernel::default() }
    }

    /// The same potential with another kernel.
    pub fn with_kernel(mut self, kernel: Kernel) -> Self {
        self.kernel = kernel;
        self
    }

    /// Largest distance at which any term is non-zero: max(R_c, largest contact distance).
    pub fn cutoff(&self) -> f64 {
        self.coulomb.rc.max(crate::state::LARGE_DIAMETER)
    }

    /// Φ_elec and derivatives for charge product `qq` at r, by the selected kernel.
    #[inline(always)]
    pub fn coulomb_terms(&self, r: f64, qq: f64) -> PairTerms {
        let u = match self.kernel {
            Kernel::Exact => self.coulomb.unit_terms(r),
            Kernel::Tabulated => self.table.unit_terms(r),
        };
        PairTerms { energy: qq * u.energy, d1: qq * u.d1, d2: qq * u.d2 }
    }

    /// Φ (split into elastic and electrostatic parts) and derivatives for one pair.
    #[inline(always)]
    pub fn terms(&self, r: f64, di: f64, dj: f64, qq: f64) -> (PairTerms, PairTerms) {
        (self.hertz.terms(r, di, dj), self.coulomb_terms(r, qq))
    }
}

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
            let contact = Hertz::contact(di, dj);
            for &frac in &[0.999, 0.99, 0.95, 0.9] {
                let r = contact * frac;
                let t = h.terms(r, di, dj);
                let fd1 = richardson(|x| h.terms(x, di, dj).energy, r, 1e-5);
                let fd2 = richardson(|x| h.terms(x, di, dj).d1, r, 1e-5);
                assert!((fd1 - t.d1).abs() < 1e-8 * t.d1.abs(), "{di},{dj} r={r}: {fd1} vs {}", t.d1);
                assert!((fd2 - t.d2).abs() < 1e-7 * t.d2.abs(), "{di},{dj} r={r}: {fd2} vs {}", t.d2);
            }
            assert_eq!(h.terms(contact, di, dj), PairTerms::default());
            assert_eq!(h.terms(contact + 0.1, di, dj), PairTerms::default());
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
        let params = crate::state::PotentialParams::default();
        let exact = PairPotential::new(&params).with_kernel(Kernel::Exact);
        let fast = PairPotential::new(&params).with_kernel(Kernel::Tabulated);
        let scale_of = DampedShiftedCoulomb::new(params.alpha, params.rc);
        let n = 200_000;
        let mut worst = 0.0f64;
        for &(di, dj) in &[(1.0, 1.0), (1.0, 1.4), (1.4, 1.4)] {
            for &qq in &[1.0, -1.0] {
                for k in 0..=n {
                    let r = 0.3 + (params.rc - 0.3) * k as f64 / n as f64;
                    let (he, ce) = exact.terms(r, di, dj, qq);
                    let (hf, cf) = fast.terms(r, di, dj, qq);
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
        let params = crate::state::PotentialParams::default();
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
