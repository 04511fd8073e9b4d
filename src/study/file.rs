//! The study file (docs/studies.md, "Studies"): a versioned TOML file that describes the packings, the
//! chain of protocols and the analysis of a study. Any scalar of `[packing]` and any numeric
//! key of a `[[protocol]]` may be a list; the study is the Cartesian product of the lists.
//! Instead of one chain of top-level `[[protocol]]`s a study may hold several named
//! `[[chain]]`s, each with its `[[chain.protocol]]`s (the paper's runs are three chains).
//!
//! Reading is strict: an unknown key, a wrong type, a value out of range, an empty list or a
//! sweep of more than `max_units` units is refused, and the error names the file, the line and
//! the key (`packing.kn`, `protocol[2].to`, `chain[1].protocol[2].step`).

use crate::control::{Direction, Protocol};
use crate::protocols::prepare::PrepareOptions;
use crate::state::{PotentialParams, State};
use crate::{Error, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use toml::{Spanned, Value};

/// The version of the study file format this program reads.
pub(crate) const STUDY_VERSION: i64 = 1;
/// Default of `max_units`: the most units a study may expand into.
pub(crate) const DEFAULT_MAX_UNITS: usize = 10_000;
/// The largest `max_units` accepted: what a study directory holds within a few GB. Every unit
/// is a table of `study.resolved.toml` (about 370 bytes), which `study run`, `slurm`, `unit`,
/// `status` and `collect` read whole; at 10⁵ units writing it takes about 1.8 GB and reading it
/// 1.6 GB (docs/studies.md, "The study file").
pub(crate) const MAX_MAX_UNITS: usize = 100_000;
/// The most shear cycles (`repeat`) a protocol may ask for.
pub(crate) const MAX_CYCLES: u32 = 10_000;
/// The largest N a study may prepare: `prepare`'s.
pub(crate) use crate::protocols::prepare::MAX_PARTICLES;

/// `[packing]` as written: every key a value or a list of values.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPacking {
    n: Option<Spanned<Value>>,
    phi: Option<Spanned<Value>>,
    seeds: Option<Spanned<Value>>,
    kn: Option<Spanned<Value>>,
    alpha: Option<Spanned<Value>>,
    rc: Option<Spanned<Value>>,
    l_in: Option<Spanned<Value>>,
    dphi: Option<Spanned<Value>>,
}

/// One `[[protocol]]` as written.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawProtocol {
    kind: Option<Spanned<Value>>,
    direction: Option<Spanned<Value>>,
    to: Option<Spanned<Value>>,
    step: Option<Spanned<Value>>,
    repeat: Option<Spanned<Value>>,
    field: Option<Spanned<Value>>,
    tol: Option<Spanned<Value>>,
    name: Option<Spanned<Value>>,
    moduli_at: Option<Spanned<Value>>,
}

/// One `[[chain]]` as written.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawChain {
    name: Option<Spanned<Value>>,
    protocol: Option<Vec<Spanned<RawProtocol>>>,
}

/// `[analysis]` as written.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawAnalysis {
    events: Option<Spanned<Value>>,
    moduli_at: Option<Spanned<Value>>,
    analyse_first: Option<Spanned<Value>>,
}

/// The whole file as written.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawStudy {
    version: Option<Spanned<Value>>,
    name: Option<Spanned<Value>>,
    max_units: Option<Spanned<Value>>,
    packing: Option<Spanned<RawPacking>>,
    protocol: Option<Vec<Spanned<RawProtocol>>>,
    chain: Option<Vec<Spanned<RawChain>>>,
    analysis: Option<Spanned<RawAnalysis>>,
}

/// `[packing]` resolved: the values of each key (one value where the key is not swept).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PackingSweep {
    /// N.
    pub n: Vec<usize>,
    /// φ.
    pub phi: Vec<f64>,
    /// The seeds of the placement (at each N the first `seed_counts` of them where that is set).
    pub seeds: Vec<u64>,
    /// The number of seeds at each N, in the order of `n`, where `seeds = { first, count = { N = K,
    /// … } }` gives each N its own count (a finite-size study: fewer seeds where N is large);
    /// empty where every N takes every seed.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub seed_counts: Vec<usize>,
    /// K_n.
    pub kn: Vec<f64>,
    /// α.
    pub alpha: Vec<f64>,
    /// R_c.
    pub rc: Vec<f64>,
    /// L_in; empty where the file leaves it out: each N then takes `prepare`'s default
    /// L_in = 50·√(N/1000) ([`crate::protocols::prepare::default_l_in`]).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub l_in: Vec<f64>,
    /// dφ of the compression.
    pub dphi: Vec<f64>,
}

impl PackingSweep {
    /// The values of L_in at N particles: the listed ones, or `prepare`'s default for N.
    pub(crate) fn l_in_values(&self, n: usize) -> Vec<f64> {
        if self.l_in.is_empty() {
            vec![crate::protocols::prepare::default_l_in(n)]
        } else {
            self.l_in.clone()
        }
    }
}

/// A `[[protocol]]` resolved.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProtocolSweep {
    /// "field" or "shear".
    pub kind: Protocol,
    /// "x" or "y": the field component a field ramp raises, or that `field` sets for a shear.
    pub direction: Direction,
    /// The control value the ramp ends at.
    pub to: Vec<f64>,
    /// The control increment of a step.
    pub step: Vec<f64>,
    /// 1: the ramp from the protocol's start to `to`; R > 1 (shear only): R cycles start → to →
    /// start, each leg a ramp of its own.
    pub repeat: u32,
    /// Shear only: the field component set before the shear (empty: the previous state's).
    #[serde(default)]
    pub field: Vec<f64>,
    /// Force tolerance of every minimization.
    pub tol: Vec<f64>,
    /// The name of its run directory in a unit (`k-NAME`; default the kind).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    /// The control values at which the moduli are measured in this protocol (default: the
    /// study's `[analysis] moduli_at`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub moduli_at: Option<Vec<f64>>,
    /// The key of the protocol in error messages (`protocol[2]`, `chain[1].protocol[2]`).
    #[serde(skip)]
    pub key: String,
    /// The line of the protocol's `[[protocol]]` header in the study file.
    #[serde(skip)]
    pub line: usize,
    /// The line of its `to` key.
    #[serde(skip)]
    pub to_line: usize,
}

/// A chain of protocols, each starting from the previous one's final state: the study's
/// `[[protocol]]`s (one unnamed chain), or one `[[chain]]` of several.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChainSweep {
    /// The chain's name (`[[chain]] name`; none for top-level `[[protocol]]`s).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    /// Its protocols in order.
    pub protocol: Vec<ProtocolSweep>,
}

/// `[analysis]` resolved.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Analysis {
    /// Analyse every event (false: detect and flag only).
    pub events: bool,
    /// Control values at which the moduli are measured (from H⁺), in every protocol whose
    /// steps pass through them (and that does not give its own `moduli_at`).
    pub moduli_at: Vec<f64>,
    /// Analyse only the first this many events of each ramp (0: all).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub analyse_first: usize,
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}

/// A study file, read and checked.
#[derive(Debug, Clone)]
pub struct StudyFile {
    /// Where it was read from.
    pub path: PathBuf,
    /// Its text as read.
    pub text: String,
    /// The study's name.
    pub name: String,
    /// The most units it may expand into.
    pub max_units: usize,
    /// `[packing]`.
    pub packing: PackingSweep,
    /// The chains: one unnamed chain of the top-level `[[protocol]]`s, or the `[[chain]]`s.
    pub chains: Vec<ChainSweep>,
    /// `[analysis]`.
    pub analysis: Analysis,
    /// Line of `max_units` (or 1).
    pub max_units_line: usize,
    /// Line of `[packing]` (or 1).
    pub packing_line: usize,
}

/// The 1-based line of byte `offset` of `text`.
pub(crate) fn line_of(text: &str, offset: usize) -> usize {
    text.as_bytes()[..offset.min(text.len())].iter().filter(|&&b| b == b'\n').count() + 1
}

/// Reads values out of the raw file, with errors that name the file, line and key.
struct Reader<'a> {
    path: &'a Path,
    text: &'a str,
}

impl Reader<'_> {
    fn line(&self, span: std::ops::Range<usize>) -> usize {
        line_of(self.text, span.start)
    }

    fn fault(&self, line: usize, key: &str, message: impl std::fmt::Display) -> Error {
        Error::at_line(self.path, line, format!("key '{key}': {message}"))
    }

    fn at(&self, v: &Spanned<Value>, key: &str, message: impl std::fmt::Display) -> Error {
        self.fault(self.line(v.span()), key, message)
    }

    /// A required key left out: "missing: " and what it holds.
    fn missing(&self, line: usize, key: &str, what: &str) -> Error {
        self.fault(line, key, format!("missing: {what}"))
    }

    /// The values of a key that may be a list: each checked by `one`. A list may not be empty.
    fn list<T>(
        &self,
        v: &Spanned<Value>,
        key: &str,
        one: impl Fn(&Value) -> std::result::Result<T, String>,
    ) -> Result<Vec<T>> {
        match v.get_ref() {
            Value::Array(items) => {
                if items.is_empty() {
                    return Err(self.at(v, key, "an empty list: a sweep needs at least one value"));
                }
                items
                    .iter()
                    .enumerate()
                    .map(|(i, x)| one(x).map_err(|m| self.at(v, key, format!("item {}: {m}", i + 1))))
                    .collect()
            }
            x => Ok(vec![one(x).map_err(|m| self.at(v, key, m))?]),
        }
    }

    /// The values of a key that sweeps: a list as [`Reader::list`] reads it, whose values must
    /// differ (two equal values would be two units of one name, one directory, counted twice).
    fn sweep<T: PartialOrd + Copy + std::fmt::Debug>(
        &self,
        v: &Spanned<Value>,
        key: &str,
        one: impl Fn(&Value) -> std::result::Result<T, String>,
    ) -> Result<Vec<T>> {
        let values = self.list(v, key, one)?;
        // Sorted, so that a long list is checked in n log n; the values are checked finite.
        let mut sorted = values.clone();
        sorted.sort_by(|a, b| a.partial_cmp(b).unwrap_or(std::cmp::Ordering::Equal));
        if let Some(w) = sorted.windows(2).find(|w| w[0] == w[1]) {
            let items: Vec<String> =
                values.iter().enumerate().filter(|(_, x)| **x == w[0]).map(|(i, _)| (i + 1).to_string()).collect();
            return Err(self.at(
                v,
                key,
                format!(
                    "{:?} is listed twice (items {}): each value of a sweep makes its units, so two equal values \
                     would make one unit twice",
                    w[0],
                    items.join(" and ")
                ),
            ));
        }
        Ok(values)
    }

    fn floats_or(
        &self,
        v: &Option<Spanned<Value>>,
        key: &str,
        default: f64,
        check: impl Fn(f64) -> std::result::Result<(), String>,
    ) -> Result<Vec<f64>> {
        match v {
            None => Ok(vec![default]),
            Some(v) => self.sweep(v, key, |x| {
                let f = number(x)?;
                check(f)?;
                Ok(f)
            }),
        }
    }

    fn string(&self, v: &Spanned<Value>, key: &str) -> Result<String> {
        match v.get_ref() {
            Value::String(s) => Ok(s.clone()),
            x => Err(self.at(v, key, format!("{} where a string is expected", describe(x)))),
        }
    }

    fn integer(&self, v: &Spanned<Value>, key: &str) -> Result<i64> {
        match v.get_ref() {
            Value::Integer(i) => Ok(*i),
            x => Err(self.at(v, key, format!("{} where an integer is expected", describe(x)))),
        }
    }
}

/// What a TOML value is, for an error message.
fn describe(v: &Value) -> String {
    match v {
        Value::String(s) => format!("the string \"{s}\""),
        Value::Integer(i) => format!("the integer {i}"),
        Value::Float(f) => format!("the number {f:?}"),
        Value::Boolean(b) => format!("the boolean {b}"),
        Value::Datetime(d) => format!("the date {d}"),
        Value::Array(_) => "a list".into(),
        Value::Table(_) => "a table".into(),
    }
}

/// A number (integer or float) as f64.
fn number(v: &Value) -> std::result::Result<f64, String> {
    match v {
        Value::Float(f) => Ok(*f),
        Value::Integer(i) => Ok(*i as f64),
        x => Err(format!("{} where a number is expected", describe(x))),
    }
}

fn positive(f: f64) -> std::result::Result<(), String> {
    if f > 0.0 && f.is_finite() {
        Ok(())
    } else {
        Err(format!("{f:?} must be a positive number"))
    }
}

/// The line and key that the text around a TOML error names (the key or table header on the
/// error's line), for errors that serde reports without a key.
fn key_on_line(text: &str, line: usize) -> Option<String> {
    let l = text.lines().nth(line.checked_sub(1)?)?.trim();
    if let Some(h) = l.strip_prefix('[') {
        return Some(h.trim_start_matches('[').trim_end_matches(']').trim().to_string());
    }
    let (k, _) = l.split_once('=')?;
    Some(k.trim().to_string())
}

/// Read and check the study file at `path`.
pub fn read_study(path: &Path) -> Result<StudyFile> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    // Bad input, not a failed read: say where the first byte that is not UTF-8 lies.
    let text = String::from_utf8(bytes).map_err(|e| {
        let valid = e.utf8_error().valid_up_to();
        let bytes = e.as_bytes();
        let line_start = bytes[..valid].iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
        Error::at_line(
            path,
            bytes[..valid].iter().filter(|&&b| b == b'\n').count() + 1,
            format!(
                "byte 0x{:02X} at column {} is not UTF-8: a study file is UTF-8 text",
                bytes[valid],
                valid - line_start + 1
            ),
        )
    })?;
    parse_study(&text, path)
}

/// Check the study file `text` (read from `path`, which the errors name). The top-level keys
/// and tables are read in the order of the file format (docs/studies.md, "The study file"), so that of
/// several faults the first in that order is the one reported.
pub fn parse_study(text: &str, path: &Path) -> Result<StudyFile> {
    let raw: RawStudy = toml::from_str(text).map_err(|e| syntax_error(text, path, &e))?;
    let r = Reader { path, text };
    read_version(&r, raw.version.as_ref())?;
    let name = read_study_name(&r, raw.name.as_ref())?;
    let (max_units, max_units_line) = read_max_units(&r, raw.max_units.as_ref())?;
    let (packing, packing_line) = match &raw.packing {
        None => (default_packing(), 1),
        Some(p) => (read_packing(&r, p.get_ref())?, r.line(p.span())),
    };
    let chains = read_chains(&r, raw.protocol.as_deref(), raw.chain.as_deref())?;
    let analysis = match &raw.analysis {
        None => Analysis { events: true, moduli_at: Vec::new(), analyse_first: 0 },
        Some(a) => read_analysis(&r, a.get_ref())?,
    };

    let study = StudyFile {
        path: path.to_path_buf(),
        text: text.to_string(),
        name,
        max_units,
        packing,
        chains,
        analysis,
        max_units_line,
        packing_line,
    };
    // Counted first: the packings checked below are at most max_units, where the lists' product
    // may be far beyond anything that can be enumerated.
    super::expand::check_unit_count(&study)?;
    check_packings(&study)?;
    Ok(study)
}

/// A file that is not TOML of the study's shape (bad syntax, an unknown key, a wrong type where
/// serde checks it): the error at its line, naming the key the line holds where serde does not.
fn syntax_error(text: &str, path: &Path, e: &toml::de::Error) -> Error {
    let line = e.span().map(|s| line_of(text, s.start)).unwrap_or(1);
    let message = e.message().trim().to_string();
    // serde names an unknown key itself; otherwise say which key the line holds.
    match key_on_line(text, line) {
        Some(key) if !message.contains("unknown field") => {
            Error::at_line(path, line, format!("key '{key}': {message}"))
        }
        _ => Error::at_line(path, line, message),
    }
}

/// `version`: required, and the one this program reads ([`STUDY_VERSION`]).
fn read_version(r: &Reader, version: Option<&Spanned<Value>>) -> Result<()> {
    let version = version.ok_or_else(|| r.missing(1, "version", "the file starts with `version = 1`"))?;
    let v = r.integer(version, "version")?;
    if v != STUDY_VERSION {
        return Err(r.at(
            version,
            "version",
            format!("{v} is not a study file version this program reads (it reads {STUDY_VERSION})"),
        ));
    }
    Ok(())
}

/// `name`: required; it names files and Slurm jobs, so 1 to 64 letters, digits, '-', '_' or
/// '.', not starting with '.'.
fn read_study_name(r: &Reader, name: Option<&Spanned<Value>>) -> Result<String> {
    let name_v = name.ok_or_else(|| r.missing(1, "name", "the study's name, e.g. name = \"kn-sweep\""))?;
    let name = r.string(name_v, "name")?;
    if name.is_empty()
        || name.len() > 64
        || !name.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_' || c == '.')
        || name.starts_with('.')
    {
        return Err(r.at(
            name_v,
            "name",
            format!("\"{name}\": a name is 1 to 64 letters, digits, '-', '_' or '.' (it names files and jobs)"),
        ));
    }
    Ok(name)
}

/// `max_units` and its line: [`DEFAULT_MAX_UNITS`] at line 1 where it is left out, else an
/// integer in 1..=[`MAX_MAX_UNITS`].
fn read_max_units(r: &Reader, max_units: Option<&Spanned<Value>>) -> Result<(usize, usize)> {
    match max_units {
        None => Ok((DEFAULT_MAX_UNITS, 1)),
        Some(m) => {
            let v = r.integer(m, "max_units")?;
            if v < 1 || v as u64 > MAX_MAX_UNITS as u64 {
                return Err(r.at(m, "max_units", format!("{v} must lie in 1..={MAX_MAX_UNITS}")));
            }
            Ok((v as usize, r.line(m.span())))
        }
    }
}

/// The packing of a study without `[packing]`: `prepare`'s defaults, one value each.
fn default_packing() -> PackingSweep {
    let defaults = PrepareOptions::default();
    let params = PotentialParams::default();
    PackingSweep {
        n: vec![defaults.n],
        phi: vec![defaults.phi],
        seeds: vec![defaults.seed],
        seed_counts: Vec::new(),
        kn: vec![params.kn],
        alpha: vec![params.alpha],
        rc: vec![params.rc],
        l_in: Vec::new(),
        dphi: vec![defaults.dphi],
    }
}

/// `[packing]`: each key a value or a sweep, `prepare`'s default where it is left out (L_in's
/// default follows N: an empty list, see [`PackingSweep::l_in`]).
fn read_packing(r: &Reader, p: &RawPacking) -> Result<PackingSweep> {
    let defaults = PrepareOptions::default();
    let params = PotentialParams::default();
    let n = match &p.n {
        None => vec![defaults.n],
        Some(v) => r.sweep(v, "packing.n", particle_count)?,
    };
    let phi = r.floats_or(&p.phi, "packing.phi", defaults.phi, |f| {
        if f > 0.0 && f < 1.0 {
            Ok(())
        } else {
            Err(format!("φ = {f:?} must lie in (0, 1)"))
        }
    })?;
    let (seeds, seed_counts) = match &p.seeds {
        None => (vec![defaults.seed], Vec::new()),
        Some(v) => read_seeds(r, v, &n)?,
    };
    let kn = r.floats_or(&p.kn, "packing.kn", params.kn, positive)?;
    let alpha = r.floats_or(&p.alpha, "packing.alpha", params.alpha, positive)?;
    let rc = r.floats_or(&p.rc, "packing.rc", params.rc, positive)?;
    // Left out, L_in follows N (an empty list; see `PackingSweep::l_in`).
    let l_in = match &p.l_in {
        None => Vec::new(),
        Some(_) => r.floats_or(&p.l_in, "packing.l_in", defaults.l_in, positive)?,
    };
    let dphi = r.floats_or(&p.dphi, "packing.dphi", defaults.dphi, positive)?;
    Ok(PackingSweep { n, phi, seeds, seed_counts, kn, alpha, rc, l_in, dphi })
}

/// One value of `packing.n`: an integer N that a state may hold ([`State::check_count`]) and
/// `prepare` prepares (at most [`MAX_PARTICLES`]).
fn particle_count(x: &Value) -> std::result::Result<usize, String> {
    match x {
        Value::Integer(i) => {
            let n = usize::try_from(*i).map_err(|_| format!("N = {i} must be a positive multiple of 4"))?;
            State::check_count(n)?;
            if n > MAX_PARTICLES {
                return Err(format!("N = {n} is above the largest prepared, {MAX_PARTICLES}"));
            }
            Ok(n)
        }
        x => Err(format!("{} where an integer is expected", describe(x))),
    }
}

/// The chains of the study: the top-level `[[protocol]]`s as one unnamed chain, or the named
/// `[[chain]]`s; a file may not hold both.
fn read_chains(
    r: &Reader,
    raw_protocols: Option<&[Spanned<RawProtocol>]>,
    raw_chains: Option<&[Spanned<RawChain>]>,
) -> Result<Vec<ChainSweep>> {
    match (raw_protocols, raw_chains) {
        (Some(_), Some(_)) => {
            let line = r.text.lines().position(|l| l.trim_start().starts_with("[[chain]]")).map_or(1, |i| i + 1);
            Err(r.fault(
                line,
                "chain",
                "a study has either top-level [[protocol]]s (one chain) or [[chain]]s, each with its \
                 [[chain.protocol]]s, not both",
            ))
        }
        (_, Some(raw_chains)) => {
            let mut chains: Vec<ChainSweep> = Vec::new();
            for (c, ch) in raw_chains.iter().enumerate() {
                let chain = read_chain(r, ch, &format!("chain[{}]", c + 1), &chains)?;
                chains.push(chain);
            }
            Ok(chains)
        }
        (raw_protocols, None) => {
            Ok(vec![ChainSweep { name: None, protocol: read_protocols(r, raw_protocols.unwrap_or(&[]), "", 1)? }])
        }
    }
}

/// One `[[chain]]` (`key` is `chain[C]`): its name, unique among the chains `before` it and fit
/// for a directory, and its `[[chain.protocol]]`s.
fn read_chain(r: &Reader, ch: &Spanned<RawChain>, key: &str, before: &[ChainSweep]) -> Result<ChainSweep> {
    let line = r.line(ch.span());
    let ch = ch.get_ref();
    let name_v = ch
        .name
        .as_ref()
        .ok_or_else(|| r.missing(line, &format!("{key}.name"), "the chain's name, e.g. name = \"shear\""))?;
    let name = r.string(name_v, &format!("{key}.name"))?;
    check_dir_name(r, name_v, &format!("{key}.name"), &name)?;
    if before.iter().any(|q| q.name.as_deref() == Some(&name)) {
        return Err(r.at(name_v, &format!("{key}.name"), format!("\"{name}\": two chains of that name")));
    }
    let protocol = read_protocols(r, ch.protocol.as_deref().unwrap_or(&[]), &format!("{key}."), line)?;
    Ok(ChainSweep { name: Some(name), protocol })
}

/// `[analysis]`: `events` (default true), `moduli_at` (default none), `analyse_first`
/// (default 0: all).
fn read_analysis(r: &Reader, a: &RawAnalysis) -> Result<Analysis> {
    let events = match &a.events {
        None => true,
        Some(v) => match v.get_ref() {
            Value::Boolean(b) => *b,
            x => return Err(r.at(v, "analysis.events", format!("{} where true or false is expected", describe(x)))),
        },
    };
    let moduli_at = match &a.moduli_at {
        None => Vec::new(),
        Some(v) => read_moduli_at(r, v, "analysis.moduli_at")?,
    };
    let analyse_first = match &a.analyse_first {
        None => 0,
        Some(v) => {
            let n = r.integer(v, "analysis.analyse_first")?;
            if n < 0 {
                return Err(r.at(v, "analysis.analyse_first", format!("{n} must be 0 (all) or more")));
            }
            n as usize
        }
    };
    Ok(Analysis { events, moduli_at, analyse_first })
}

/// The `[[protocol]]`s of a chain (`prefix` is "" or "chain[C]." in the keys of errors; `line`
/// is where a missing protocol is reported).
fn read_protocols(
    r: &Reader,
    raw_protocols: &[Spanned<RawProtocol>],
    prefix: &str,
    line: usize,
) -> Result<Vec<ProtocolSweep>> {
    if raw_protocols.is_empty() {
        return Err(r.fault(
            line,
            &format!("{prefix}protocol"),
            format!("missing: at least one [[{prefix}protocol]] (kind = \"field\" or \"shear\")"),
        ));
    }
    raw_protocols.iter().enumerate().map(|(i, p)| read_protocol(r, p, format!("{prefix}protocol[{}]", i + 1))).collect()
}

/// One `[[protocol]]` (`pkey` is its key, `protocol[P]` or `chain[C].protocol[P]`), its keys
/// read in the order of the format: kind and direction first, as the range of `to` and which
/// keys apply depend on the kind.
fn read_protocol(r: &Reader, p: &Spanned<RawProtocol>, pkey: String) -> Result<ProtocolSweep> {
    let line = r.line(p.span());
    let k = |key: &str| format!("{pkey}.{key}");
    let p = p.get_ref();
    let kind = read_kind(r, p.kind.as_ref(), line, &k("kind"))?;
    let field_ramp = kind == Protocol::Field;
    let direction = match &p.direction {
        None => Direction::X,
        Some(v) => match r.string(v, &k("direction"))?.as_str() {
            "x" => Direction::X,
            "y" => Direction::Y,
            d => return Err(r.at(v, &k("direction"), format!("\"{d}\": expected \"x\" or \"y\""))),
        },
    };
    let to_v = p.to.as_ref().ok_or_else(|| r.missing(line, &k("to"), "the control value the ramp ends at"))?;
    let to = r.sweep(to_v, &k("to"), |x| {
        let f = number(x)?;
        if field_ramp {
            crate::state::check_field(f)?
        } else {
            crate::state::check_strain(f)?
        }
        Ok(f)
    })?;
    let to_line = r.line(to_v.span());
    let step_v = p.step.as_ref().ok_or_else(|| r.missing(line, &k("step"), "the control increment of a step"))?;
    let step = r.sweep(step_v, &k("step"), step_size)?;
    let repeat = match &p.repeat {
        None => 1,
        Some(v) => read_repeat(r, v, &k("repeat"), field_ramp)?,
    };
    let field = match &p.field {
        None => Vec::new(),
        Some(v) if field_ramp => {
            return Err(r.at(v, &k("field"), "a field ramp drives the field itself: give `to` (and `direction`)"))
        }
        Some(v) => r.sweep(v, &k("field"), |x| {
            let f = number(x)?;
            crate::state::check_field(f)?;
            Ok(f)
        })?,
    };
    // The check of `shear --tol` and `field --tol`.
    let tol = r.floats_or(&p.tol, &k("tol"), 1e-10, crate::minimize::check_tolerance)?;
    let name = match &p.name {
        None => None,
        Some(v) => {
            let n = r.string(v, &k("name"))?;
            check_dir_name(r, v, &k("name"), &n)?;
            Some(n)
        }
    };
    let moduli_at = match &p.moduli_at {
        None => None,
        Some(v) => Some(read_moduli_at(r, v, &k("moduli_at"))?),
    };
    Ok(ProtocolSweep { kind, direction, to, step, repeat, field, tol, name, moduli_at, key: pkey, line, to_line })
}

/// A protocol's `kind` (required; `line` is its header's, where a missing kind is reported).
fn read_kind(r: &Reader, kind: Option<&Spanned<Value>>, line: usize, key: &str) -> Result<Protocol> {
    let kind_v = kind.ok_or_else(|| r.missing(line, key, "\"field\" or \"shear\""))?;
    match r.string(kind_v, key)?.as_str() {
        "field" => Ok(Protocol::Field),
        "shear" => Ok(Protocol::Shear),
        kind => Err(r.at(kind_v, key, format!("\"{kind}\": expected \"field\" or \"shear\""))),
    }
}

/// One value of a protocol's `step`: the magnitude of the increment, a positive number (the
/// direction of the ramp is that from its start to `to`).
fn step_size(x: &Value) -> std::result::Result<f64, String> {
    let f = number(x)?;
    if f < 0.0 && f.is_finite() {
        return Err(format!(
            "{f:?}: give the step's magnitude, a positive number (the ramp goes down where `to` lies below the \
             protocol's start)"
        ));
    }
    positive(f)?;
    Ok(f)
}

/// A protocol's `repeat`: shear only, 1..=[`MAX_CYCLES`] cycles.
fn read_repeat(r: &Reader, v: &Spanned<Value>, key: &str, field_ramp: bool) -> Result<u32> {
    let n = r.integer(v, key)?;
    if field_ramp {
        return Err(r.at(v, key, "cycles are for shear protocols only"));
    }
    if n < 1 {
        return Err(r.at(v, key, format!("{n} must be at least 1")));
    }
    if n > MAX_CYCLES as i64 {
        return Err(r.at(v, key, format!("{n}: at most {MAX_CYCLES} cycles")));
    }
    Ok(n as u32)
}

/// A name that becomes a directory name: 1 to 64 letters, digits, '-' or '_'.
fn check_dir_name(r: &Reader, v: &Spanned<Value>, key: &str, name: &str) -> Result<()> {
    if name.is_empty() || name.len() > 64 || !name.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_') {
        return Err(r.at(
            v,
            key,
            format!("\"{name}\": a name is 1 to 64 letters, digits, '-' or '_' (it names a directory)"),
        ));
    }
    Ok(())
}

/// A `moduli_at` list (an empty list measures nothing).
fn read_moduli_at(r: &Reader, v: &Spanned<Value>, key: &str) -> Result<Vec<f64>> {
    match v.get_ref() {
        Value::Array(items) if items.is_empty() => Ok(Vec::new()),
        _ => r.list(v, key, |x| {
            let f = number(x)?;
            if f.is_finite() {
                Ok(f)
            } else {
                Err(format!("{f:?} is not a finite number"))
            }
        }),
    }
}

/// `seeds`: an integer, a list of integers, or `{ first, count }` where `count` is an integer or
/// a table of counts by N (`{ 1000 = 8, 4000 = 4 }`, one for each value of `packing.n`). Returns
/// the seeds and the counts in the order of `n` (empty where every N takes every seed).
fn read_seeds(r: &Reader, v: &Spanned<Value>, n: &[usize]) -> Result<(Vec<u64>, Vec<usize>)> {
    let key = "packing.seeds";
    let (seeds, counts) = match v.get_ref() {
        Value::Table(t) => {
            if let Some(extra) = t.keys().find(|k| *k != "first" && *k != "count") {
                return Err(r.at(v, key, format!("unknown key '{extra}': expected {{ first = S, count = K }}")));
            }
            let first = match t.get("first") {
                Some(Value::Integer(i)) if *i >= 0 => *i as u64,
                Some(x) => {
                    return Err(r.at(
                        v,
                        key,
                        format!("'first' is {} where a non-negative integer is expected", describe(x)),
                    ))
                }
                None => return Err(r.at(v, key, "'first' is missing: expected { first = S, count = K }")),
            };
            let counts = match t.get("count") {
                Some(Value::Table(by_n)) => seed_counts_by_n(r, v, by_n, n)?,
                Some(x) => vec![seed_count(r, v, x, "'count'")?],
                None => return Err(r.at(v, key, "'count' is missing: expected { first = S, count = K }")),
            };
            let count = *counts.iter().max().expect("at least one count");
            // Seeds are recorded in study.resolved.toml, whose integers are TOML's (i64).
            let last = first
                .checked_add(count as u64 - 1)
                .filter(|&l| l <= i64::MAX as u64)
                .ok_or_else(|| r.at(v, key, format!("first + count − 1 exceeds {}, the largest seed", i64::MAX)))?;
            let by_n = matches!(t.get("count"), Some(Value::Table(_)));
            ((first..=last).collect(), if by_n { counts } else { Vec::new() })
        }
        _ => (
            r.list(v, key, |x| match x {
                Value::Integer(i) if *i >= 0 => Ok(*i as u64),
                Value::Integer(i) => Err(format!("{i} must be a non-negative integer")),
                x => Err(format!("{} where an integer seed is expected", describe(x))),
            })?,
            Vec::new(),
        ),
    };
    let mut sorted = seeds.clone();
    sorted.sort_unstable();
    if let Some(w) = sorted.windows(2).find(|w| w[0] == w[1]) {
        return Err(r.at(v, key, format!("seed {} is listed twice", w[0])));
    }
    Ok((seeds, counts))
}

/// One count of seeds (`what` names it in an error): an integer from 1 to the most units a
/// study may have.
fn seed_count(r: &Reader, v: &Spanned<Value>, x: &Value, what: &str) -> Result<usize> {
    let key = "packing.seeds";
    match x {
        Value::Integer(0) => Err(r.at(v, key, format!("{what} = 0: an empty sweep (at least one seed)"))),
        Value::Integer(i) if *i > 0 && *i as u64 <= MAX_MAX_UNITS as u64 => Ok(*i as usize),
        Value::Integer(i) if *i > 0 => {
            Err(r.at(v, key, format!("{what} = {i}: more seeds than a study may have units ({MAX_MAX_UNITS})")))
        }
        x => Err(r.at(v, key, format!("{what} is {} where a positive integer is expected", describe(x)))),
    }
}

/// `count = { N = K, … }`: the count of seeds at each N of `packing.n`, in its order. Every N
/// must have its count, and every key must be one of the N.
fn seed_counts_by_n(r: &Reader, v: &Spanned<Value>, by_n: &toml::Table, n: &[usize]) -> Result<Vec<usize>> {
    let key = "packing.seeds";
    for k in by_n.keys() {
        if !k.parse::<usize>().is_ok_and(|kn| n.contains(&kn)) {
            let listed: Vec<String> = n.iter().map(|x| x.to_string()).collect();
            return Err(r.at(
                v,
                key,
                format!("'count' has the key '{k}', which is not a value of packing.n ({})", listed.join(", ")),
            ));
        }
    }
    for &size in n {
        let keys: Vec<&String> = by_n.keys().filter(|k| k.parse::<usize>() == Ok(size)).collect();
        if keys.len() > 1 {
            return Err(r.at(v, key, format!("'count' gives N = {size} twice (keys '{}' and '{}')", keys[0], keys[1])));
        }
    }
    n.iter()
        .map(|&size| {
            let x = by_n.iter().find(|(k, _)| k.parse::<usize>() == Ok(size)).map(|(_, x)| x).ok_or_else(|| {
                r.at(v, key, format!("'count' has no count for N = {size}: each value of packing.n needs one"))
            })?;
            seed_count(r, v, x, &format!("'count' at N = {size}"))
        })
        .collect()
}

/// Every packing of the product must be one `prepare` accepts (the box holds the cutoff, the
/// initial placement is dilute enough, the potential parameters are in range).
fn check_packings(study: &StudyFile) -> Result<()> {
    let p = &study.packing;
    for &n in &p.n {
        for &phi in &p.phi {
            for &kn in &p.kn {
                for &alpha in &p.alpha {
                    for &rc in &p.rc {
                        for l_in in p.l_in_values(n) {
                            for &dphi in &p.dphi {
                                let opts = PrepareOptions {
                                    n,
                                    phi,
                                    l_in,
                                    dphi,
                                    params: PotentialParams { kn, alpha, rc },
                                    ..Default::default()
                                };
                                crate::protocols::prepare::validate(&opts).map_err(|e| {
                                    let m = e.to_string();
                                    let m = m.strip_prefix("invalid argument: ").unwrap_or(&m);
                                    Error::at_line(
                                        &study.path,
                                        study.packing_line,
                                        format!(
                                            "key 'packing': the packing N = {n}, φ = {phi:?}, K_n = {kn:?}, α = \
                                             {alpha:?}, R_c = {rc:?}, L_in = {l_in:?}, dφ = {dphi:?} cannot be \
                                             prepared: {m}"
                                        ),
                                    )
                                })?;
                            }
                        }
                    }
                }
            }
        }
    }
    Ok(())
}
