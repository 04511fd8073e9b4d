//! Shared helpers for the integration tests.
#![allow(dead_code)]

use chargran::geometry::LeesEdwardsBox;
use chargran::state::{PotentialParams, State, LARGE_DIAMETER, SMALL_DIAMETER};
use std::path::PathBuf;

/// A tiny deterministic generator (SplitMix64) for test inputs.
pub struct Rng(pub u64);
impl Rng {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E3779B97F4A7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58476D1CE4E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D049BB133111EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// N particles (multiple of 4, 50:50, neutral per size) uniformly at random in an L × L box at
/// strain `strain`, with tracked positions spread over a few images so the minimum image is
/// exercised. Overlaps are allowed (strong Hertz forces: a stringent test input).
pub fn random_state(n: usize, length: f64, strain: f64, seed: u64) -> State {
    let mut rng = Rng(seed);
    let mut positions = Vec::with_capacity(n);
    let mut diameters = Vec::with_capacity(n);
    let mut charges = Vec::with_capacity(n);
    for i in 0..n {
        let s = rng.uniform() * 3.0 - 1.0;
        let t = rng.uniform() * 3.0 - 1.0;
        // r = s a + t b with b = (γL, L)
        positions.push([length * (s + strain * t), length * t]);
        diameters.push(if i < n / 2 { SMALL_DIAMETER } else { LARGE_DIAMETER });
        charges.push(if i % 2 == 0 { 1.0 } else { -1.0 });
    }
    State {
        positions,
        diameters,
        charges,
        cell: LeesEdwardsBox::new(length, strain),
        field: [0.0, 0.0],
        params: PotentialParams::default(),
    }
}

/// The relaxed paper-default packing shipped in examples/.
pub fn example_path() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("examples/packing_seed21.xyz")
}

/// Relative difference |a − b| / scale.
pub fn rel(a: f64, b: f64, scale: f64) -> f64 {
    (a - b).abs() / scale
}

/// max_i |(r_i − r'_i) − ⟨r − r'⟩|: how far two configurations of the same particles differ once
/// the uniform translation (a zero mode) is removed.
pub fn max_distance_modulo_translation(a: &State, b: &State) -> f64 {
    let n = a.n() as f64;
    let mut mean = [0.0; 2];
    for (p, q) in a.positions.iter().zip(&b.positions) {
        mean[0] += (p[0] - q[0]) / n;
        mean[1] += (p[1] - q[1]) / n;
    }
    a.positions
        .iter()
        .zip(&b.positions)
        .map(|(p, q)| ((p[0] - q[0] - mean[0]).powi(2) + (p[1] - q[1] - mean[1]).powi(2)).sqrt())
        .fold(0.0, f64::max)
}

/// The `chargran` binary of this build.
pub fn bin() -> std::process::Command {
    std::process::Command::new(env!("CARGO_BIN_EXE_chargran"))
}

/// The small relaxed packing (N = 200, R_c = 6) that keeps protocol tests fast.
pub fn small_fixture() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/small_packing_n200_rc6.xyz")
}

/// A fresh (removed) path under the temp dir, unique per process and name.
pub fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("chargran-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// Run the binary; panic unless it succeeds; its stdout.
pub fn run_ok(args: &[&str]) -> String {
    let out = bin().args(args).output().unwrap();
    assert!(out.status.success(), "{args:?}: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout).unwrap()
}

/// Run the binary; panic if it succeeds or panics; its exit code and stderr.
pub fn run_fail(args: &[&str]) -> (i32, String) {
    let out = bin().args(args).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!out.status.success(), "{args:?} succeeded");
    assert!(!err.contains("panicked"), "{args:?} panicked: {err}");
    (out.status.code().unwrap_or(-1), err)
}

/// Start the binary with the test hook `CHARGRAN_TEST_PAUSE_AT=point`, wait until it reports
/// that it paused there, kill it with SIGKILL, and assert that SIGKILL is what ended it.
pub fn kill_at(args: &[&str], point: &str) {
    kill_at_with(args, point, &[]);
}

/// [`kill_at`] with more environment variables set.
pub fn kill_at_with(args: &[&str], point: &str, env: &[(&str, &str)]) {
    let mut command = bin();
    command.envs(env.iter().copied());
    kill_command_at(command, args, point);
}

/// [`kill_at`] run from the working directory `cwd` (relative paths in `args` are taken there).
pub fn kill_at_in(cwd: &std::path::Path, args: &[&str], point: &str) {
    let mut command = bin();
    command.current_dir(cwd);
    kill_command_at(command, args, point);
}

fn kill_command_at(mut command: std::process::Command, args: &[&str], point: &str) {
    use std::io::BufRead;
    use std::os::unix::process::ExitStatusExt;
    let mut child =
        command.args(args).env("CHARGRAN_TEST_PAUSE_AT", point).stderr(std::process::Stdio::piped()).spawn().unwrap();
    let stderr = child.stderr.take().unwrap();
    let mut seen = String::new();
    for line in std::io::BufReader::new(stderr).lines() {
        let line = line.unwrap();
        seen.push_str(&line);
        seen.push('\n');
        if line.contains("test hook: paused at") {
            break;
        }
    }
    assert!(seen.contains("test hook: paused at"), "{args:?} never reached {point}: {seen}");
    child.kill().unwrap();
    let status = child.wait().unwrap();
    assert_eq!(status.signal(), Some(9), "{args:?}: not killed by SIGKILL at {point}: {status:?}");
}

/// Every file under `dir` (relative path, bytes), sorted.
pub fn files_of(dir: &std::path::Path) -> Vec<(String, Vec<u8>)> {
    fn walk(base: &std::path::Path, d: &std::path::Path, out: &mut Vec<(String, Vec<u8>)>) {
        for e in std::fs::read_dir(d).unwrap().flatten() {
            let p = e.path();
            if e.file_type().unwrap().is_dir() {
                walk(base, &p, out);
            } else {
                out.push((p.strip_prefix(base).unwrap().display().to_string(), std::fs::read(&p).unwrap()));
            }
        }
    }
    let mut out = Vec::new();
    walk(dir, dir, &mut out);
    out.sort();
    out
}

/// The value of `"key":"…"` in a compact JSON text (a string value), if there is one.
pub fn json_string_value<'a>(text: &'a str, key: &str) -> Option<&'a str> {
    let start = text.find(&format!("\"{key}\":\""))? + key.len() + 4;
    text[start..].split('"').next()
}

/// Assert that run directories `a` (uninterrupted) and `b` hold the same files with the same
/// bytes. `run.toml` and `events.json` record the command line, which names the output
/// directory: they are compared with `b`'s path replaced by `a`'s; `checkpoint.json` records
/// the hash of those settings, and is compared with `b`'s hash replaced by `a`'s (a resume
/// checks each against its own run.toml). `run.lock` holds the PID of the last process and is
/// only required to exist.
pub fn assert_same_run(a: &std::path::Path, b: &std::path::Path) {
    let (fa, fb) = (files_of(a), files_of(b));
    let names = |f: &[(String, Vec<u8>)]| f.iter().map(|x| x.0.clone()).collect::<Vec<_>>();
    assert_eq!(names(&fa), names(&fb), "the run directories hold different files");
    let (sa, sb) = (a.to_str().unwrap(), b.to_str().unwrap());
    for ((name, ca), (_, cb)) in fa.iter().zip(&fb) {
        if name == "run.lock" {
            continue;
        }
        if name == "run.toml" || name == "events.json" {
            let tb = String::from_utf8(cb.clone()).unwrap().replace(sb, sa);
            assert_eq!(String::from_utf8(ca.clone()).unwrap(), tb, "{name} differs");
        } else if name == "checkpoint.json" {
            let (ta, tb) = (String::from_utf8(ca.clone()).unwrap(), String::from_utf8(cb.clone()).unwrap());
            let tb = match (json_string_value(&ta, "settings_fnv1a64"), json_string_value(&tb, "settings_fnv1a64")) {
                (Some(ha), Some(hb)) => {
                    tb.replacen(&format!("\"settings_fnv1a64\":\"{hb}\""), &format!("\"settings_fnv1a64\":\"{ha}\""), 1)
                }
                _ => tb.clone(),
            };
            assert!(ta == tb, "{name} differs");
        } else {
            assert!(ca == cb, "{name} differs");
        }
    }
}

/// Asks the run to stop once `after` steps are reported done.
pub struct StopAfter {
    pub after: u64,
    pub done: std::sync::atomic::AtomicU64,
}

impl chargran::observe::Observer for StopAfter {
    fn advanced(&self, done: u64, _status: &str) {
        self.done.store(done, std::sync::atomic::Ordering::SeqCst);
    }
    fn stop_requested(&self) -> Option<String> {
        (self.done.load(std::sync::atomic::Ordering::SeqCst) >= self.after).then(|| "test stop".to_string())
    }
}

/// A Python that runs `import MODULE` (`CHARGRAN_PYTHON`, which `.ci/run` sets to its virtual
/// environment, else the `python3` on PATH), if any.
pub fn python_with(module: &str) -> Option<String> {
    let candidates = std::env::var("CHARGRAN_PYTHON").ok().into_iter().chain(["python3".to_string()]);
    candidates.into_iter().find(|p| {
        std::process::Command::new(p)
            .args(["-c", &format!("import {module}")])
            .output()
            .is_ok_and(|o| o.status.success())
    })
}

/// The N = 1000 packing tiled k × k (periodic images in a box k L): a minimum at N = 1000 k²,
/// since R_c + skin < L/2 leaves every particle the same neighbourhood.
pub fn tiled(s: &State, k: usize) -> State {
    let l = s.cell.length;
    let mut t = s.clone();
    t.positions.clear();
    t.diameters.clear();
    t.charges.clear();
    for a in 0..k {
        for b in 0..k {
            for i in 0..s.n() {
                t.positions.push([s.positions[i][0] + a as f64 * l, s.positions[i][1] + b as f64 * l]);
                t.diameters.push(s.diameters[i]);
                t.charges.push(s.charges[i]);
            }
        }
    }
    t.cell = chargran::geometry::LeesEdwardsBox::new(k as f64 * l, 0.0);
    t
}

/// Two runs of one ramp compared step by step: the same steps flagged as events, and the
/// largest relative difference of the energies and stresses (with where it was).
pub fn worst_energy_and_stress_difference(
    a: &[chargran::rundir::StepRow],
    b: &[chargran::rundir::StepRow],
) -> (f64, String) {
    let mut worst = (0.0f64, String::new());
    for (a, b) in a.iter().zip(b) {
        assert_eq!(a.event, b.event, "step {}: the same events", a.step);
        let pairs = [
            ("energy_total", a.energy_total, b.energy_total),
            ("energy_elastic", a.energy_elastic, b.energy_elastic),
            ("energy_electrostatic", a.energy_electrostatic, b.energy_electrostatic),
            ("stress_xx", a.stress_xx, b.stress_xx),
            ("stress_xy", a.stress_xy, b.stress_xy),
            ("stress_yy", a.stress_yy, b.stress_yy),
            ("pressure", a.pressure, b.pressure),
        ];
        for (name, x, y) in pairs {
            let r = ((x - y) / x).abs();
            if r > worst.0 {
                worst = (r, format!("{name} at step {}", a.step));
            }
        }
    }
    worst
}

/// Every number of a JSON value, in document order, with its path.
fn json_numbers(v: &serde_json::Value, out: &mut Vec<(String, f64)>, at: &str) {
    match v {
        serde_json::Value::Number(x) => out.push((at.to_string(), x.as_f64().unwrap())),
        serde_json::Value::Object(m) => m.iter().for_each(|(k, x)| json_numbers(x, out, &format!("{at}.{k}"))),
        serde_json::Value::Array(a) => {
            a.iter().enumerate().for_each(|(k, x)| json_numbers(x, out, &format!("{at}[{k}]")))
        }
        _ => {}
    }
}

/// The largest relative difference |a − b|/|a| between the numbers of two values of one
/// serializable type (every modulus of two routes, say), with the path of that number; the two
/// hold the same numbers, at least 10 of them.
pub fn worst_relative_difference<T: serde::Serialize>(a: &T, b: &T) -> (f64, String) {
    let (mut na, mut nb) = (Vec::new(), Vec::new());
    json_numbers(&serde_json::to_value(a).unwrap(), &mut na, "");
    json_numbers(&serde_json::to_value(b).unwrap(), &mut nb, "");
    assert_eq!(na.len(), nb.len());
    assert!(na.len() >= 10, "the values are all compared ({} numbers)", na.len());
    let mut worst = (0.0f64, String::new());
    for ((k, x), (_, y)) in na.iter().zip(&nb) {
        let r = (x - y).abs() / x.abs();
        if r > worst.0 {
            worst = (r, k.clone());
        }
    }
    worst
}

/// `base` relaxed from the same start on each of two routes, each relaxation checked by
/// `check` (converged, the factor of its route): max|Δr| modulo the uniform translation, and
/// the relative differences of λ_min and U between the two minima, printed under `label`.
pub fn relaxed_minima_differences(
    base: &State,
    routes: [chargran::sparse::LinearAlgebra; 2],
    label: &str,
    check: impl Fn(chargran::sparse::LinearAlgebra, &chargran::Relaxed),
) -> (f64, f64, f64) {
    let mut out = Vec::new();
    for route in routes {
        let mut s = base.clone();
        let mut ff = chargran::ForceField::new(&s).unwrap();
        let r = chargran::relax(&mut s, &mut ff, &chargran::Solver::new(route), &Default::default(), None).unwrap();
        assert!(r.report.converged, "{route}: {}", r.report.path);
        check(route, &r);
        out.push((s, r.report.lambda_min, r.report.energy));
    }
    let d = max_distance_modulo_translation(&out[0].0, &out[1].0);
    let dl = ((out[0].1 - out[1].1) / out[0].1).abs();
    let de = ((out[0].2 - out[1].2) / out[0].2).abs();
    eprintln!("{label}: max|Δr| = {d:e}, λ_min relative {dl:e}, U relative {de:e}");
    (d, dl, de)
}
