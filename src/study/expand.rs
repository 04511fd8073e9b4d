//! A study's units: the Cartesian product of its lists, each unit one packing and its chain of
//! protocols with every value resolved. A unit's directory name is readable parts (the swept
//! values) plus a short hash of a canonical serialization of its resolved parameters, so the
//! same parameters give the same name on every run and machine, and a changed parameter gives
//! another.

use super::file::{Analysis, ChainSweep, ProtocolSweep, StudyFile};
use crate::control::{Control, Direction, Protocol};
use crate::protocols::ramp::{signed_step, steps_to, NoRamp, MAX_STEPS};
use crate::{Error, Result};
use serde::{Deserialize, Serialize};

/// The parameters of one packing (what `chargran prepare` takes).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PackingParams {
    /// N.
    pub n: usize,
    /// φ.
    pub phi: f64,
    /// The seed of the placement.
    pub seed: u64,
    /// K_n.
    pub kn: f64,
    /// α.
    pub alpha: f64,
    /// R_c.
    pub rc: f64,
    /// L_in.
    pub l_in: f64,
    /// dφ.
    pub dphi: f64,
}

impl PackingParams {
    /// The file name of the packing under `DIR/packings/` (units with equal packings share it).
    pub fn file_name(&self) -> String {
        format!("n{}_seed{}-{}.xyz", self.n, self.seed, short_hash(&canonical(self)))
    }

    /// The options of `prepare` for this packing.
    pub(crate) fn prepare_options(&self) -> crate::protocols::prepare::PrepareOptions {
        crate::protocols::prepare::PrepareOptions {
            n: self.n,
            phi: self.phi,
            seed: self.seed,
            l_in: self.l_in,
            dphi: self.dphi,
            params: crate::state::PotentialParams { kn: self.kn, alpha: self.alpha, rc: self.rc },
            ..Default::default()
        }
    }
}

/// One protocol of a unit's chain, resolved.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProtocolParams {
    /// "field" or "shear".
    pub kind: Protocol,
    /// "x" or "y".
    pub direction: Direction,
    /// Where the ramp ends.
    pub to: f64,
    /// The increment of a step.
    pub step: f64,
    /// The protocol's `repeat` (1: one ramp; R > 1: R cycles, each leg a protocol of the chain).
    pub repeat: u32,
    /// For a leg of a cycle: its cycle (1-based).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cycle: Option<u32>,
    /// Shear: the field component set before the shear (absent: the previous state's).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub field: Option<f64>,
    /// Force tolerance.
    pub tol: f64,
    /// The name of its run directory in the unit (`k-NAME`; absent: the kind).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    /// Where the moduli are measured (absent: the study's `[analysis] moduli_at`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub moduli_at: Option<Vec<f64>>,
    /// The control value at the start of the ramp (from the chain: packings start at γ = 0,
    /// E = 0).
    pub start: f64,
    /// Steps of the ramp: round(|to − start|/step) (`steps_to`).
    pub steps: usize,
}

impl ProtocolParams {
    /// The control values at which the moduli are measured in this protocol.
    pub(crate) fn moduli_at<'a>(&'a self, analysis: &'a Analysis) -> &'a [f64] {
        self.moduli_at.as_deref().unwrap_or(&analysis.moduli_at)
    }

    /// The signed step of the ramp: `step` towards `to` (negative where the ramp goes down:
    /// shear reversal, a field lowered).
    pub(crate) fn signed_step(&self) -> f64 {
        signed_step(self.start, self.to, self.step)
    }

    /// The control the ramp drives.
    pub(crate) fn control(&self) -> Control {
        Control::of(self.kind, self.direction)
    }
}

/// One unit of a study.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Unit {
    /// Its index (0-based; the Slurm array task that runs it).
    pub index: usize,
    /// Its directory name under `DIR/units/`.
    pub name: String,
    /// The hash of its resolved parameters (16 hex digits; the name ends in its first 12).
    pub hash: String,
    /// The chain it runs (`[[chain]] name`; absent for a study of top-level `[[protocol]]`s).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub chain: Option<String>,
    /// The swept parameters and their values here (`packing.kn`, `protocol[2].field`).
    pub swept: Vec<(String, f64)>,
    /// The packing.
    pub packing: PackingParams,
    /// The chain.
    pub protocol: Vec<ProtocolParams>,
}

/// The canonical text of a value (JSON, shortest round-trip floats): what a hash is taken of.
fn canonical<T: Serialize>(value: &T) -> String {
    serde_json::to_string(value).expect("parameters serialize")
}

/// FNV-1a 64 of `text` as 16 hex digits.
fn fnv_hex(text: &str) -> String {
    crate::rundir::fingerprint_bytes(text.as_bytes())
}

fn short_hash(text: &str) -> String {
    fnv_hex(text)[..12].to_string()
}

/// The number of units of `study`, or None where it overflows.
pub(crate) fn unit_count(study: &StudyFile) -> Option<usize> {
    let mut total: usize = 0;
    for chain in &study.chains {
        total = total.checked_add(chain_unit_count(study, chain)?)?;
    }
    Some(total)
}

/// The number of units of one chain of `study`: the product of the packing's and the chain's
/// lists' lengths; where each N has its own count of seeds, the sum of those counts takes the
/// place of the product of the lengths of N and of the seeds.
fn chain_unit_count(study: &StudyFile, chain: &ChainSweep) -> Option<usize> {
    let p = &study.packing;
    let sizes_and_seeds = if p.seed_counts.is_empty() {
        p.n.len().checked_mul(p.seeds.len())?
    } else {
        p.seed_counts.iter().try_fold(0usize, |a, &c| a.checked_add(c))?
    };
    product_of_the_rest(study, chain)?.checked_mul(sizes_and_seeds)
}

/// The full product of one chain's lists: every seed at every N.
fn full_product(study: &StudyFile, chain: &ChainSweep) -> Option<usize> {
    product_of_the_rest(study, chain)?.checked_mul(study.packing.n.len().checked_mul(study.packing.seeds.len())?)
}

/// The product of the lengths of a chain's lists other than N and the seeds.
fn product_of_the_rest(study: &StudyFile, chain: &ChainSweep) -> Option<usize> {
    let p = &study.packing;
    let mut count: usize = 1;
    for len in [p.phi.len(), p.kn.len(), p.alpha.len(), p.rc.len(), p.l_in.len().max(1), p.dphi.len()] {
        count = count.checked_mul(len)?;
    }
    for q in &chain.protocol {
        for len in [q.to.len(), q.step.len(), q.field.len().max(1), q.tol.len()] {
            count = count.checked_mul(len)?;
        }
    }
    Some(count)
}

/// The number of units of `study`, refused where it exceeds `max_units` (or overflows): a
/// product of the lists' lengths, known before any unit is made.
pub(crate) fn check_unit_count(study: &StudyFile) -> Result<usize> {
    unit_count(study).filter(|&c| c <= study.max_units).ok_or_else(|| {
        Error::at_line(
            &study.path,
            study.max_units_line,
            format!(
                "key 'max_units': the study expands into {} units, more than max_units = {} (raise max_units, up to \
                 {}, or shorten the lists)",
                unit_count(study).map(|c| c.to_string()).unwrap_or_else(|| "more than 2⁶⁴".into()),
                study.max_units,
                super::file::MAX_MAX_UNITS
            ),
        )
    })
}

/// A swept axis: its key and its values.
struct Axis {
    key: String,
    values: Vec<f64>,
}

/// A readable part of a directory name for a swept value: a short key and the value.
fn name_part(key: &str, v: f64) -> String {
    // A chain's keys (`chain[2].protocol[1].to`): the chain's name is a part of its own.
    let key = match key.split_once("].protocol[") {
        Some((c, rest)) if c.starts_with("chain[") => format!("protocol[{rest}"),
        _ => key.to_string(),
    };
    let short = key.replace("packing.", "").replace("protocol[", "p").replace("].", "").replace("seeds", "seed");
    let value = if v.fract() == 0.0 && v.abs() < 1e15 { format!("{}", v as i64) } else { brief(v) };
    format!("{short}{value}")
}

/// A swept value in a name or a summary: its decimal as it always was where that is short, with
/// an exponent where it is not (1e-300, not a 300-digit decimal).
pub(crate) fn brief(v: f64) -> String {
    let decimal = format!("{v}");
    if decimal.len() <= 20 {
        decimal
    } else {
        format!("{v:e}")
    }
}

/// The longest unit name: a directory name (at most 255 bytes on common file systems) with
/// room to spare. The readable parts are cut to fit; the hash that ends the name keeps it unique.
pub const MAX_UNIT_NAME: usize = 200;

/// A unit's directory name: its readable parts, cut to fit [`MAX_UNIT_NAME`], then its hash's
/// first 12 hex digits.
fn unit_name(parts: &[String], hash: &str) -> String {
    let mut readable = parts.join("_");
    let mut cut = readable.len().min(MAX_UNIT_NAME - 13);
    while !readable.is_char_boundary(cut) {
        cut -= 1;
    }
    readable.truncate(cut);
    format!("{readable}-{}", &hash[..12])
}

/// Expand `study` into its units, in a fixed order (the packing keys in file order, then each
/// protocol's, the seeds innermost so that a parameter's seeds are neighbours). Each unit's
/// chain is checked: a ramp must move at least one step from its start (up, or down where its
/// `to` lies below the start); a shear of `repeat` R > 1 expands into its 2R legs.
pub fn expand(study: &StudyFile) -> Result<Vec<Unit>> {
    let count = check_unit_count(study)?;
    let mut units = Vec::with_capacity(count);
    for chain in &study.chains {
        expand_chain(study, chain, &mut units)?;
    }
    Ok(units)
}

/// Append the units of `chain` to `units` (indices continue from those before).
fn expand_chain(study: &StudyFile, chain: &ChainSweep, units: &mut Vec<Unit>) -> Result<()> {
    // Checked: the study's count fits; where each N has its count of seeds, the full product is
    // at most the number of N times the largest count, so it fits too.
    let count = full_product(study, chain).expect("checked: the study's count fits");
    let p = &study.packing;
    let axes = chain_axes(study, chain);
    let mut at = vec![0usize; axes.len()];
    let seed_axis = axes.len() - 1;
    for local in 0..count {
        // The mixed-radix digits of `local`, the last axis fastest.
        let mut rest = local;
        for (a, axis) in axes.iter().enumerate().rev() {
            at[a] = rest % axis.values.len();
            rest /= axis.values.len();
        }
        // An N with fewer seeds than the list skips the rest of them.
        if p.seed_counts.get(at[0]).is_some_and(|&c| at[seed_axis] >= c) {
            continue;
        }
        let index = units.len();
        let value = |a: usize| axes[a].values[at[a]];
        let packing = PackingParams {
            n: p.n[at[0]],
            phi: value(1),
            seed: p.seeds[at[seed_axis]],
            kn: value(2),
            alpha: value(3),
            rc: value(4),
            l_in: p.l_in_values(p.n[at[0]])[at[5]],
            dphi: value(6),
        };
        let protocol = chain_protocols(study, chain, &value)?;
        let swept: Vec<(String, f64)> = axes
            .iter()
            .enumerate()
            .filter(|(_, a)| a.values.len() > 1)
            .map(|(i, a)| (a.key.clone(), value(i)))
            .collect();
        // A study of top-level protocols hashes as it always did; a chain's name is part of
        // its units' parameters.
        let hash = match &chain.name {
            None => fnv_hex(&canonical(&(&packing, &protocol, &study.analysis))),
            Some(c) => fnv_hex(&canonical(&(&packing, &protocol, &study.analysis, c))),
        };
        let mut parts: Vec<String> = chain.name.iter().cloned().collect();
        parts.extend(swept.iter().filter(|(k, _)| k != "packing.seeds").map(|(k, v)| name_part(k, *v)));
        parts.push(name_part("seed", packing.seed as f64));
        let name = unit_name(&parts, &hash);
        units.push(Unit { index, name, hash, chain: chain.name.clone(), swept, packing, protocol });
    }
    Ok(())
}

/// The axes of the product that expands `chain`: the packing keys in file order (axes 0 to 6),
/// then each protocol's `to`, `step`, `field` and `tol` (axes 7 + 4i to 10 + 4i), the seeds last
/// (innermost). A key left out holds its place with one NaN.
fn chain_axes(study: &StudyFile, chain: &ChainSweep) -> Vec<Axis> {
    let p = &study.packing;
    let mut axes = vec![
        Axis { key: "packing.n".into(), values: p.n.iter().map(|&n| n as f64).collect() },
        Axis { key: "packing.phi".into(), values: p.phi.clone() },
        Axis { key: "packing.kn".into(), values: p.kn.clone() },
        Axis { key: "packing.alpha".into(), values: p.alpha.clone() },
        Axis { key: "packing.rc".into(), values: p.rc.clone() },
        // No L_in: one value, each N's default (`PackingSweep::l_in_values`); NaN holds its place.
        Axis { key: "packing.l_in".into(), values: if p.l_in.is_empty() { vec![f64::NAN] } else { p.l_in.clone() } },
        Axis { key: "packing.dphi".into(), values: p.dphi.clone() },
    ];
    for q in &chain.protocol {
        let k = |key: &str| format!("{}.{key}", q.key);
        axes.push(Axis { key: k("to"), values: q.to.clone() });
        axes.push(Axis { key: k("step"), values: q.step.clone() });
        // No field: NaN stands for "the previous state's" in the product.
        axes.push(Axis { key: k("field"), values: if q.field.is_empty() { vec![f64::NAN] } else { q.field.clone() } });
        axes.push(Axis { key: k("tol"), values: q.tol.clone() });
    }
    axes.push(Axis { key: "packing.seeds".into(), values: p.seeds.iter().map(|&s| s as f64).collect() });
    axes
}

/// A unit's chain of ramps, its protocols' values taken from the axes of [`chain_axes`] by
/// `value`: each ramp starts at the strain and field the previous ones reached (a set field
/// first), and a shear of `repeat` R > 1 is its 2R legs start → to → start.
fn chain_protocols(study: &StudyFile, chain: &ChainSweep, value: &dyn Fn(usize) -> f64) -> Result<Vec<ProtocolParams>> {
    let mut strain = 0.0;
    let mut field = [0.0, 0.0];
    let mut protocol = Vec::new();
    for (i, q) in chain.protocol.iter().enumerate() {
        let base = 7 + 4 * i;
        let (to, step, set_field, tol) = (value(base), value(base + 1), value(base + 2), value(base + 3));
        let component = q.direction.component();
        let set_field = (!set_field.is_nan()).then_some(set_field);
        if let Some(f) = set_field {
            field[component] = f;
        }
        let shear = q.kind == Protocol::Shear;
        let start = if shear { strain } else { field[component] };
        let steps = ramp_steps(study, q, start, to, step)?;
        if shear {
            strain = to;
        } else {
            field[component] = to;
        }
        let leg = |to: f64, start: f64, cycle: Option<u32>, field: Option<f64>| ProtocolParams {
            kind: q.kind,
            direction: q.direction,
            to,
            step,
            repeat: q.repeat,
            cycle,
            field,
            tol,
            name: q.name.clone(),
            moduli_at: q.moduli_at.clone(),
            start,
            steps: steps as usize,
        };
        if q.repeat == 1 {
            protocol.push(leg(to, start, None, set_field));
        } else {
            // R cycles start → to → start: 2R legs, the field set before the first.
            for c in 1..=q.repeat {
                protocol.push(leg(to, start, Some(c), if c == 1 { set_field } else { None }));
                protocol.push(leg(start, to, Some(c), None));
            }
            strain = start;
        }
    }
    Ok(protocol)
}

/// The number of steps of protocol `q`'s ramp from `start` to `to` by `step` (a float: a count
/// beyond a run's is kept to be refused here). Refused: a ramp without a step (`to` within half
/// a step of the start), and more steps than [`MAX_STEPS`] over all its legs.
fn ramp_steps(study: &StudyFile, q: &ProtocolSweep, start: f64, to: f64, step: f64) -> Result<f64> {
    let shear = q.kind == Protocol::Shear;
    let steps = match steps_to(start, to, step) {
        Ok((_, steps)) => steps as f64,
        Err(NoRamp::NoStep(..)) => {
            let what = if shear { "strain" } else { "field" };
            return Err(Error::at_line(
                &study.path,
                q.to_line,
                format!(
                    "key '{}.to': {to:?} lies within half a step ({:?}, half the step {step:?}) of the {what} at \
                     the protocol's start ({start:?}): the ramp would have no step",
                    q.key,
                    0.5 * step
                ),
            ));
        }
        // More than a run's steps: refused below, as too many steps for the cycles.
        Err(NoRamp::TooMany(n, ..)) => n,
        // The study file's checks keep every value finite and every step positive.
        Err(e) => return Err(Error::at_line(&study.path, q.to_line, format!("key '{}.to': {e}", q.key))),
    };
    if steps * f64::from(2 * q.repeat - u32::from(q.repeat == 1)) > MAX_STEPS as f64 {
        return Err(Error::at_line(
            &study.path,
            q.to_line,
            format!(
                "key '{}.to': {steps:e} steps of {step:?}{}, more than {}",
                q.key,
                if q.repeat > 1 { format!(" per leg of {} cycles", q.repeat) } else { String::new() },
                MAX_STEPS
            ),
        ));
    }
    Ok(steps)
}

/// The resolved study: every default filled in and every unit's parameters
/// (`DIR/study.resolved.toml`; `study unit` and `collect` read it).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ResolvedStudy {
    /// The study file version.
    pub version: i64,
    /// The study's name.
    pub name: String,
    /// The program and its version that resolved it.
    pub program: String,
    /// The program version.
    pub program_version: String,
    /// `max_units`.
    pub max_units: usize,
    /// `[packing]` with its defaults.
    pub packing: super::file::PackingSweep,
    /// The `[[protocol]]`s with their defaults (a study of one unnamed chain).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub protocol: Vec<super::file::ProtocolSweep>,
    /// The `[[chain]]`s with their defaults (a study of named chains).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub chain: Vec<super::file::ChainSweep>,
    /// `[analysis]` with its defaults.
    pub analysis: Analysis,
    /// The units.
    pub unit: Vec<Unit>,
}

impl ResolvedStudy {
    /// Resolve `study`.
    pub(crate) fn of(study: &StudyFile) -> Result<ResolvedStudy> {
        Ok(ResolvedStudy {
            version: super::file::STUDY_VERSION,
            name: study.name.clone(),
            program: env!("CARGO_PKG_NAME").into(),
            program_version: env!("CARGO_PKG_VERSION").into(),
            max_units: study.max_units,
            packing: study.packing.clone(),
            protocol: match study.chains.as_slice() {
                [only] if only.name.is_none() => only.protocol.clone(),
                _ => Vec::new(),
            },
            chain: if study.chains.iter().any(|c| c.name.is_some()) { study.chains.clone() } else { Vec::new() },
            analysis: study.analysis.clone(),
            unit: expand(study)?,
        })
    }

    /// The keys swept by the study (more than one value), seeds excluded.
    pub(crate) fn swept_keys(&self) -> Vec<String> {
        let mut keys: Vec<String> = Vec::new();
        for u in &self.unit {
            for (k, _) in &u.swept {
                if k != "packing.seeds" && !keys.contains(k) {
                    keys.push(k.clone());
                }
            }
        }
        keys
    }
}
