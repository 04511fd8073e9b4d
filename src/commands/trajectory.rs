//! `chargran trajectory RUN_DIR -o traj.xyz [--json]`: the run's snapshots as one multi-frame
//! extended XYZ that OVITO plays as an animation (`rundir::trajectory` defines the frames and
//! their header keys; docs/run-directories.md, "Trajectories").

use crate::rundir::{write_trajectory, Trajectory};
use crate::Result;
use std::path::PathBuf;

/// Write a run directory's snapshots as one multi-frame extended XYZ (OVITO, ASE), each frame's
/// header with its step, strain, field, energy and event flag.
#[derive(Debug, Clone, clap::Args)]
pub struct TrajectoryArgs {
    /// The run directory of `shear` or `field` (its snapshots/step_NNNNNN.xyz, from --save-every).
    pub run_dir: PathBuf,
    /// Output file: one frame per snapshot, in step order (replaced atomically).
    #[arg(short = 'o', long = "output", value_name = "TRAJ.xyz")]
    pub output: PathBuf,
    /// Print the summary as one JSON object (steps, left_out, n).
    #[arg(long)]
    pub json: bool,
}

/// The summary `trajectory` prints.
fn format_report(cmd: &TrajectoryArgs, t: &Trajectory) -> String {
    let (first, last) = (t.steps.first().copied().unwrap_or(0), t.steps.last().copied().unwrap_or(0));
    let mut s = format!(
        "wrote {}: {} frame(s) of N = {}, steps {first} to {last}, from {}\n",
        cmd.output.display(),
        t.steps.len(),
        t.n,
        cmd.run_dir.display()
    );
    if !t.left_out.is_empty() {
        s.push_str(&format!(
            "left out {} snapshot(s) whose step has no row in steps.csv yet (steps {:?}): the run was stopped mid-step\n",
            t.left_out.len(),
            t.left_out
        ));
    }
    s
}

/// Run `trajectory`; returns what it prints.
pub fn run(cmd: &TrajectoryArgs) -> Result<String> {
    let written = write_trajectory(&cmd.run_dir, &cmd.output, "-o")?;
    Ok(if cmd.json {
        serde_json::to_string(&written).expect("summary serializes") + "\n"
    } else {
        format_report(cmd, &written)
    })
}
