//! Observables of MODEL.md: energies, forces, virial stress, pressure, polarization.
//!
//! Sign conventions: d = r_j − r_i (minimum image); Φ'(r) d/r is ∂Φ/∂r_j, so the pair force on
//! j is −Φ' d/r and on i is +Φ' d/r. Stress is the pair virial with tension positive,
//! σ^{αβ} = (1/L²) Σ_{i<j} Φ'(r) d^α d^β / r, which equals (1/L²) ∂U_pair/∂γ for αβ = xy.
//!
//! The pair loops work with s = r² and the pair's Φ'/r: the tabulated Coulomb term is a table in
//! s (`crate::potential::SquaredDistanceTable`), so only the rare pairs that may be in Hertz
//! contact take a square root. The list's fixed row blocks are evaluated in parallel, each into
//! its own buffers, and reduced in block order: bit-identical for any thread count. With the
//! tabulated kernel on a CPU with AVX2 + FMA (detected at run time) a block runs the vector loop
//! of `avx2`; otherwise, and for the exact kernel and the O(N²) reference, the scalar
//! `Partial::add_pair`. These loops are specialised to the paper's Hertz + Coulomb
//! ([`PairPotential`]); [`evaluate_reference`] is the plain loop over any pair potential
//! written as [`PairTerm`]s, and their reference.

use crate::neighbor::{NeighborList, DEFAULT_SKIN};
use crate::potential::{Composite, Hertz, Kernel, Pair, PairPotential, PairTerm, PairTerms};
use crate::state::State;
use crate::Result;
use rayon::prelude::*;

/// Energies, forces and virial of one state.
#[derive(Debug, Clone, PartialEq)]
pub struct Evaluation {
    /// U_elas = Σ_{i<j} Φ_elas [qÂ²/d].
    pub energy_elastic: f64,
    /// U_elec = Σ_{i<j} Φ_elec [qÂ²/d].
    pub energy_electrostatic: f64,
    /// U_field = −Σ_i q_i r_i · E over tracked positions [qÂ²/d].
    pub energy_field: f64,
    /// Total forces F_i = −∂U/∂r_i [q²/d²], the field's included.
    pub forces: Vec<[f64; 2]>,
    /// Pair virial W^{αβ} = Σ_{i<j} Φ'(r) d^α d^β / r as [xx, xy, yy] [qÂ²/d].
    pub virial: [f64; 3],
    /// Box area L² used for the stress \[d²\].
    pub area: f64,
}

impl Evaluation {
    /// The 2N vector of total forces, flattened (index 2i + α).
    pub fn flat_forces(&self) -> Vec<f64> {
        self.forces.iter().flat_map(|f| [f[0], f[1]]).collect()
    }

    /// U = U_elas + U_elec + U_field.
    pub fn energy_total(&self) -> f64 {
        self.energy_elastic + self.energy_electrostatic + self.energy_field
    }
    /// U_pair = U_elas + U_elec (what the paper's figures plot as "U").
    pub fn energy_pair(&self) -> f64 {
        self.energy_elastic + self.energy_electrostatic
    }
    /// Stress [σ^xx, σ^xy, σ^yy] = W/L², tension positive [q²/d³].
    pub fn stress(&self) -> [f64; 3] {
        [self.virial[0] / self.area, self.virial[1] / self.area, self.virial[2] / self.area]
    }
    /// Pressure p = −(σ^xx + σ^yy)/2, positive for a compressed packing.
    pub fn pressure(&self) -> f64 {
        let s = self.stress();
        -0.5 * (s[0] + s[2])
    }
    /// max_i |F_i| (Euclidean norm per particle); NaN if any force is NaN.
    pub fn max_force(&self) -> f64 {
        crate::flat::max_propagating_nan(self.forces.iter().map(|f| (f[0] * f[0] + f[1] * f[1]).sqrt()))
    }

    /// Refuse an evaluation with a non-finite energy, force or stress ([`Error::Numerical`]),
    /// naming the first such quantity (and the particle, for a force).
    ///
    /// [`Error::Numerical`]: crate::Error::Numerical
    pub(crate) fn ensure_finite(&self) -> Result<()> {
        let fail = |what: String| {
            Err(crate::Error::Numerical(format!(
                "the evaluation gave a non-finite {what}: the state or the potential's parameters are outside \
                 the range where f64 arithmetic is meaningful"
            )))
        };
        for (name, v) in [
            ("elastic energy U_elas", self.energy_elastic),
            ("electrostatic energy U_elec", self.energy_electrostatic),
            ("field energy U_field", self.energy_field),
        ] {
            if !v.is_finite() {
                return fail(format!("{name} ({v})"));
            }
        }
        if let Some(i) = self.forces.iter().position(|f| !(f[0].is_finite() && f[1].is_finite())) {
            return fail(format!("force on particle {i} ({:?})", self.forces[i]));
        }
        if let Some(k) = self.virial.iter().position(|v| !v.is_finite()) {
            return fail(format!("stress component {} ({})", ["xx", "xy", "yy"][k], self.virial[k] / self.area));
        }
        Ok(())
    }
}

/// Polarization P^α = (1/L²) Σ_i q_i r_i^α over tracked positions [q/d].
pub fn polarization(state: &State) -> [f64; 2] {
    let mut p = [0.0; 2];
    for (r, q) in state.positions.iter().zip(&state.charges) {
        p[0] += q * r[0];
        p[1] += q * r[1];
    }
    [p[0] / state.cell.area(), p[1] / state.cell.area()]
}

/// U_field = −Σ_i q_i r_i · E.
pub(crate) fn field_energy(state: &State) -> f64 {
    // 0.0 − Σ (not −Σ) so a zero field gives +0.0, not −0.0, in the outputs.
    0.0 - state
        .positions
        .iter()
        .zip(&state.charges)
        .map(|(r, q)| q * (r[0] * state.field[0] + r[1] * state.field[1]))
        .sum::<f64>()
}

/// Accumulators of one block of pairs.
#[derive(Clone)]
struct Partial {
    elastic: f64,
    electrostatic: f64,
    virial: [f64; 3],
    /// Forces of particles `offset..` as [x, y] pairs: a block of rows [begin, end) of a half
    /// list only touches particles ≥ begin, so it needs no buffer below.
    forces: Vec<f64>,
    offset: usize,
}

/// What every pair of one evaluation shares: the state's arrays, the box and the potential.
struct PairContext<'a> {
    pot: &'a PairPotential,
    positions: &'a [[f64; 2]],
    diameters: &'a [f64],
    charges: &'a [f64],
    cell: crate::geometry::LeesEdwardsBox,
    /// Pairs with s = r² below this may be in Hertz contact (or closer than the Coulomb table):
    /// (largest diameter)² · (1 + 1e-12), at least the table's first s. A superset of
    /// r = √s < R_ij for every pair: the per-pair test is then done exactly as [`Hertz`]'s `terms`.
    s_special: f64,
}

impl<'a> PairContext<'a> {
    fn new(state: &'a State, pot: &'a PairPotential) -> Self {
        let dmax = crate::flat::max_propagating_nan(state.diameters.iter().cloned());
        let s_special = (dmax * dmax * (1.0 + 1e-12)).max(pot.table.squared().s_lo());
        Self {
            pot,
            positions: &state.positions,
            diameters: &state.diameters,
            charges: &state.charges,
            cell: state.cell,
            s_special,
        }
    }

    /// Φ_elec/(q_i q_j) and Φ'/(r q_i q_j) at s = r² by the selected kernel (scalar).
    #[inline(always)]
    fn unit_coulomb(&self, s: f64) -> (f64, f64) {
        match self.pot.kernel {
            Kernel::Tabulated => self.pot.table.unit_energy_force_sq(s),
            Kernel::Exact => {
                let r = s.sqrt();
                let t = self.pot.coulomb.unit_terms(r);
                (t.energy, t.d1 / r)
            }
        }
    }

    /// The Hertz term of a pair at s = r², if in contact: (Φ_elas, Φ'_elas / r). The contact test
    /// r < R_ij and the terms are computed exactly as in [`Hertz`]'s `terms` from r = √s; the
    /// scalar and the vector loops both call this, in pair order, so U_elas is bit-identical
    /// between them and between kernels.
    #[inline(always)]
    fn hertz(&self, s: f64, di: f64, dj: f64) -> Option<(f64, f64)> {
        let r = s.sqrt();
        let contact = Hertz::contact(di, dj);
        if r < contact {
            let h = Hertz::terms_at_overlap(self.pot.hertz.kn * Hertz::sqrt_reff(di, dj), contact - r);
            Some((h.energy, h.d1 / r))
        } else {
            None
        }
    }
}

impl Partial {
    /// Zeroed accumulators for a block whose forces touch only particles `offset..n`.
    fn new(n: usize, offset: usize) -> Self {
        Self { elastic: 0.0, electrostatic: 0.0, virial: [0.0; 3], forces: vec![0.0; 2 * (n - offset)], offset }
    }

    /// Add the pair (i, j) at minimum-image separation d = (dx, dy) (scalar reference code: the
    /// portable path, the brute-force reference and the exact kernel).
    #[inline(always)]
    fn add_pair(&mut self, ctx: &PairContext, i: usize, j: usize, dx: f64, dy: f64) {
        let s = dx * dx + dy * dy;
        if s >= ctx.s_special && s >= ctx.pot.coulomb.rc * ctx.pot.coulomb.rc {
            return;
        }
        let qq = ctx.charges[i] * ctx.charges[j];
        let (ue, ug) = ctx.unit_coulomb(s);
        self.electrostatic += qq * ue;
        // Φ'/r of the pair.
        let mut g = qq * ug;
        if s < ctx.s_special {
            if let Some((e, h)) = ctx.hertz(s, ctx.diameters[i], ctx.diameters[j]) {
                self.elastic += e;
                g += h;
            }
        }
        self.add_force(i, j, dx, dy, g);
    }

    /// The pair force F_ij = g d (g = Φ'/r), equal and opposite on i and j (Newton's third
    /// law), and its virial d ⊗ F.
    #[inline(always)]
    fn add_force(&mut self, i: usize, j: usize, dx: f64, dy: f64, g: f64) {
        let (fx, fy) = (g * dx, g * dy);
        let (a, b) = (2 * (i - self.offset), 2 * (j - self.offset));
        self.forces[a] += fx;
        self.forces[a + 1] += fy;
        self.forces[b] -= fx;
        self.forces[b + 1] -= fy;
        self.virial[0] += fx * dx;
        self.virial[1] += fx * dy;
        self.virial[2] += fy * dy;
    }

    /// Add the pair (i, j) at separation d, distance r, with its Φ_elas and Φ_elec terms
    /// (the generic loop).
    #[allow(clippy::too_many_arguments)]
    fn add_terms(
        &mut self,
        i: usize,
        j: usize,
        dx: f64,
        dy: f64,
        r: f64,
        elastic: PairTerms,
        electrostatic: PairTerms,
    ) {
        self.elastic += elastic.energy;
        self.electrostatic += electrostatic.energy;
        let g = (elastic.d1 + electrostatic.d1) / r;
        self.add_force(i, j, dx, dy, g);
    }

    /// Sum partials in their fixed order and add the field.
    fn finish(parts: Vec<Partial>, state: &State) -> Evaluation {
        let n = state.n();
        let mut forces = vec![[0.0; 2]; n];
        let (mut el, mut co, mut vir) = (0.0, 0.0, [0.0; 3]);
        for p in &parts {
            el += p.elastic;
            co += p.electrostatic;
            for k in 0..3 {
                vir[k] += p.virial[k];
            }
            for (f, pf) in forces[p.offset..].iter_mut().zip(p.forces.chunks_exact(2)) {
                f[0] += pf[0];
                f[1] += pf[1];
            }
        }
        for i in 0..n {
            forces[i][0] += state.charges[i] * state.field[0];
            forces[i][1] += state.charges[i] * state.field[1];
        }
        Evaluation {
            energy_elastic: el,
            energy_electrostatic: co,
            energy_field: field_energy(state),
            forces,
            virial: vir,
            area: state.cell.area(),
        }
    }
}

/// The rows [begin, end) of the list by the scalar code.
fn block_scalar(ctx: &PairContext, list: &NeighborList, begin: usize, end: usize) -> Partial {
    let mut part = Partial::new(ctx.positions.len(), begin);
    for i in begin..end {
        let pi = ctx.positions[i];
        for &j in list.row(i) {
            let j = j as usize;
            let pj = ctx.positions[j];
            let (dx, dy) = ctx.cell.minimum_image(pj[0] - pi[0], pj[1] - pi[1]);
            part.add_pair(ctx, i, j, dx, dy);
        }
    }
    part
}

/// Which loop evaluates a block.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Path {
    /// Scalar code (any CPU, either kernel).
    Scalar,
    /// The AVX2 + FMA loop, 4 pairs at a time (tabulated kernel only).
    #[cfg(target_arch = "x86_64")]
    Avx2,
}

impl Path {
    /// The fastest path this CPU runs for `kernel`.
    fn best(kernel: Kernel) -> Path {
        #[cfg(target_arch = "x86_64")]
        if kernel == Kernel::Tabulated && is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
            return Path::Avx2;
        }
        let _ = kernel;
        Path::Scalar
    }
}

fn evaluate_on(state: &State, pot: &PairPotential, list: &NeighborList, path: Path) -> Evaluation {
    let ctx = PairContext::new(state, pot);
    let parts: Vec<Partial> = list
        .blocks
        .par_iter()
        .map(|&(begin, end)| match path {
            Path::Scalar => block_scalar(&ctx, list, begin, end),
            // SAFETY: `Path::best` chose this path only where the CPU has AVX2 and FMA.
            #[cfg(target_arch = "x86_64")]
            Path::Avx2 => unsafe { avx2::block(&ctx, list, begin, end) },
        })
        .collect();
    Partial::finish(parts, state)
}

/// Energies, forces and stress over the neighbour list (which must be valid for `state`),
/// in parallel over the list's fixed blocks; bit-identical for any thread count.
///
/// With the tabulated kernel on a CPU with AVX2 and FMA (detected at run time) the pair loop is
/// vectorized, 4 pairs at a time; otherwise it is the portable scalar loop of
/// [`evaluate_portable`]. The two agree to rounding (FMA), not bit for bit; a given machine
/// always takes the same path.
pub fn evaluate(state: &State, pot: &PairPotential, list: &NeighborList) -> Evaluation {
    evaluate_on(state, pot, list, Path::best(pot.kernel))
}

/// [`evaluate`] by the portable scalar loop whatever the CPU (the vector loop's reference).
pub fn evaluate_portable(state: &State, pot: &PairPotential, list: &NeighborList) -> Evaluation {
    evaluate_on(state, pot, list, Path::Scalar)
}

/// The same observables by the O(N²) double loop over all pairs (the reference).
pub fn evaluate_brute_force(state: &State, pot: &PairPotential) -> Evaluation {
    let n = state.n();
    let ctx = PairContext::new(state, pot);
    let mut part = Partial::new(n, 0);
    for i in 0..n {
        let pi = state.positions[i];
        for j in i + 1..n {
            let pj = state.positions[j];
            let (dx, dy) = state.cell.minimum_image(pj[0] - pi[0], pj[1] - pi[1]);
            part.add_pair(&ctx, i, j, dx, dy);
        }
    }
    Partial::finish(vec![part], state)
}

/// Energies, forces and stress of any pair potential Φ = Φ_elas + Φ_elec over the neighbour
/// list (valid for `state`, covering [`crate::potential::interaction_range`]), by the plain
/// scalar loop: per pair r = |d|, the terms of [`PairTerm::terms`], the pair force Φ'(r) d/r
/// (MODEL.md sign conventions, as [`evaluate`]). Serial, rows in order.
///
/// This is the loop every registered potential ([`crate::potential::REGISTRY`]) runs, and the
/// reference the specialised [`evaluate`] of the paper's potential is tested against.
pub fn evaluate_reference<E: PairTerm, C: PairTerm>(
    state: &State,
    pot: &Composite<E, C>,
    list: &NeighborList,
) -> Evaluation {
    let mut part = Partial::new(state.n(), 0);
    for i in 0..state.n() {
        let pi = state.positions[i];
        for &j in list.row(i) {
            let j = j as usize;
            let pj = state.positions[j];
            let (dx, dy) = state.cell.minimum_image(pj[0] - pi[0], pj[1] - pi[1]);
            let pair = Pair::of(&state.diameters, &state.charges, i, j);
            let (s, cutoff) = (dx * dx + dy * dy, pot.cutoff(&pair));
            if s < cutoff * cutoff {
                let r = s.sqrt();
                let (e, c) = pot.split_terms(r, &pair);
                part.add_terms(i, j, dx, dy, r, e, c);
            }
        }
    }
    Partial::finish(vec![part], state)
}

/// Per-row scratch of the vector loop (see [`avx2`]): phase 1 writes every pair's separation,
/// s, masked q_i q_j, table row offset and local variable and lists the possible contacts;
/// phase 2 adds their Hertz Φ'/r to `g_extra`; phase 3 reads everything back.
#[cfg(target_arch = "x86_64")]
struct RowScratch {
    /// The row's j, padded to whole batches with copies of its first j.
    j: Vec<u32>,
    dx: Vec<f64>,
    dy: Vec<f64>,
    s: Vec<f64>,
    u: Vec<f64>,
    qq: Vec<f64>,
    g_extra: Vec<f64>,
    offset: Vec<u64>,
    /// Positions within the row of the pairs that may be in contact, ascending.
    special: Vec<u32>,
}

#[cfg(target_arch = "x86_64")]
impl RowScratch {
    /// Room for the longest row of [begin, end), rounded up to whole batches of `w`.
    fn new(list: &NeighborList, begin: usize, end: usize, w: usize) -> Self {
        let longest = (begin..end).map(|i| list.row(i).len()).max().unwrap_or(0);
        let n = longest.div_ceil(w) * w;
        let f = || vec![0.0; n];
        Self {
            j: vec![0; n],
            dx: f(),
            dy: f(),
            s: f(),
            u: f(),
            qq: f(),
            g_extra: f(),
            offset: vec![0; n],
            special: vec![0; n],
        }
    }

    /// Copy `row` into `j`, padded with its first entry to a multiple of `w`, after checking that
    /// every j is in `begin..n` (the vector loop indexes with them unchecked; a valid half list
    /// always passes, and a corrupt one panics here as the scalar loop's bounds checks would).
    fn load_row(&mut self, row: &[u32], w: usize, begin: usize, n: usize) {
        let (lo, hi) = row.iter().fold((u32::MAX, 0), |(lo, hi), &j| (lo.min(j), hi.max(j)));
        assert!(row.is_empty() || (lo as usize >= begin && (hi as usize) < n), "neighbour list does not fit the state");
        self.j[..row.len()].copy_from_slice(row);
        let padded = row.len().div_ceil(w) * w;
        if let Some(&first) = row.first() {
            self.j[row.len()..padded].fill(first);
        }
    }
}

/// The tabulated kernel's pair loop in AVX2 + FMA, four pairs of one row at a time, in three
/// phases per row i.
///
/// 1. Geometry (vector): x_j, y_j are loaded as the 16-byte [x, y] pairs of lanes 0|2 and 1|3
///    and unpacked; the minimum image and s = r² are computed with exactly the operations of
///    [`LeesEdwardsBox::minimum_image`] (no FMA there, so d and s are bit-identical to the
///    scalar loop's); the table row and local variable of each s are read off its bits
///    ([`SquaredDistanceTable`]). All is written to the row scratch, and the pairs that may be in
///    contact (s below the largest diameter squared, or below the table: ~1% of pairs) are
///    listed in order.
/// 2. Contacts (scalar): the listed pairs get the Hertz term of [`PairContext::hertz`], its
///    energy added in pair order exactly as the scalar loop adds it, so U_elas is bit-identical
///    between the paths and between kernels; its Φ'/r is kept for phase 3.
/// 3. Coulomb and forces (vector, branch-free): the twelve coefficients of the four lanes' rows
///    are loaded and transposed by the same 16-byte pairing (coefficients n, n+1 of a row are
///    adjacent), both polynomials are evaluated with FMA, and the forces accumulated: the force
///    on i and the energy and virial sums in registers, the force on j subtracted lane by lane
///    (the j of one row are distinct, so lanes of a batch never collide).
///
/// Splitting phases 1 and 3 (a measured 20% on the paper's packing) takes the coefficient loads
/// off the long dependency chain positions → minimum image → s → bin → address that a fused
/// loop waits on, and keeps the rare contact branch out of the vector loops.
///
/// Padding lanes past the end of a row repeat its first j and get s = +∞: q_i q_j masked to 0,
/// Φ'/r = 0, so they contribute exactly ±0 to every sum and to the force they are subtracted
/// from.
///
/// [`LeesEdwardsBox::minimum_image`]: crate::geometry::LeesEdwardsBox::minimum_image
/// [`SquaredDistanceTable`]: crate::potential::SquaredDistanceTable
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::{NeighborList, PairContext, Partial, RowScratch};
    use crate::potential::{SquaredDistanceTable, SQ_DEGREE, SQ_FORCE, SQ_STRIDE};
    use std::arch::x86_64::*;

    // The row offset is the bin index shifted left by 4; the polynomials have six coefficients.
    const _: () = assert!(SQ_STRIDE == 16 && SQ_DEGREE == 5);

    /// a₀ + a₁ + a₂ + a₃ in a fixed association.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    fn hsum(v: __m256d) -> f64 {
        let pair = _mm_add_pd(_mm256_castpd256_pd128(v), _mm256_extractf128_pd::<1>(v));
        _mm_cvtsd_f64(_mm_add_sd(pair, _mm_unpackhi_pd(pair, pair)))
    }

    /// [a₀, a₁ | b₀, b₁]: two 16-byte pairs in one register.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn pair2(a: *const f64, b: *const f64) -> __m256d {
        _mm256_insertf128_pd::<1>(_mm256_castpd128_pd256(_mm_loadu_pd(a)), _mm_loadu_pd(b))
    }

    /// Lane-wise `geometry::nearest_integer`: x + 1.5·2⁵² − 1.5·2⁵², the same two roundings.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    fn nearest_integer(x: __m256d) -> __m256d {
        let magic = _mm256_set1_pd(6755399441055744.0);
        _mm256_sub_pd(_mm256_add_pd(x, magic), magic)
    }

    /// The rows [begin, end) of the list.
    ///
    /// # Safety
    /// The CPU must support AVX2 and FMA.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn block(ctx: &PairContext, list: &NeighborList, begin: usize, end: usize) -> Partial {
        let n = ctx.positions.len();
        let table = ctx.pot.table.squared();
        let (mantissa, bin_bits, one, half_bin) = SquaredDistanceTable::local_masks();
        let one_half_bin = _mm256_set1_epi64x((one | half_bin) as i64);
        let mantissa = _mm256_set1_epi64x(mantissa as i64);
        let bin_bits = _mm256_set1_epi64x(bin_bits as i64);
        let one = _mm256_set1_epi64x(one as i64);
        let base16 = _mm256_set1_epi64x((table.base() << 4) as i64);
        let l = _mm256_set1_pd(ctx.cell.length);
        // The same 1/L as `minimum_image` computes.
        let inv_l = _mm256_set1_pd(1.0 / ctx.cell.length);
        let gamma = _mm256_set1_pd(ctx.cell.strain_xy);
        let s_lo = _mm256_set1_pd(table.s_lo());
        let rc2 = _mm256_set1_pd(table.rc2());
        let s_inside = _mm256_set1_pd(table.s_inside());
        let s_special = _mm256_set1_pd(ctx.s_special);
        let infinity = _mm256_set1_pd(f64::INFINITY);
        let lane_ids = _mm256_set_epi64x(3, 2, 1, 0);
        let pos = ctx.positions.as_ptr() as *const f64;
        let charges = ctx.charges.as_ptr();
        let rows = table.rows().as_ptr() as *const f64;

        let mut part = Partial::new(n, begin);
        let forces = part.forces.as_mut_ptr();
        let sc = &mut RowScratch::new(list, begin, end, 4);
        let zero = _mm256_setzero_pd();
        let (mut sum_e, mut vxx, mut vxy, mut vyy) = (zero, zero, zero, zero);
        for i in begin..end {
            let row = list.row(i);
            let pi = ctx.positions[i];
            let (xi, yi) = (_mm256_set1_pd(pi[0]), _mm256_set1_pd(pi[1]));
            let qi = _mm256_set1_pd(ctx.charges[i]);
            // From here on every j of the row (padding included) is in begin..n.
            sc.load_row(row, 4, begin, n);

            // Phase 1: geometry of the whole row.
            let mut n_special = 0;
            for at in (0..row.len()).step_by(4) {
                let j = [0, 1, 2, 3].map(|k| *sc.j.get_unchecked(at + k) as usize);
                let p02 = pair2(pos.add(2 * j[0]), pos.add(2 * j[2]));
                let p13 = pair2(pos.add(2 * j[1]), pos.add(2 * j[3]));
                let qj = _mm256_set_pd(*charges.add(j[3]), *charges.add(j[2]), *charges.add(j[1]), *charges.add(j[0]));
                // Minimum image, operation for operation as `LeesEdwardsBox::minimum_image`.
                let mut dx = _mm256_sub_pd(_mm256_unpacklo_pd(p02, p13), xi);
                let mut dy = _mm256_sub_pd(_mm256_unpackhi_pd(p02, p13), yi);
                let m = nearest_integer(_mm256_mul_pd(dy, inv_l));
                dx = _mm256_sub_pd(dx, _mm256_mul_pd(_mm256_mul_pd(m, gamma), l));
                dy = _mm256_sub_pd(dy, _mm256_mul_pd(m, l));
                dx = _mm256_sub_pd(dx, _mm256_mul_pd(nearest_integer(_mm256_mul_pd(dx, inv_l)), l));
                let mut s = _mm256_add_pd(_mm256_mul_pd(dx, dx), _mm256_mul_pd(dy, dy));
                if at + 4 > row.len() {
                    let valid = _mm256_set1_epi64x((row.len() - at) as i64);
                    let live = _mm256_castsi256_pd(_mm256_cmpgt_epi64(valid, lane_ids));
                    s = _mm256_blendv_pd(infinity, s, live);
                }
                // Row offset and local variable; lanes outside [s_lo, R_c²) look up an inside s.
                let inside = _mm256_cmp_pd::<_CMP_LT_OQ>(s, rc2);
                let in_table = _mm256_and_pd(_mm256_cmp_pd::<_CMP_GE_OQ>(s, s_lo), inside);
                let bits = _mm256_castpd_si256(_mm256_blendv_pd(s_inside, s, in_table));
                let offset = _mm256_sub_epi64(
                    _mm256_slli_epi64::<4>(_mm256_srli_epi64::<{ SquaredDistanceTable::SHIFT as i32 }>(bits)),
                    base16,
                );
                let y = _mm256_castsi256_pd(_mm256_or_si256(_mm256_and_si256(bits, mantissa), one));
                let yc = _mm256_castsi256_pd(_mm256_or_si256(_mm256_and_si256(bits, bin_bits), one_half_bin));
                // q_i q_j inside R_c, 0 beyond (and in padding lanes).
                let qq = _mm256_and_pd(_mm256_mul_pd(qi, qj), inside);
                _mm256_storeu_pd(sc.dx.as_mut_ptr().add(at), dx);
                _mm256_storeu_pd(sc.dy.as_mut_ptr().add(at), dy);
                _mm256_storeu_pd(sc.s.as_mut_ptr().add(at), s);
                _mm256_storeu_pd(sc.u.as_mut_ptr().add(at), _mm256_sub_pd(y, yc));
                _mm256_storeu_pd(sc.qq.as_mut_ptr().add(at), qq);
                _mm256_storeu_pd(sc.g_extra.as_mut_ptr().add(at), zero);
                _mm256_storeu_si256(sc.offset.as_mut_ptr().add(at) as *mut __m256i, offset);
                let mut special = _mm256_movemask_pd(_mm256_cmp_pd::<_CMP_LT_OQ>(s, s_special)) as u32;
                while special != 0 {
                    *sc.special.get_unchecked_mut(n_special) = at as u32 + special.trailing_zeros();
                    n_special += 1;
                    special &= special - 1;
                }
            }

            // Phase 2: possible contacts, in pair order, by the scalar code.
            for &k in &sc.special[..n_special] {
                let k = k as usize;
                let (j, s) = (row[k] as usize, sc.s[k]);
                if s < table.s_lo() {
                    // Closer than the table (never at the paper's K_n): the exact formula.
                    let qq = ctx.charges[i] * ctx.charges[j];
                    let (ue, ug) = table.unit_energy_force(s);
                    sc.qq[k] = 0.0;
                    part.electrostatic += qq * ue;
                    sc.g_extra[k] += qq * ug;
                }
                if let Some((e, g)) = ctx.hertz(s, ctx.diameters[i], ctx.diameters[j]) {
                    part.elastic += e;
                    sc.g_extra[k] += g;
                }
            }

            // Phase 3: Coulomb terms and forces.
            let (mut fxi, mut fyi) = (zero, zero);
            for at in (0..row.len()).step_by(4) {
                let o = sc.offset.as_ptr().add(at);
                let r = [0, 1, 2, 3].map(|k| rows.add(*o.add(k) as usize));
                // Coefficients c, c + 1 of the four rows: [A B C D] from [A | C] and [B | D].
                let coef2 = |c: usize| {
                    let ac = pair2(r[0].add(c), r[2].add(c));
                    let bd = pair2(r[1].add(c), r[3].add(c));
                    (_mm256_unpacklo_pd(ac, bd), _mm256_unpackhi_pd(ac, bd))
                };
                let u = _mm256_loadu_pd(sc.u.as_ptr().add(at));
                let u2 = _mm256_mul_pd(u, u);
                // Estrin's form, as `potential::estrin5`.
                let poly = |first: usize| {
                    let (c0, c1) = coef2(first);
                    let (c2, c3) = coef2(first + 2);
                    let (c4, c5) = coef2(first + 4);
                    let p01 = _mm256_fmadd_pd(c1, u, c0);
                    let p23 = _mm256_fmadd_pd(c3, u, c2);
                    let p45 = _mm256_fmadd_pd(c5, u, c4);
                    _mm256_fmadd_pd(u2, _mm256_fmadd_pd(u2, p45, p23), p01)
                };
                let qq = _mm256_loadu_pd(sc.qq.as_ptr().add(at));
                let e = _mm256_mul_pd(qq, poly(0));
                let g = _mm256_fmadd_pd(qq, poly(SQ_FORCE), _mm256_loadu_pd(sc.g_extra.as_ptr().add(at)));
                let dx = _mm256_loadu_pd(sc.dx.as_ptr().add(at));
                let dy = _mm256_loadu_pd(sc.dy.as_ptr().add(at));
                let fx = _mm256_mul_pd(g, dx);
                let fy = _mm256_mul_pd(g, dy);
                fxi = _mm256_add_pd(fxi, fx);
                fyi = _mm256_add_pd(fyi, fy);
                sum_e = _mm256_add_pd(sum_e, e);
                vxx = _mm256_fmadd_pd(fx, dx, vxx);
                vxy = _mm256_fmadd_pd(fx, dy, vxy);
                vyy = _mm256_fmadd_pd(fy, dy, vyy);
                // F_j −= (fx, fy), lane by lane: unpacklo = [lane 0 | lane 2], unpackhi = [lane 1 | lane 3].
                let lo = _mm256_unpacklo_pd(fx, fy);
                let hi = _mm256_unpackhi_pd(fx, fy);
                let lanes = [
                    _mm256_castpd256_pd128(lo),
                    _mm256_castpd256_pd128(hi),
                    _mm256_extractf128_pd::<1>(lo),
                    _mm256_extractf128_pd::<1>(hi),
                ];
                // Padding lanes (±0) are subtracted too, after lane 0 whose j they repeat.
                for (k, lane) in lanes.iter().enumerate() {
                    let p = forces.add(2 * (*sc.j.get_unchecked(at + k) as usize - begin));
                    _mm_storeu_pd(p, _mm_sub_pd(_mm_loadu_pd(p), *lane));
                }
            }
            let p = forces.add(2 * (i - begin));
            *p += hsum(fxi);
            *p.add(1) += hsum(fyi);
        }
        part.electrostatic += hsum(sum_e);
        part.virial[0] += hsum(vxx);
        part.virial[1] += hsum(vxy);
        part.virial[2] += hsum(vyy);
        part
    }
}

/// The potential and its neighbour list: what a minimizer or protocol evaluates a state with
/// (how its Hessian is factorized is the [`crate::spectrum::Solver`]'s, passed beside it).
#[derive(Debug, Clone)]
pub struct ForceField {
    /// The pair potential.
    pub potential: PairPotential,
    /// The Verlet list, kept valid by [`ForceField::evaluate`].
    pub list: NeighborList,
    /// Number of evaluations done.
    pub evaluations: usize,
}

impl ForceField {
    /// A force field for `state` with the default kernel and skin.
    pub fn new(state: &State) -> Result<Self> {
        Self::with(state, Kernel::default(), DEFAULT_SKIN)
    }

    /// A force field with a chosen kernel and skin.
    pub fn with(state: &State, kernel: Kernel, skin: f64) -> Result<Self> {
        let potential = PairPotential::new(&state.params).with_kernel(kernel);
        let list = NeighborList::new(state, potential.cutoff(), skin)?;
        Ok(Self { potential, list, evaluations: 0 })
    }

    /// Evaluate `state`, rebuilding the list first if the state moved too far. A non-finite
    /// energy, force or stress is an error (`Evaluation::ensure_finite`), so that no minimizer
    /// or protocol takes NaN for a number.
    pub fn evaluate(&mut self, state: &State) -> Result<Evaluation> {
        if let Some(i) = state.positions.iter().position(|p| !(p[0].is_finite() && p[1].is_finite())) {
            return Err(crate::Error::Numerical(format!(
                "position of particle {i} is not finite ({:?})",
                state.positions[i]
            )));
        }
        self.list.update(state)?;
        self.evaluations += 1;
        let ev = evaluate(state, &self.potential, &self.list);
        ev.ensure_finite()?;
        Ok(ev)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::LeesEdwardsBox;
    use crate::state::{PotentialParams, LARGE_DIAMETER, SMALL_DIAMETER};

    /// N disks at random (overlaps allowed: many Hertz contacts) in an L × L box at `strain`,
    /// tracked over a few images; a field so that the field terms are exercised too.
    fn random_state(n: usize, length: f64, strain: f64, seed: u64) -> State {
        let mut x = seed;
        let mut uniform = move || {
            x = x.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (x >> 11) as f64 / (1u64 << 53) as f64
        };
        let (mut positions, mut diameters, mut charges) = (Vec::new(), Vec::new(), Vec::new());
        for i in 0..n {
            let (s, t) = (uniform() * 3.0 - 1.0, uniform() * 3.0 - 1.0);
            positions.push([length * (s + strain * t), length * t]);
            diameters.push(if i < n / 2 { SMALL_DIAMETER } else { LARGE_DIAMETER });
            charges.push(if i % 2 == 0 { 1.0 } else { -1.0 });
        }
        State {
            positions,
            diameters,
            charges,
            cell: LeesEdwardsBox::new(length, strain),
            field: [0.3, -0.2],
            params: PotentialParams::default(),
        }
    }

    fn example() -> State {
        crate::io::read_extxyz(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/packing_seed21.xyz"))
            .unwrap()
    }

    /// Per particle, Σ_j |Φ'(r_ij)| by the exact kernel: the scale of the sum its force is (a
    /// relaxed packing's net forces are ~1e-12 of it, so they are compared relative to this).
    fn force_scales(state: &State) -> Vec<f64> {
        let pot = PairPotential::new(&state.params).with_kernel(Kernel::Exact);
        let mut scale = vec![0.0; state.n()];
        for i in 0..state.n() {
            for j in i + 1..state.n() {
                let (pi, pj) = (state.positions[i], state.positions[j]);
                let (dx, dy) = state.cell.minimum_image(pj[0] - pi[0], pj[1] - pi[1]);
                let r = (dx * dx + dy * dy).sqrt();
                let (h, c) = pot.split_terms(r, &Pair::of(&state.diameters, &state.charges, i, j));
                let f = (h.d1 + c.d1).abs();
                scale[i] += f;
                scale[j] += f;
            }
        }
        scale
    }

    /// `b` agrees with the reference `a`: U_elas bit for bit; U_elec, the virial, and forces
    /// (relative to each particle's `force_scales`) to `tol`. Returns the worst relative difference.
    fn assert_close(a: &Evaluation, b: &Evaluation, fscale: &[f64], tol: f64, what: &str) -> f64 {
        assert_eq!(a.energy_elastic, b.energy_elastic, "{what}: U_elas");
        let mut worst = 0.0f64;
        let mut check = |x: f64, y: f64, scale: f64, name: &dyn Fn() -> String| {
            let rel = (x - y).abs() / scale;
            worst = worst.max(rel);
            assert!(rel < tol, "{what}: {} {x} vs {y}, relative {rel:e}", name());
        };
        check(a.energy_electrostatic, b.energy_electrostatic, a.energy_electrostatic.abs(), &|| "U_elec".into());
        for (i, (fa, fb)) in a.forces.iter().zip(&b.forces).enumerate() {
            for c in 0..2 {
                check(fa[c], fb[c], fscale[i], &|| format!("F[{i}][{c}]"));
            }
        }
        let vscale = a.virial.iter().map(|v| v.abs()).fold(0.0, f64::max);
        for c in 0..3 {
            check(a.virial[c], b.virial[c], vscale, &|| format!("virial {c}"));
        }
        worst
    }

    fn states() -> Vec<State> {
        let mut v = vec![example()];
        for (k, &strain) in [0.0, 0.37, -1.7].iter().enumerate() {
            v.push(random_state(400, 27.0, strain, 11 + k as u64));
        }
        v
    }

    /// The vector loop against the portable scalar loop of the same table: they differ only by
    /// FMA roundings (and summation order), never in U_elas.
    #[test]
    fn vector_loop_matches_portable_loop() {
        #[cfg(target_arch = "x86_64")]
        if Path::best(Kernel::Tabulated) == Path::Avx2 {
            for (k, state) in states().iter().enumerate() {
                let pot = PairPotential::new(&state.params);
                let list = NeighborList::new(state, pot.cutoff(), DEFAULT_SKIN).unwrap();
                let scalar = evaluate_on(state, &pot, &list, Path::Scalar);
                let vector = evaluate_on(state, &pot, &list, Path::Avx2);
                let w = assert_close(&scalar, &vector, &force_scales(state), 1e-13, &format!("state {k}"));
                eprintln!("state {k}: worst relative difference vector vs portable loop: {w:e}");
            }
            return;
        }
        crate::testhook::report_skipped(
            "vector_loop_matches_portable_loop",
            "no AVX2 + FMA on this CPU: only the portable loop exists here",
            false,
        );
    }

    /// Both tabulated loops against the exact kernel (the acceptance criterion, 1e-12).
    #[test]
    fn tabulated_loops_match_exact_kernel() {
        for (k, state) in states().iter().enumerate() {
            let exact = PairPotential::new(&state.params).with_kernel(Kernel::Exact);
            let fast = PairPotential::new(&state.params);
            let list = NeighborList::new(state, exact.cutoff(), DEFAULT_SKIN).unwrap();
            let reference = evaluate(state, &exact, &list);
            let fs = force_scales(state);
            let wp = assert_close(
                &reference,
                &evaluate_portable(state, &fast, &list),
                &fs,
                1e-12,
                &format!("portable, state {k}"),
            );
            let wv =
                assert_close(&reference, &evaluate(state, &fast, &list), &fs, 1e-12, &format!("evaluate, state {k}"));
            eprintln!("state {k}: worst relative difference tabulated vs exact: portable loop {wp:e}, evaluate {wv:e}");
        }
    }

    /// A pair closer than the table's first s (r = 0.2, a huge overlap) takes the exact Coulomb
    /// formula in every loop.
    #[test]
    fn pairs_closer_than_the_table_use_the_exact_formula() {
        let mut state = random_state(400, 27.0, 0.1, 5);
        state.positions[7] = [state.positions[3][0] + 0.12, state.positions[3][1] - 0.16];
        let exact = PairPotential::new(&state.params).with_kernel(Kernel::Exact);
        let fast = PairPotential::new(&state.params);
        let list = NeighborList::new(&state, exact.cutoff(), DEFAULT_SKIN).unwrap();
        let reference = evaluate(&state, &exact, &list);
        let fs = force_scales(&state);
        assert_close(&reference, &evaluate_portable(&state, &fast, &list), &fs, 1e-12, "portable");
        assert_close(&reference, &evaluate(&state, &fast, &list), &fs, 1e-12, "evaluate");
    }

    /// The list loops against the O(N²) reference, both kernels.
    #[test]
    fn list_loops_match_brute_force() {
        let state = random_state(400, 27.0, 0.4, 9);
        let fs = force_scales(&state);
        for kernel in [Kernel::Exact, Kernel::Tabulated] {
            let pot = PairPotential::new(&state.params).with_kernel(kernel);
            let list = NeighborList::new(&state, pot.cutoff(), DEFAULT_SKIN).unwrap();
            let brute = evaluate_brute_force(&state, &pot);
            assert_close(&brute, &evaluate_portable(&state, &pot, &list), &fs, 1e-13, "portable");
            assert_close(&brute, &evaluate(&state, &pot, &list), &fs, 1e-13, "evaluate");
        }
    }
}
