//! The plan of `reproduce` as data: the runs of the paper, their parameters, and what each
//! starts from. A run that starts from another's final state depends on it; the scheduler
//! ([`super::schedule`]) runs each chain of dependent runs in order and the chains side by side.

use crate::control::Control;
use crate::report::figures::PaperRun;
use crate::{Error, Result};
use serde::{Deserialize, Serialize};

/// What a run starts from.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Start {
    /// The prepared packing (`packing.xyz`).
    Packing,
    /// The final state (`final.xyz`) of the run of that name.
    FinalStateOf(String),
}

/// A table of the paper measured at snapshots of a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TableKind {
    /// Table 1: χ^xx = dP^x/dE^x at the fields of [`super::tables::TABLE1_FIELDS`].
    Polarizability,
    /// Table 2 and the Maxwell relation at the strains of [`super::tables::TABLE2_STRAINS`].
    Piezoelectric,
}

/// How a run's events appear in `report.md` and in the summary line.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct EventSection {
    /// The heading of its section of "Plastic events", e.g. "shear (E = 0)".
    pub heading: String,
    /// Its name in the summary line, e.g. "shear".
    pub label: String,
}

/// One run of the plan: a ramp of `control` from the state it starts from to `to`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunPlan {
    /// The run's name: its directory under `runs/`.
    pub name: String,
    /// The control parameter ramped.
    pub control: Control,
    /// The control increment per step.
    pub step: f64,
    /// The control value the run ends at.
    pub to: f64,
    /// What it starts from.
    pub from: Start,
    /// Analyse only the first this many events (0: all).
    #[serde(default)]
    pub analyse_first: usize,
    /// The table measured at its snapshots.
    #[serde(default)]
    pub table: Option<TableKind>,
    /// The paper figures drawn from it.
    #[serde(default)]
    pub figures: Option<PaperRun>,
    /// Its section of the report's event tables.
    #[serde(default)]
    pub events: Option<EventSection>,
}

impl RunPlan {
    /// Steps from a start at control value 0 (the packing's γ and E): the size of the run used
    /// to schedule the longest chains first.
    pub fn nominal_steps(&self) -> f64 {
        (self.to / self.step).abs()
    }
}

/// A list of runs with their parameters and dependencies.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Study {
    /// The packing the runs start from (`reproduce --seed` replaces its seed).
    pub packing: crate::study::PackingParams,
    /// The runs, in the order the report lists them.
    pub runs: Vec<RunPlan>,
}

impl Study {
    /// The paper's runs, from the bundled study file `paper` (`quick`: `paper-quick`,
    /// shortened ranges, one analysed event per run): shear at E = 0; the field ramp at γ = 0;
    /// the field raised to 0.5, then shear under it.
    pub fn paper(quick: bool) -> Study {
        let file = crate::study::examples::read_example(if quick { "paper-quick" } else { "paper" })
            .expect("the bundled paper study reads (tested)");
        Study::of_paper_file(&file).expect("the bundled paper study is a plan of the paper (tested)")
    }

    /// The plan of a study file that describes the paper's runs: one packing (no list), and
    /// chains whose protocols are named (or single, named by their chain) `shear`, `field`,
    /// `field05`, `shear_field`, …. The paper-specific parts of `reproduce` attach by name: the
    /// figures and event sections to `shear`, `field` and `shear_field`, Table 1 to `field`
    /// and Table 2 to `shear_field`, measured at the protocol's `moduli_at` (which must be the
    /// table's values).
    pub fn of_paper_file(file: &crate::study::StudyFile) -> Result<Study> {
        let path = file.path.display();
        let bad = |m: String| Error::InvalidArgument(format!("{path}: not a plan of the paper's runs: {m}"));
        let units = crate::study::expand(file)?;
        if units.len() != file.chains.len() {
            return Err(bad("one packing and one value per key are needed (no lists)".into()));
        }
        let packing = units[0].packing.clone();
        let mut runs = Vec::new();
        for (chain, unit) in file.chains.iter().zip(&units) {
            let mut previous: Option<String> = None;
            for (k, p) in unit.protocol.iter().enumerate() {
                let name = match (&p.name, &chain.name) {
                    (Some(n), _) => n.clone(),
                    (None, Some(c)) if unit.protocol.len() == 1 => c.clone(),
                    _ => return Err(bad(format!("{}: name the protocol (`name = ...`)", chain.protocol[k].key))),
                };
                if p.field.is_some() {
                    return Err(bad(format!("{}: `field` is not part of the paper's runs", chain.protocol[k].key)));
                }
                let moduli_at = p.moduli_at(&file.analysis).to_vec();
                let (table, figures, events) = match name.as_str() {
                    "shear" => (None, Some(PaperRun::Shear), Some(("shear (E = 0)", "shear"))),
                    "field" => {
                        (Some(TableKind::Polarizability), Some(PaperRun::Field), Some(("field (γ = 0)", "field")))
                    }
                    "shear_field" => (
                        Some(TableKind::Piezoelectric),
                        Some(PaperRun::ShearUnderField),
                        Some(("shear at E^x = 0.5", "shear under field")),
                    ),
                    _ => (None, None, None),
                };
                let expected: &[f64] = match table {
                    Some(TableKind::Polarizability) => &super::tables::TABLE1_FIELDS,
                    Some(TableKind::Piezoelectric) => &super::tables::TABLE2_STRAINS,
                    None => &[],
                };
                if moduli_at != expected {
                    return Err(bad(format!(
                        "{}: moduli_at must be {expected:?} (the values of the paper's table it is measured for)",
                        chain.protocol[k].key
                    )));
                }
                runs.push(RunPlan {
                    name: name.clone(),
                    control: p.control(),
                    step: p.step,
                    to: p.to,
                    from: previous.take().map(Start::FinalStateOf).unwrap_or(Start::Packing),
                    analyse_first: file.analysis.analyse_first,
                    table,
                    figures,
                    events: events
                        .map(|(heading, label)| EventSection { heading: heading.into(), label: label.into() }),
                });
                previous = Some(name);
            }
        }
        let study = Study { packing, runs };
        study.check()?;
        Ok(study)
    }

    /// The run named `name`.
    pub fn run(&self, name: &str) -> Option<&RunPlan> {
        self.runs.iter().find(|r| r.name == name)
    }

    /// Whether another run starts from the final state of `run`.
    pub fn is_needed(&self, run: &RunPlan) -> bool {
        self.runs.iter().any(|r| r.from == Start::FinalStateOf(run.name.clone()))
    }

    /// The run measured for a table, if any.
    pub fn table_run(&self, kind: TableKind) -> Option<&RunPlan> {
        self.runs.iter().find(|r| r.table == Some(kind))
    }

    /// Check the plan: names unique and usable as directory names, steps positive, every
    /// dependency a run listed before the one that needs it.
    pub fn check(&self) -> Result<()> {
        for (k, r) in self.runs.iter().enumerate() {
            let bad = |m: String| Err(Error::InvalidArgument(format!("run '{}' of the plan: {m}", r.name)));
            if r.name.is_empty() || !r.name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-') {
                return bad("a name of letters, digits, '_' and '-' is needed (it names a directory)".into());
            }
            if self.runs[..k].iter().any(|q| q.name == r.name) {
                return bad("listed twice".into());
            }
            if !(r.step.is_finite() && r.step > 0.0 && r.to.is_finite()) {
                return bad(format!("step {:?} must be positive and the end {:?} finite", r.step, r.to));
            }
            if let Start::FinalStateOf(parent) = &r.from {
                if !self.runs[..k].iter().any(|q| &q.name == parent) {
                    return bad(format!("starts from '{parent}', which is not a run listed before it"));
                }
            }
        }
        Ok(())
    }

    /// The chains of dependent runs: each starts with a run from the packing and goes on with
    /// the runs that start from the final state of the one before, in plan order. Chains are
    /// listed longest first (by [`RunPlan::nominal_steps`]), so that a scheduler with fewer
    /// workers than chains starts the longest ones first.
    pub fn chains(&self) -> Vec<Vec<&RunPlan>> {
        let mut chains: Vec<Vec<&RunPlan>> = Vec::new();
        for r in &self.runs {
            match &r.from {
                Start::Packing => chains.push(vec![r]),
                Start::FinalStateOf(parent) => {
                    let chain = chains.iter_mut().find(|c| c.iter().any(|q| &q.name == parent));
                    chain.expect("checked: the parent is listed before").push(r);
                }
            }
        }
        let size = |c: &Vec<&RunPlan>| c.iter().map(|r| r.nominal_steps()).sum::<f64>();
        chains.sort_by(|a, b| size(b).total_cmp(&size(a)));
        chains
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_paper_plan_is_consistent_data() {
        for quick in [false, true] {
            let study = Study::paper(quick);
            study.check().unwrap();
            // As data: written and read back unchanged.
            let text = serde_json::to_string(&study).unwrap();
            assert_eq!(serde_json::from_str::<Study>(&text).unwrap(), study);
            // Three chains; the one of two runs has its dependency first.
            let chains = study.chains();
            assert_eq!(chains.len(), 3);
            let pair = chains.iter().find(|c| c.len() == 2).unwrap();
            assert_eq!(pair[1].from, Start::FinalStateOf(pair[0].name.clone()));
            assert!(study.is_needed(pair[0]) && !study.is_needed(pair[1]));
            let sizes: Vec<f64> = chains.iter().map(|c| c.iter().map(|r| r.nominal_steps()).sum()).collect();
            assert!(sizes.windows(2).all(|w| w[0] >= w[1]), "{sizes:?}");
        }
    }

    #[test]
    fn the_bundled_paper_files_hold_the_papers_runs() {
        // The paper's protocols (Sec. 3): Δγ = 1e-4 to γ = 0.1; ΔE = 0.01 to E^x = 28; E^x to
        // 0.5 then the same shear; and the quick variant's shortened ranges.
        for (quick, (shear_step, shear_to, field_step, field_to, field05_step)) in
            [(false, (1e-4, 0.1, 0.01, 28.0, 0.01)), (true, (2e-4, 0.02, 0.02, 1.0, 0.05))]
        {
            let study = Study::paper(quick);
            let runs: Vec<(&str, Control, f64, f64, Start)> =
                study.runs.iter().map(|r| (r.name.as_str(), r.control, r.step, r.to, r.from.clone())).collect();
            assert_eq!(
                runs,
                vec![
                    ("shear", Control::StrainXy, shear_step, shear_to, Start::Packing),
                    ("field", Control::FieldX, field_step, field_to, Start::Packing),
                    ("field05", Control::FieldX, field05_step, 0.5, Start::Packing),
                    ("shear_field", Control::StrainXy, shear_step, shear_to, Start::FinalStateOf("field05".into())),
                ]
            );
            assert!(study.runs.iter().all(|r| r.analyse_first == usize::from(quick)));
            let tables: Vec<Option<TableKind>> = study.runs.iter().map(|r| r.table).collect();
            assert_eq!(tables, [None, Some(TableKind::Polarizability), None, Some(TableKind::Piezoelectric)]);
            // The packing is `prepare`'s default one (the paper's), whatever the seed.
            let defaults = crate::protocols::prepare::PrepareOptions::default();
            let p = study.packing.prepare_options();
            assert_eq!(
                (p.n, p.phi, p.l_in, p.dphi, p.params.kn, p.params.alpha, p.params.rc),
                (defaults.n, defaults.phi, defaults.l_in, defaults.dphi, 2e4, 0.1, 12.5)
            );
            assert_eq!(
                format!("{p:?}"),
                format!("{:?}", crate::protocols::prepare::PrepareOptions { seed: p.seed, ..defaults })
            );
        }
    }

    #[test]
    fn a_study_file_that_is_not_the_papers_plan_is_refused() {
        let text = crate::study::examples::example("paper").unwrap().text;
        let read = |t: &str| crate::study::parse_study(t, std::path::Path::new("p.toml")).unwrap();
        let swept = read(&text.replace("seeds = 1 ", "seeds = [1, 2] "));
        assert!(Study::of_paper_file(&swept).unwrap_err().to_string().contains("no lists"));
        let moved = read(&text.replace("moduli_at = [0.5, 3.0,", "moduli_at = [0.6, 3.0,"));
        let e = Study::of_paper_file(&moved).unwrap_err().to_string();
        assert!(e.contains("chain[2].protocol[1]") && e.contains("moduli_at"), "{e}");
    }

    #[test]
    fn a_plan_with_a_missing_or_later_dependency_is_refused() {
        let mut study = Study::paper(true);
        let last = study.runs.pop().unwrap();
        study.runs.insert(0, last);
        let e = study.check().unwrap_err().to_string();
        assert!(e.contains("shear_field") && e.contains("field05"), "{e}");
        let mut study = Study::paper(true);
        study.runs[1].name = "shear".into();
        assert!(study.check().unwrap_err().to_string().contains("listed twice"));
    }
}
