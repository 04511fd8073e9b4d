//! `chargran study slurm STUDY.toml --out DIR [--submit]`: a Slurm job array of a study's units.

use crate::study::{self, slurm as slurm_script, slurm::SlurmOptions};
use crate::{Error, Result};
use std::path::PathBuf;

/// Write DIR/slurm/array.sbatch, a job array with one task per unit; --submit calls sbatch.
#[derive(Debug, Clone, clap::Args)]
pub(crate) struct SlurmArgs {
    /// The study file (TOML).
    pub study: PathBuf,
    /// The study directory (on a file system the compute nodes share).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Submit the array with sbatch and record the job id in DIR/slurm/job_id.
    #[arg(long)]
    pub submit: bool,
    /// Slurm partition.
    #[arg(long)]
    pub partition: Option<String>,
    /// Time limit of a task (Slurm's format, e.g. 4:00:00).
    #[arg(long)]
    pub time: Option<String>,
    /// CPUs (and threads) per task.
    #[arg(long = "cpus-per-task", default_value_t = 1)]
    pub cpus_per_task: usize,
    /// Memory per task (e.g. 2G).
    #[arg(long)]
    pub mem: Option<String>,
    /// Most tasks running at once (the array's %K).
    #[arg(long = "max-running")]
    pub max_running: Option<usize>,
    /// Accept an edited study file: add its new units, keep the finished ones.
    #[arg(long)]
    pub allow_changed: bool,
}

/// Run `study slurm`; returns what it prints.
pub(crate) fn run(cmd: &SlurmArgs) -> Result<String> {
    let file = study::read_study(&cmd.study)?;
    let resolved = study::open_study(&file, &cmd.out, cmd.allow_changed)?;
    let dir = std::fs::canonicalize(&cmd.out).map_err(|e| Error::io(&cmd.out, e))?;
    let options = SlurmOptions {
        partition: cmd.partition.clone(),
        time: cmd.time.clone(),
        cpus_per_task: cmd.cpus_per_task,
        mem: cmd.mem.clone(),
        max_running: cmd.max_running,
        program: std::env::current_exe().map_err(|e| Error::io("the program's path", e))?,
    };
    let script = slurm_script::write_array_script(&dir, &resolved, &options)?;
    let mut out = format!("wrote {} ({} array tasks)\n", script.display(), resolved.unit.len());
    if cmd.submit {
        let id = slurm_script::submit(&dir)?;
        out += &format!("submitted job {id} (recorded in {})\n", slurm_script::job_id_path(&dir).display());
    } else {
        out += &format!("submit it with: sbatch {}\n", script.display());
    }
    Ok(out)
}
