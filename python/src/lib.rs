//! Python bindings of chargran: the native module `chargran._chargran`, which the package
//! `chargran` (python/chargran/__init__.py) re-exports. A configuration is a `State` whose
//! arrays are numpy arrays, with its energies, forces and stress, its Hessian (dense or scipy
//! CSR), its lowest modes on the complement of the translations and its moduli; the protocols
//! (`relax`, `prepare`, the AQS ramps into run directories) and the readers of run-directory
//! files are in `protocols` and `run`; the library's errors become the exceptions of `errors`.
//! Units are the model's (MODEL.md): lengths in small-disk diameters d, energies in q²/d.
//!
//! Every state, however made, passes the checks of the file reader (`io::validate_state`:
//! `State::validate` and the range and coincidence checks): a state built from arrays is
//! checked as it is, its fault named by the array element (`charges[5]`) and raised as
//! `InvalidStateError`.

use chargran::geometry::LeesEdwardsBox;
use chargran::hessian::{born_shear_modulus, non_affine_force, Hessian};
use chargran::io::{read_extxyz, validate_state, write_extxyz};
use chargran::moduli::Moduli;
use chargran::numerical::NumericReport;
use chargran::observables::{polarization, ForceField};
use chargran::response::LinearResponse;
use chargran::spectrum::Solver;
use chargran::state::{Place, PotentialParams, State as CoreState, StateFault};
use errors::{invalid_argument, OrRaise};
use numpy::{PyArray, PyArray1, PyArray2, PyArrayMethods};
use pyo3::exceptions::PyRuntimeError;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::path::PathBuf;
use std::sync::Mutex;
use values::to_python;

mod errors;
mod protocols;
mod run;
mod values;
mod watch;

/// `value` as a C-contiguous float64 numpy array of `D`'s dimensions: `numpy.ascontiguousarray`
/// converts float32, integer and byte-swapped arrays and lists, so that any array of numbers is
/// taken; anything else is an InvalidArgumentError that names the argument (`what`) and the
/// shape wanted.
fn float64_array<'py, D: numpy::ndarray::Dimension>(
    value: &Bound<'py, PyAny>,
    what: &str,
    shape: &str,
) -> PyResult<Bound<'py, PyArray<f64, D>>> {
    let py = value.py();
    let numpy = py.import("numpy")?;
    let kwargs = PyDict::new(py);
    kwargs.set_item("dtype", numpy.getattr("float64")?)?;
    let converted = numpy
        .call_method("ascontiguousarray", (value,), Some(&kwargs))
        .map_err(|e| invalid_argument(py, format!("{what} must be {shape} of numbers (float64): {e}")))?;
    let got: Vec<usize> = converted.getattr("shape")?.extract()?;
    converted
        .downcast_into::<PyArray<f64, D>>()
        .map_err(|_| invalid_argument(py, format!("{what} must be {shape} of numbers (float64), not of shape {got:?}")))
}

/// A state as the bindings take it: checked by the file reader's checks
/// ([`validate_state`]), a fault raised as InvalidStateError naming the argument and element
/// at fault.
fn validated(state: CoreState) -> chargran::Result<CoreState> {
    let Err(StateFault { place, message }) = validate_state(&state) else { return Ok(state) };
    let at = match place {
        Place::Position { particle, axis } => format!("positions[{particle}, {axis}]: "),
        Place::Diameter(i) => format!("diameters[{i}]: "),
        Place::Charge(i) => format!("charges[{i}]: "),
        Place::Pair(i, j) => return Err(chargran::Error::InvalidState(format!("positions[{i}] and [{j}] {message}"))),
        Place::BoxLength => "box_length: ".into(),
        Place::Strain => "strain_xy: ".into(),
        Place::Field => "field: ".into(),
        _ => String::new(),
    };
    Err(chargran::Error::InvalidState(at + &message))
}

/// A configuration: N disks in a Lees–Edwards box, with the field and the potential's parameters.
#[pyclass(module = "chargran", name = "State", frozen)]
pub(crate) struct State {
    pub(crate) inner: CoreState,
    /// The force field (potential tables and neighbour list) of this state, built on first use
    /// and kept: building it costs ~20 evaluations at N = 1000. A State is immutable, so it
    /// stays valid.
    force_field: Mutex<Option<ForceField>>,
    /// The solver its Hessian is factorized with (the default route), kept beside the force
    /// field: on the sparse route its cache holds the symbolic analysis of that field's list.
    solver: Solver,
}

impl State {
    pub(crate) fn of(inner: CoreState) -> Self {
        State { inner, force_field: Mutex::new(None), solver: Solver::default() }
    }

    /// Run `f` on this state's force field (built on first use), without the GIL.
    fn with_force_field<T: Send>(
        &self,
        py: Python<'_>,
        f: impl FnOnce(&CoreState, &mut ForceField) -> chargran::Result<T> + Send,
    ) -> PyResult<T> {
        py.allow_threads(|| self.on_force_field(f))?.or_raise(py)
    }

    /// [`Self::with_force_field`] on `threads` worker threads (`watch::on_threads`).
    fn with_force_field_on<T: Send>(
        &self,
        py: Python<'_>,
        threads: Option<usize>,
        f: impl FnOnce(&CoreState, &mut ForceField) -> chargran::Result<T> + Send,
    ) -> PyResult<T> {
        watch::on_threads(py, threads, || self.on_force_field(f))??.or_raise(py)
    }

    /// `f` on this state's force field, built here on first use.
    fn on_force_field<T: Send>(
        &self,
        f: impl FnOnce(&CoreState, &mut ForceField) -> chargran::Result<T> + Send,
    ) -> PyResult<chargran::Result<T>> {
        // The library's error is raised once the GIL is back (its exception classes need it).
        (|| -> PyResult<chargran::Result<T>> {
            let mut guard =
                self.force_field.lock().map_err(|_| PyRuntimeError::new_err("force field lock poisoned"))?;
            if guard.is_none() {
                match ForceField::new(&self.inner) {
                    Ok(ff) => *guard = Some(ff),
                    Err(e) => return Ok(Err(e)),
                }
            }
            Ok(f(&self.inner, guard.as_mut().expect("just built")))
        })()
    }
}

#[pymethods]
impl State {
    /// State(positions, diameters, charges, box_length, strain_xy=0.0, field=(0.0, 0.0),
    /// kn=20000.0, alpha=0.1, rc=12.5): positions N × 2 [d] (tracked), diameters [d] (1.0 or
    /// 1.4), charges (±1), box side L [d], shear strain γ, field (E^x, E^y) [q/d²], Hertz
    /// stiffness K_n [q²/d⁴], damping α [1/d], cutoff R_c [d]. The arrays may be any arrays of
    /// numbers (float32, integers, byte-swapped, lists: converted to float64). Checked as the
    /// file reader checks a file: a fault raises InvalidStateError naming the element at fault
    /// (`charges[5]`), an array of another shape InvalidArgumentError.
    #[new]
    #[pyo3(signature = (positions, diameters, charges, box_length, strain_xy=0.0, field=(0.0, 0.0), kn=None, alpha=None, rc=None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        positions: &Bound<'_, PyAny>,
        diameters: &Bound<'_, PyAny>,
        charges: &Bound<'_, PyAny>,
        box_length: f64,
        strain_xy: f64,
        field: (f64, f64),
        kn: Option<f64>,
        alpha: Option<f64>,
        rc: Option<f64>,
    ) -> PyResult<Self> {
        let positions = float64_array::<numpy::Ix2>(positions, "positions", "an N × 2 array")?.readonly();
        let diameters = float64_array::<numpy::Ix1>(diameters, "diameters", "a 1-D array")?.readonly();
        let charges = float64_array::<numpy::Ix1>(charges, "charges", "a 1-D array")?.readonly();
        let p = positions.as_array();
        if p.ncols() != 2 {
            return Err(invalid_argument(py, format!("positions must be N × 2, not N × {}", p.ncols())));
        }
        let (d, q) = (diameters.as_array(), charges.as_array());
        let defaults = PotentialParams::default();
        let params = PotentialParams {
            kn: kn.unwrap_or(defaults.kn),
            alpha: alpha.unwrap_or(defaults.alpha),
            rc: rc.unwrap_or(defaults.rc),
        };
        let inner = validated(CoreState {
            positions: p.rows().into_iter().map(|r| [r[0], r[1]]).collect(),
            diameters: d.to_vec(),
            charges: q.to_vec(),
            cell: LeesEdwardsBox::new(box_length, strain_xy),
            field: [field.0, field.1],
            params,
        })
        .or_raise(py)?;
        Ok(State::of(inner))
    }

    /// with_positions(positions) -> State: this state with the positions N × 2 [d] (tracked)
    /// and everything else unchanged, checked as `State(...)` checks its arguments. It starts from a copy of this state's force field (potential tables and
    /// neighbour list), which its first evaluation updates instead of building anew: what a
    /// sequence of small moves (an optimizer's steps, the ASE calculator) needs. The neighbour
    /// list's pairs then come in another order than a fresh State's, so energies and forces can
    /// differ from those of `State(...)` at the same positions in the last bits.
    fn with_positions(&self, py: Python<'_>, positions: &Bound<'_, PyAny>) -> PyResult<State> {
        let positions = float64_array::<numpy::Ix2>(positions, "positions", "an N × 2 array")?.readonly();
        let p = positions.as_array();
        if p.ncols() != 2 || p.nrows() != self.inner.n() {
            return Err(invalid_argument(
                py,
                format!("positions must be N × 2 = {} × 2, not {} × {}", self.inner.n(), p.nrows(), p.ncols()),
            ));
        }
        let mut draft = self.inner.clone();
        draft.positions = p.rows().into_iter().map(|r| [r[0], r[1]]).collect();
        let inner = validated(draft).or_raise(py)?;
        let force_field = self.with_force_field(py, |_, ff| Ok(ff.clone()))?;
        Ok(State { inner, force_field: Mutex::new(Some(force_field)), solver: self.solver.clone() })
    }

    /// write(path): write the state as extended XYZ (atomically; read back bit for bit by
    /// `chargran.read`); `path` a str or os.PathLike.
    fn write(&self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        write_extxyz(&path, &self.inner).or_raise(py)
    }

    /// Number of particles N.
    #[getter]
    fn n(&self) -> usize {
        self.inner.n()
    }

    /// Positions N × 2 [d], tracked (not wrapped into the box).
    #[getter]
    fn positions<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        let flat: Vec<f64> = self.inner.positions.iter().flat_map(|p| [p[0], p[1]]).collect();
        PyArray1::from_vec(py, flat).reshape([self.inner.n(), 2]).expect("N × 2")
    }

    /// Diameters [d].
    #[getter]
    fn diameters<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_slice(py, &self.inner.diameters)
    }

    /// Charges (±1) [q].
    #[getter]
    fn charges<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_slice(py, &self.inner.charges)
    }

    /// Box side L [d].
    #[getter]
    fn box_length(&self) -> f64 {
        self.inner.cell.length
    }

    /// Lees–Edwards shear strain γ.
    #[getter]
    fn strain_xy(&self) -> f64 {
        self.inner.cell.strain_xy
    }

    /// Field (E^x, E^y) [q/d²].
    #[getter]
    fn field(&self) -> (f64, f64) {
        (self.inner.field[0], self.inner.field[1])
    }

    /// Hertz stiffness K_n [q²/d⁴] (Φ_elas = (2/5) K_n √R_eff δ^{5/2}, MODEL.md).
    #[getter]
    fn kn(&self) -> f64 {
        self.inner.params.kn
    }

    /// Coulomb damping α [1/d].
    #[getter]
    fn alpha(&self) -> f64 {
        self.inner.params.alpha
    }

    /// Coulomb cutoff R_c [d].
    #[getter]
    fn rc(&self) -> f64 {
        self.inner.params.rc
    }

    /// Energies [q²/d] (`energy_elastic`, `energy_electrostatic`, `energy_field`, `energy`),
    /// `forces` N × 2 [q²/d²], `stress` (σ^xx, σ^xy, σ^yy) [q²/d³], tension positive,
    /// `pressure` [q²/d³] and `polarization` (P^x, P^y) = (1/L²) Σ q_i r_i [q/d], as
    /// `chargran inspect` reports them.
    fn evaluate<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let state = &self.inner;
        let ev = self.with_force_field(py, |s, ff| ff.evaluate(s))?;
        let d = PyDict::new(py);
        d.set_item("energy_elastic", ev.energy_elastic)?;
        d.set_item("energy_electrostatic", ev.energy_electrostatic)?;
        d.set_item("energy_field", ev.energy_field)?;
        d.set_item("energy", ev.energy_total())?;
        let forces = PyArray1::from_vec(py, ev.flat_forces()).reshape([state.n(), 2])?;
        d.set_item("forces", forces)?;
        let s = ev.stress();
        d.set_item("stress", (s[0], s[1], s[2]))?;
        d.set_item("pressure", ev.pressure())?;
        let p = polarization(state);
        d.set_item("polarization", (p[0], p[1]))?;
        Ok(d)
    }

    /// The Hessian ∂²U/∂r∂r (2N × 2N, index 2i + α) [q²/d³]: a `scipy.sparse.csr_matrix` with
    /// `sparse=True` (scipy needed), else a dense ndarray; `threads` the worker threads
    /// (default: `set_num_threads`'s, else one per core).
    #[pyo3(signature = (sparse = true, threads = None))]
    fn hessian<'py>(&self, py: Python<'py>, sparse: bool, threads: Option<usize>) -> PyResult<PyObject> {
        let h = self.with_force_field_on(py, threads, |s, ff| -> chargran::Result<Hessian> {
            ff.list.update(s)?;
            Ok(Hessian::assemble(s, &ff.potential, &ff.list))
        })?;
        let dim = h.dim();
        if sparse {
            let (indptr, indices, data) = h.to_csr();
            let scipy = py.import("scipy.sparse").map_err(|e| {
                PyRuntimeError::new_err(format!(
                    "hessian(sparse=True) needs scipy ({e}); use sparse=False for a dense array"
                ))
            })?;
            let args =
                ((PyArray1::from_vec(py, data), PyArray1::from_vec(py, indices), PyArray1::from_vec(py, indptr)),);
            let kwargs = PyDict::new(py);
            kwargs.set_item("shape", (dim, dim))?;
            Ok(scipy.getattr("csr_matrix")?.call(args, Some(&kwargs))?.unbind())
        } else {
            let m = h.to_dense();
            let flat: Vec<f64> = (0..dim).flat_map(|r| (0..dim).map(move |c| (r, c))).map(|(r, c)| m[(r, c)]).collect();
            Ok(PyArray1::from_vec(py, flat).reshape([dim, dim])?.into_any().unbind())
        }
    }

    /// The `k` lowest eigenvalues [q²/d³] (ascending) and unit eigenvectors (k × 2N, index
    /// 2i + α) of the Hessian on the complement of the two translations (shift-invert Lanczos
    /// on the factorized Hessian, or its dense eigendecomposition where k is a large share of
    /// 2N, as `chargran inspect --modes` takes them). Raises InvalidStateError where the state
    /// is not mechanically stable. `threads`: the worker threads (default: `set_num_threads`'s,
    /// else one per core).
    #[pyo3(signature = (k = 1, threads = None))]
    fn lowest_modes<'py>(
        &self,
        py: Python<'py>,
        k: usize,
        threads: Option<usize>,
    ) -> PyResult<(Bound<'py, PyArray1<f64>>, Bound<'py, PyArray2<f64>>)> {
        let state = &self.inner;
        if k == 0 || k > 2 * state.n() - 2 {
            return Err(invalid_argument(py, format!("k = {k}: between 1 and 2N − 2 = {}", 2 * state.n() - 2)));
        }
        let solver = &self.solver;
        let modes = self.with_force_field_on(py, threads, |s, ff| {
            let lr = LinearResponse::new(s, ff, solver)?;
            lr.lowest_modes(k)
        })?;
        let dim = 2 * state.n();
        let flat: Vec<f64> = modes.vectors.iter().flatten().copied().collect();
        Ok((PyArray1::from_vec(py, modes.values), PyArray1::from_vec(py, flat).reshape([k, dim])?))
    }

    /// The moduli of this state from the Hessian formulas (paper Eqs. 8–14), as
    /// `chargran inspect --moduli --json` reports them under "moduli" (same keys, same numbers):
    /// `chi` {xx, xy, yy} [d], `piezo` {affine, nonaffine, total} [q/d], `dPy_dgamma` [q/d],
    /// `electrostriction` [q/d], `shear_modulus`, `born_shear` [q²/d³], … With `numeric=True`
    /// the key "numeric" holds what `inspect --numeric` adds: the same moduli by relaxed central
    /// differences with their Richardson errors, their relative differences from the formulas
    /// and the Maxwell relation both ways (seconds at N = 1000). A state off mechanical
    /// equilibrium (max|F| > 10⁻⁶) gives a `RuntimeWarning`, as `inspect` warns; an unstable one
    /// (λ_min ≤ 0) raises InvalidStateError. `threads`: the worker threads (default:
    /// `set_num_threads`'s, else one per core).
    #[pyo3(signature = (numeric = false, threads = None))]
    fn moduli<'py>(&self, py: Python<'py>, numeric: bool, threads: Option<usize>) -> PyResult<Bound<'py, PyDict>> {
        let state = &self.inner;
        // As `inspect` does: a force field of its own, the evaluation, the linear response.
        let (moduli, numeric, fmax) =
            watch::on_threads(py, threads, || -> chargran::Result<(Moduli, Option<NumericReport>, f64)> {
                let mut ff = ForceField::new(state)?;
                let solver = Solver::default();
                let fmax = ff.evaluate(state)?.max_force();
                let lr = LinearResponse::new(state, &mut ff, &solver).map_err(|e| {
                    chargran::Error::InvalidState(format!(
                    "the Hessian is not positive definite on the translation complement: an unstable state (λ_min ≤ \
                     0); moduli are undefined ({e})"
                ))
                })?;
                let modes = lr.factor().lowest_modes(1, None, solver.eigen_tolerance)?;
                let m = lr.moduli(state, modes.values[0]);
                let numeric = if numeric { Some(NumericReport::new(state, &mut ff, &solver, &lr, &m)?) } else { None };
                Ok((m, numeric, fmax))
            })?
            .or_raise(py)?;
        if fmax > 1e-6 {
            let msg = format!(
                "max|F| = {fmax:.3e} > 1e-6: the state is not at mechanical equilibrium; moduli are not meaningful (relax \
                 it first)"
            );
            PyErr::warn(py, &py.get_type::<pyo3::exceptions::PyRuntimeWarning>(), &std::ffi::CString::new(msg)?, 1)?;
        }
        let m = to_python(py, &moduli)?.into_bound(py).downcast_into::<PyDict>()?;
        if let Some(n) = numeric {
            m.set_item("numeric", to_python(py, &n)?)?;
        }
        Ok(m)
    }

    /// The non-affine force Ξ (N × 2, Ξ_i^α at [i, α]) [q²/d²]: Ξ_i^α = ∂/∂γ (∂U_pair/∂r_i^α)
    /// under the affine shear at fixed reduced coordinates (MODEL.md, "Non-affine force and
    /// moduli"), the derivative of minus the forces; the field term, linear in the positions,
    /// adds nothing. Defined at any state, stable or not.
    fn non_affine_forces<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let xi = self.with_force_field(py, |s, ff| {
            ff.list.update(s)?;
            Ok(non_affine_force(s, &ff.potential, &ff.list))
        })?;
        Ok(PyArray1::from_vec(py, xi).reshape([self.inner.n(), 2])?)
    }

    /// The Born (affine) shear modulus μ_Born = (1/L²) ∂²U_pair/∂γ² at fixed reduced
    /// coordinates [q²/d³] (MODEL.md, "Non-affine force and moduli"): `moduli()["born_shear"]`,
    /// without the factorization, so defined at any state.
    fn born_shear_modulus(&self, py: Python<'_>) -> PyResult<f64> {
        self.with_force_field(py, |s, ff| {
            ff.list.update(s)?;
            Ok(born_shear_modulus(s, &ff.potential, &ff.list))
        })
    }

    fn __repr__(&self) -> String {
        format!(
            "State(n={}, box_length={:?}, strain_xy={:?}, field={:?}, kn={:?}, alpha={:?}, rc={:?})",
            self.inner.n(),
            self.inner.cell.length,
            self.inner.cell.strain_xy,
            self.inner.field,
            self.inner.params.kn,
            self.inner.params.alpha,
            self.inner.params.rc
        )
    }
}

/// read(path): read an extended XYZ configuration (MODEL.md, "Configuration files") as a
/// State (`path` a str or os.PathLike); a bad file raises InputError (a ValueError) naming its
/// line, a missing one IoError (an OSError).
#[pyfunction]
fn read(py: Python<'_>, path: PathBuf) -> PyResult<State> {
    read_extxyz(&path).map(State::of).or_raise(py)
}

/// chargran: plasticity of charged amorphous granular solids.
#[pymodule]
#[pyo3(name = "_chargran")]
fn chargran_module(m: &Bound<'_, PyModule>) -> PyResult<()> {
    errors::register(m)?;
    m.add_class::<State>()?;
    m.add_function(wrap_pyfunction!(read, m)?)?;
    protocols::register(m)?;
    run::register(m)?;
    m.add_function(wrap_pyfunction!(watch::set_num_threads, m)?)?;
    m.add_function(wrap_pyfunction!(watch::get_num_threads, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
