//! The sparse route to H⁺ (MODEL.md, "Hessian", "The translation zero modes on the sparse
//! route"): the choice between the dense and the sparse linear algebra, the block pattern of the
//! Hessian over the neighbour list, the scalar lower-triangular (CSC) structure of the
//! restricted operator, and its symbolic Cholesky analysis (AMD ordering, supernodal), cached
//! and keyed on the pattern.
//!
//! The pattern is that of the Verlet list, not of the pairs inside the cutoff: pairs cross the
//! cutoff at almost every AQS step (at N = 1000 some tens per Δγ = 1e-4), but the list changes
//! only when it is rebuilt, so listed pairs outside the cutoff are kept as explicit zeros and
//! one symbolic analysis serves every factorization between two rebuilds.
//!
//! The numeric factorization and the solves are in `spectrum`, which fills the values.

use crate::neighbor::NeighborList;
use crate::{Error, Result};
use faer::sparse::linalg::amd;
use faer::sparse::linalg::cholesky::{
    factorize_symbolic_cholesky, CholeskySymbolicParams, SymbolicCholesky, SymmetricOrdering,
};
use faer::sparse::SymbolicSparseColMatRef;
use serde::{Deserialize, Serialize};
use std::sync::{Arc, Mutex};

/// Which linear algebra factorizes the restricted Hessian.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LinearAlgebra {
    /// Dense below `AUTO_CROSSOVER_N` particles, preconditioned (no factor of H) from there on.
    #[default]
    Auto,
    /// The dense Cholesky of H' = H + c T Tᵀ (the reference; O(N³) per factorization).
    Dense,
    /// The sparse Cholesky of the pinned (μ = 0) or shifted (μ > 0) operator.
    Sparse,
    /// No factor of H: conjugate gradients and Davidson's method preconditioned by the sparse
    /// Cholesky of H's contact network (`spectrum::precondition`).
    Preconditioned,
}

/// The smallest N at which `auto` leaves the dense route, for the preconditioned one.
///
/// The preconditioned route against the sparse one, `farm-bench -n 2` on `chargran shear IN
/// --steps 10 --no-event-analysis --linear-algebra R` (whole runs, 2 cores): 6.4 s against 36.8 s
/// and 84 MB against 446 MB at N = 2000 (`prepare --n 2000 --seed 1`), 17.1 s against 124.6 s
/// and 449 MB against 1030 MB at N = 4000 (`prepare --n 4000 --seed 1`); at N = 10⁴ a regular
/// step takes ~1 s against 6.5 s, and an event's analysis ~60 s against 499 s (docs/large-systems.md).
/// It is faster at N = 1000 too (0.072 s a step against the dense route's 0.132 s), but there
/// the dense route's bits are the paper's reproduction's, and `auto` keeps them.
///
/// The crossover between the dense and the sparse route, kept here for `--linear-algebra
/// sparse`:
/// Measured on a shared 2-core machine (loaded by other jobs) as the whole-process wall time
/// of `chargran inspect CONFIG --modes 1` (read, forces, assembly, factorization, λ_min by
/// Lanczos) with `--linear-algebra sparse` against `dense`, run alternately, median of 3–5
/// pairs: the sparse/dense ratio was 1.30 at N = 1000 (the paper's packing; 0.26 s against
/// 0.21 s), 0.96 at N = 2000 (a packing from `prepare --n 2000`; 1.01 s against 1.07 s) and
/// 0.62 at N = 4000 (the N = 1000 packing tiled 2 × 2; 3.0 s against 5.0 s). The ratio crosses
/// 1 near N ≈ 1800; at N = 2000 the routes are even within the noise and the sparse one
/// needs less memory beyond, hence 2000. With ~380 neighbours per particle the Hessian is
/// 38 % full at N = 1000 and AMD leaves its factor larger than the dense one (3.5 M stored
/// entries of L against 2.0 M), so dense wins there.
pub(crate) const AUTO_CROSSOVER_N: usize = 2000;

impl LinearAlgebra {
    /// All choices, with their command-line names.
    pub(crate) const ALL: [LinearAlgebra; 4] =
        [LinearAlgebra::Auto, LinearAlgebra::Dense, LinearAlgebra::Sparse, LinearAlgebra::Preconditioned];

    /// The command-line and run.toml name.
    pub(crate) fn name(self) -> &'static str {
        match self {
            LinearAlgebra::Auto => "auto",
            LinearAlgebra::Dense => "dense",
            LinearAlgebra::Sparse => "sparse",
            LinearAlgebra::Preconditioned => "preconditioned",
        }
    }

    /// The route `auto` takes at N particles (the others are themselves). A run records this,
    /// so that it resumes on the same route whatever the crossover of the version that resumes
    /// it.
    pub(crate) fn resolved(self, n: usize) -> LinearAlgebra {
        match self {
            LinearAlgebra::Auto if n >= AUTO_CROSSOVER_N => LinearAlgebra::Preconditioned,
            LinearAlgebra::Auto => LinearAlgebra::Dense,
            other => other,
        }
    }
}

impl std::str::FromStr for LinearAlgebra {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        Self::ALL
            .into_iter()
            .find(|c| c.name() == s)
            .ok_or_else(|| format!("'{s}' is not one of auto, dense, sparse, preconditioned"))
    }
}

impl std::fmt::Display for LinearAlgebra {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// The block pattern of the Hessian: row q lists the particles p > q whose 2 × 2 block H_pq
/// may be nonzero, ascending (the layout of a half Verlet list).
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct BlockPattern {
    /// Number of particles.
    pub n: usize,
    /// Row starts into `cols` (length n + 1).
    pub row_start: Vec<usize>,
    /// The particles p > q of each row q.
    pub cols: Vec<u32>,
}

impl BlockPattern {
    /// The pattern of a neighbour list: every listed pair, inside the cutoff or not.
    pub(crate) fn of_list(list: &NeighborList) -> Self {
        Self { n: list.row_start.len() - 1, row_start: list.row_start.clone(), cols: list.neighbors.clone() }
    }

    /// The pattern of a set of pairs (either order, duplicates allowed).
    pub(crate) fn of_pairs(n: usize, pairs: impl Iterator<Item = (u32, u32)>) -> Self {
        let mut p: Vec<(u32, u32)> = pairs.map(|(i, j)| (i.min(j), i.max(j))).filter(|(i, j)| i != j).collect();
        p.sort_unstable();
        p.dedup();
        let mut row_start = vec![0usize; n + 1];
        for &(i, _) in &p {
            row_start[i as usize + 1] += 1;
        }
        for q in 0..n {
            row_start[q + 1] += row_start[q];
        }
        Self { n, row_start, cols: p.into_iter().map(|(_, j)| j).collect() }
    }

    /// Is this the pattern of `list`?
    pub(crate) fn is_of_list(&self, list: &NeighborList) -> bool {
        self.row_start == list.row_start && self.cols == list.neighbors
    }

    /// The particles p > q of row q.
    #[inline]
    pub(crate) fn row(&self, q: usize) -> &[u32] {
        &self.cols[self.row_start[q]..self.row_start[q + 1]]
    }
}

/// The fill-reducing ordering of the symbolic analysis.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ordering {
    /// Approximate minimum degree on the graph of the particles (N vertices, one per 2 × 2
    /// block), each particle's x and y kept together: a quarter of the scalar graph's edges.
    BlockAmd,
    /// Approximate minimum degree on the scalar (2N) graph.
    ScalarAmd,
}

/// AMD parameters without "dense" rows. AMD's default sets aside rows of degree above
/// 10 √n as dense and orders them last; with ~380 neighbours per particle every row of the
/// N = 1000 Hessian (scalar degree ~ 900 > 10 √2000) would qualify. Measured, the rule made no
/// difference to the factor at N = 4000 (27.7 M stored entries of L either way); it is off so
/// that the ordering never depends on it.
fn no_dense_rows() -> amd::Control {
    amd::Control { dense: -1.0, ..Default::default() }
}

/// AMD on the particles' graph (the kept particles), expanded to the scalar index 2i + α:
/// (forward, inverse) permutations of dimension 2 · kept.
fn block_amd(
    pattern: &BlockPattern,
    kept: usize,
) -> std::result::Result<(Vec<usize>, Vec<usize>), faer::sparse::FaerError> {
    use faer::dyn_stack::{MemBuffer, MemStack};
    let mut col_ptr = Vec::with_capacity(kept + 1);
    let mut row_idx = Vec::new();
    col_ptr.push(0);
    for q in 0..kept {
        row_idx.push(q);
        row_idx.extend(pattern.row(q).iter().map(|&p| p as usize).filter(|&p| p < kept));
        col_ptr.push(row_idx.len());
    }
    let graph = SymbolicSparseColMatRef::new_checked(kept, kept, &col_ptr, None, &row_idx);
    let (mut fwd, mut inv) = (vec![0usize; kept], vec![0usize; kept]);
    let mut buf = MemBuffer::try_new(amd::order_scratch::<usize>(kept, row_idx.len()))?;
    amd::order(&mut fwd, &mut inv, graph, no_dense_rows(), MemStack::new(&mut buf))?;
    let _ = inv;
    Ok(expand_to_scalar(&fwd))
}

/// A particle ordering (`order[k]` = the particle eliminated k-th) as the scalar permutation
/// (forward, inverse) of index 2i + α.
fn expand_to_scalar(order: &[usize]) -> (Vec<usize>, Vec<usize>) {
    let mut fwd = vec![0usize; 2 * order.len()];
    let mut inv = vec![0usize; 2 * order.len()];
    for (k, &p) in order.iter().enumerate() {
        for b in 0..2 {
            fwd[2 * k + b] = 2 * p + b;
            inv[2 * p + b] = 2 * k + b;
        }
    }
    (fwd, inv)
}

/// The scalar structure of the lower triangle of the restricted operator and its symbolic
/// Cholesky analysis.
///
/// Pinned (the μ = 0 operator): the last particle's two rows and columns are dropped, the
/// dimension is 2N − 2. Unpinned (μ > 0): all 2N. Column 2q + β holds, in this order, the
/// diagonal block's entries on and below the diagonal (rows 2q, 2q + 1 for β = 0; 2q + 1 for
/// β = 1), then rows 2p, 2p + 1 of every p in row q of the pattern (skipping a pinned p).
pub(crate) struct SparseAnalysis {
    /// The block pattern (the cache key, with `pinned`).
    pub pattern: BlockPattern,
    /// Whether the last particle is pinned.
    pub pinned: bool,
    /// Dimension of the factorized operator.
    pub dim: usize,
    /// Column starts of the lower triangle (length dim + 1).
    pub col_ptr: Vec<usize>,
    /// Row indices, ascending within a column.
    pub row_idx: Vec<usize>,
    /// AMD ordering, elimination tree, supernodes.
    pub symbolic: SymbolicCholesky<usize>,
}

impl std::fmt::Debug for SparseAnalysis {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "SparseAnalysis {{ dim: {}, pinned: {}, nnz: {} }}", self.dim, self.pinned, self.row_idx.len())
    }
}

impl SparseAnalysis {
    /// Lay out the structure of `pattern` and analyse it (AMD on the particles' graph).
    pub(crate) fn new(pattern: BlockPattern, pinned: bool) -> Result<Self> {
        Self::with_ordering(pattern, pinned, Ordering::BlockAmd)
    }

    /// Lay out the structure of `pattern` and analyse it with the given fill-reducing ordering.
    pub(crate) fn with_ordering(pattern: BlockPattern, pinned: bool, ordering: Ordering) -> Result<Self> {
        let n = pattern.n;
        if n < 2 {
            return Err(Error::InvalidArgument(format!("the sparse route needs at least 2 particles (N = {n})")));
        }
        // The particles kept: all, or all but the last.
        let kept = if pinned { n - 1 } else { n };
        let dim = 2 * kept;
        let mut col_ptr = Vec::with_capacity(dim + 1);
        let mut row_idx = Vec::new();
        col_ptr.push(0);
        for q in 0..kept {
            for beta in 0..2 {
                if beta == 0 {
                    row_idx.push(2 * q);
                }
                row_idx.push(2 * q + 1);
                for &p in pattern.row(q) {
                    let p = p as usize;
                    if p < kept {
                        row_idx.push(2 * p);
                        row_idx.push(2 * p + 1);
                    }
                }
                col_ptr.push(row_idx.len());
            }
        }
        let fail =
            |e: faer::sparse::FaerError| Error::Numerical(format!("sparse Cholesky: symbolic analysis failed ({e:?})"));
        let symbolic = {
            let structure = SymbolicSparseColMatRef::new_checked(dim, dim, &col_ptr, None, &row_idx);
            match ordering {
                Ordering::BlockAmd => {
                    let (fwd, inv) = block_amd(&pattern, kept).map_err(fail)?;
                    let perm = faer::perm::PermRef::new_checked(&fwd, &inv, dim);
                    factorize_symbolic_cholesky(
                        structure,
                        faer::Side::Lower,
                        SymmetricOrdering::Custom(perm),
                        Default::default(),
                    )
                }
                Ordering::ScalarAmd => {
                    let params = CholeskySymbolicParams { amd_params: no_dense_rows(), ..Default::default() };
                    factorize_symbolic_cholesky(structure, faer::Side::Lower, SymmetricOrdering::Amd, params)
                }
            }
            .map_err(fail)?
        };
        Ok(Self { pattern, pinned, dim, col_ptr, row_idx, symbolic })
    }

    /// Stored entries of the lower triangle of the operator.
    pub(crate) fn nnz_lower(&self) -> usize {
        self.row_idx.len()
    }

    /// Stored entries of the Cholesky factor L (supernodes store their diagonal blocks whole).
    pub(crate) fn nnz_factor(&self) -> usize {
        self.symbolic.len_val()
    }
}

/// Symbolic analyses kept for reuse, keyed on (pattern, pinned): a factorization whose pattern
/// matches a kept analysis skips the ordering and the symbolic factorization. Kept by the
/// solver (`spectrum::Solver`) and shared by its clones, whichever force field's list it
/// factorizes over; a few slots, so that the pinned and the shifted operators of the current
/// pattern, and the pattern of a copy of the force field (an event analysis's), stay in it
/// together.
#[derive(Clone, Default)]
pub struct SymbolicCache {
    slots: Arc<Mutex<CacheSlots>>,
}

#[derive(Default)]
struct CacheSlots {
    /// Most recently used last.
    kept: Vec<Arc<SparseAnalysis>>,
    /// Analyses computed (misses).
    analyses: usize,
}

/// How many analyses a cache keeps.
const CACHE_SLOTS: usize = 4;

impl std::fmt::Debug for SymbolicCache {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let s = self.slots.lock().expect("symbolic cache");
        write!(f, "SymbolicCache {{ kept: {}, analyses: {} }}", s.kept.len(), s.analyses)
    }
}

impl SymbolicCache {
    /// The analysis of `list`'s pattern, reused when kept.
    pub(crate) fn for_list(&self, list: &NeighborList, pinned: bool) -> Result<Arc<SparseAnalysis>> {
        {
            let mut s = self.slots.lock().expect("symbolic cache");
            if let Some(k) = s.kept.iter().position(|a| a.pinned == pinned && a.pattern.is_of_list(list)) {
                let a = s.kept.remove(k);
                s.kept.push(a.clone());
                return Ok(a);
            }
        }
        // Analysed outside the lock: a clone of the solver on another thread waits for nothing.
        let a = Arc::new(SparseAnalysis::new(BlockPattern::of_list(list), pinned)?);
        let mut s = self.slots.lock().expect("symbolic cache");
        s.analyses += 1;
        if s.kept.len() >= CACHE_SLOTS {
            s.kept.remove(0);
        }
        s.kept.push(a.clone());
        Ok(a)
    }

    /// How many analyses this cache has computed (each miss is one).
    pub fn analyses(&self) -> usize {
        self.slots.lock().expect("symbolic cache").analyses
    }
}
