//! `chargran verify-events DIR [--past 3e-11] [--steps 8] [--json]`: check every analysed
//! event of a run directory independently of the analysis that produced it. From the event's
//! lower-end state (`events/event_NNN_state.xyz`) the branch is continued by guarded Newton
//! alone in equal steps to `past` beyond the upper end of the bracket (under a field at least
//! one bracket width, the ghost resolution). A minimum there means the reported onset is
//! false. Past the upper end is in the ramp's direction: below it for an event of a ramp that
//! lowers the control (its bracket descends).

use crate::commands::Outcome;
use crate::control::Control;
use crate::events::verify::{continue_branch, Continuation};
use crate::events::VerdictCode;
use crate::io::read_extxyz;
use crate::observables::ForceField;
use crate::rundir::EventRecord;
use crate::spectrum::Solver;
use crate::{Error, Result};
use serde::Serialize;
use std::path::{Path, PathBuf};

/// Check every analysed event of a run directory: continue each branch from its lower end by
/// guarded Newton alone to past the upper end; a minimum there is a false onset (exit status 9).
#[derive(Debug, Clone, clap::Args)]
pub struct VerifyEventsArgs {
    /// The run directory (of `shear` or `field`).
    pub dir: PathBuf,
    /// How far past the upper end to look for a minimum (at least one bracket width), in the
    /// control's unit (γ, or E [q/d²]).
    #[arg(allow_hyphen_values = true, long, default_value = "3e-11")]
    pub past: f64,
    /// Continuation steps from the lower end to the target.
    #[arg(long, default_value_t = 8)]
    pub steps: usize,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// The check of one event.
#[derive(Debug, Clone, Serialize)]
pub(crate) struct EventCheck {
    /// Index in `events.json`.
    pub event: usize,
    /// Protocol step of the event.
    pub step: u64,
    /// The reported bracket.
    pub bracket: [f64; 2],
    /// The event's verdict as reported (null in files without one).
    pub saddle_node: Option<bool>,
    /// The continuation.
    pub continuation: Continuation,
    /// Whether a minimum exists at the target past the upper end (the onset is false).
    pub minimum_past_upper_end: bool,
    /// For an event whose verdict is a Hertz contact that opens or closes at the onset: the
    /// pair, its gap at the lower end and at the last minimum of the continuation (closer to the
    /// onset) [d]. The contact is confirmed when the gap moved toward zero.
    pub contact: Option<ContactCheck>,
}

/// The check of a contact named by a verdict.
#[derive(Debug, Clone, Copy, Serialize)]
pub(crate) struct ContactCheck {
    /// The pair.
    pub pair: [usize; 2],
    /// r − (d_i + d_j)/2 at the lower end [d].
    pub gap_at_lower_end: f64,
    /// The same at the last minimum of the continuation [d].
    pub gap_at_last_minimum: f64,
    /// Whether the gap moved toward zero (toward the contact's opening or closing).
    pub confirmed: bool,
}

fn gap(s: &crate::state::State, [i, j]: [usize; 2]) -> f64 {
    let (pi, pj) = (s.positions[i], s.positions[j]);
    let (dx, dy) = s.cell.minimum_image(pj[0] - pi[0], pj[1] - pi[1]);
    dx.hypot(dy) - crate::potential::Hertz::contact(s.diameters[i], s.diameters[j])
}

/// Run `verify-events`: the report, printed whatever it finds, and a failed check
/// ([`Error::CheckFailed`], exit status 9) where it found false onsets.
pub fn run(cmd: &VerifyEventsArgs) -> Outcome {
    match check(cmd) {
        Ok((out, 0)) => (out, Ok(())),
        Ok((out, n)) => (
            out,
            Err(Error::CheckFailed(format!(
                "{}: {n} false onset{} (a minimum past the upper end)",
                cmd.dir.display(),
                if n == 1 { "" } else { "s" }
            ))),
        ),
        Err(e) => (String::new(), Err(e)),
    }
}

/// Check the run's events: the report, and how many false onsets it found.
pub(crate) fn check(cmd: &VerifyEventsArgs) -> Result<(String, usize)> {
    if !(cmd.past > 0.0 && cmd.past.is_finite()) {
        return Err(Error::InvalidArgument(format!("--past {} must be a positive number", cmd.past)));
    }
    if cmd.steps == 0 {
        return Err(Error::InvalidArgument("--steps must be at least 1".into()));
    }
    let (control, tol) = read_settings(&cmd.dir.join("run.toml"))?;
    let events_path = cmd.dir.join(crate::rundir::EVENTS_FILE);
    let events = crate::rundir::read_events(&events_path)?;
    let mut checks = Vec::new();
    for (index, e) in events.iter().enumerate() {
        if e.files.state.is_empty() {
            continue;
        }
        if !e.analysis.bracketing.bracket.iter().all(|c| c.is_finite()) {
            return Err(Error::in_file(
                &events_path,
                format!("event {index}: `bracket` is missing or not two numbers"),
            ));
        }
        checks.push(check_event(cmd, index, e, control, tol)?);
    }
    let false_onsets = checks.iter().filter(|c| c.minimum_past_upper_end).count();
    if cmd.json {
        let v = serde_json::json!({ "events": checks, "false_onsets": false_onsets });
        return Ok((serde_json::to_string_pretty(&v).expect("serializes") + "\n", false_onsets));
    }
    Ok((format_table(cmd, &checks, false_onsets), false_onsets))
}

/// The control and the force tolerance of a run's `run.toml`. Only these two are read, so runs
/// of earlier formats can be checked too.
fn read_settings(settings_path: &Path) -> Result<(Control, f64)> {
    let text = std::fs::read_to_string(settings_path).map_err(|e| Error::io(settings_path, e))?;
    let table: toml::Table =
        toml::from_str(&text).map_err(|e| Error::in_file(settings_path, format!("not a TOML file: {e}")))?;
    let control: Control = table
        .get("control")
        .and_then(|v| v.as_str())
        .and_then(|v| toml::Value::String(v.into()).try_into().ok())
        .ok_or_else(|| {
            Error::in_file(settings_path, "key 'control' is missing or not strain_xy, field_x or field_y")
        })?;
    let tol = table
        .get("tol")
        .and_then(|v| v.as_float())
        .filter(|t| *t > 0.0 && t.is_finite())
        .ok_or_else(|| Error::in_file(settings_path, "key 'tol' is missing or not a positive number"))?;
    Ok((control, tol))
}

/// Continue the branch of event `index` from its saved lower end to past its upper end.
fn check_event(
    cmd: &VerifyEventsArgs,
    index: usize,
    e: &EventRecord,
    control: Control,
    tol: f64,
) -> Result<EventCheck> {
    let bracket = e.analysis.bracketing.bracket;
    let lower = read_extxyz(&cmd.dir.join(&e.files.state))?;
    let mut ff = ForceField::new(&lower)?;
    // The ramp's direction: the bracket runs from the last stable value to the first unstable.
    let (width, direction) = ((bracket[1] - bracket[0]).abs(), if bracket[1] < bracket[0] { -1.0 } else { 1.0 });
    let past = cmd.past.max(width);
    let target = bracket[1] + direction * past;
    let continuation =
        continue_branch(&lower, &mut ff, &Solver::default(), control, target, cmd.steps, 0.25 * width, tol)?;
    let by_contact = matches!(e.analysis.verdict.code, Some(VerdictCode::ContactOpening | VerdictCode::ContactClosing));
    let named = e
        .analysis
        .verdict
        .contact_changes
        .first()
        .map(|c| c.pair)
        .filter(|&[i, j]| by_contact && i < lower.n() && j < lower.n());
    let contact = named.map(|pair| {
        let (g0, g1) = (gap(&lower, pair), gap(&continuation.state, pair));
        ContactCheck { pair, gap_at_lower_end: g0, gap_at_last_minimum: g1, confirmed: g1.abs() < g0.abs() }
    });
    Ok(EventCheck {
        contact,
        event: index,
        step: e.analysis.step as u64,
        bracket,
        saddle_node: e.analysis.verdict.saddle_node,
        minimum_past_upper_end: continuation.first_failure.is_none(),
        continuation,
    })
}

/// The report's table: one line per checked event, then the count of false onsets.
fn format_table(cmd: &VerifyEventsArgs, checks: &[EventCheck], false_onsets: usize) -> String {
    let mut out = format!(
        "{}: {} events checked by guarded-Newton continuation to {:e} past the upper end\n\
         event  step  bracket width  last minimum − upper end  λ_min there   saddle_node  verdict\n",
        cmd.dir.display(),
        checks.len(),
        cmd.past
    );
    for c in checks {
        let sn = c.saddle_node.map_or("—".to_string(), |b| b.to_string());
        let contact = c.contact.map_or(String::new(), |k| {
            format!(
                "; contact {}–{}: gap {:.3e} → {:.3e} d ({})",
                k.pair[0],
                k.pair[1],
                k.gap_at_lower_end,
                k.gap_at_last_minimum,
                if k.confirmed { "toward zero: confirmed" } else { "not toward zero: NOT confirmed" }
            )
        });
        out.push_str(&format!(
            "{:5} {:5}  {:13.2e}  {:24.3e}  {:11.3e}   {:11}  {}{contact}\n",
            c.event,
            c.step,
            (c.bracket[1] - c.bracket[0]).abs(),
            (c.continuation.last_minimum - c.bracket[1]) * if c.bracket[1] < c.bracket[0] { -1.0 } else { 1.0 },
            c.continuation.lambda_min,
            sn,
            if c.minimum_past_upper_end { "FALSE ONSET: a minimum past the upper end" } else { "ok" }
        ));
    }
    out.push_str(&format!("{false_onsets} false onsets\n"));
    out
}
