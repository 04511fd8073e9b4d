//! `chargran trajectory` (docs/run-directories.md, "Trajectories"): one frame per snapshot in step order, each
//! frame the snapshot's own bytes but for the keys from its row of steps.csv on the info line;
//! every frame reads back (chargran's reader) as the snapshot's state; refused: no run
//! directory, no snapshots, an output path that is a directory or a snapshot.

mod common;

use chargran::error::{EXIT_INPUT, EXIT_USAGE};
use chargran::io::{parse_extxyz, read_extxyz};
use chargran::rundir::read_steps;
use common::{run_fail, run_ok, small_fixture, tmp};
use std::path::Path;

/// A short shear run of the small packing with a snapshot every `save_every` steps.
fn shear(dir: &Path, save_every: usize) {
    let fixture = small_fixture();
    run_ok(&[
        "shear",
        fixture.to_str().unwrap(),
        "--out",
        dir.to_str().unwrap(),
        "--steps",
        "9",
        "--dgamma",
        "2e-3",
        "--save-every",
        &save_every.to_string(),
        "--no-event-analysis",
        "--quiet",
    ]);
}

/// The frames of a multi-frame extended XYZ, each as its text (count line, info line, rows).
fn frames(text: &str) -> Vec<String> {
    let lines: Vec<&str> = text.lines().collect();
    let mut out = Vec::new();
    let mut at = 0;
    while at < lines.len() {
        let n: usize = lines[at].trim().parse().expect("a count line");
        out.push(lines[at..at + n + 2].join("\n") + "\n");
        at += n + 2;
    }
    out
}

#[test]
fn frames_are_the_snapshots_in_step_order_with_their_rows_keys() {
    let dir = tmp("trajectory-run");
    shear(&dir, 3);
    let out = dir.with_extension("xyz");
    let printed = run_ok(&["trajectory", dir.to_str().unwrap(), "-o", out.to_str().unwrap()]);
    assert!(printed.contains("3 frame(s) of N = 200, steps 3 to 9"), "{printed}");
    let steps = read_steps(&dir.join("steps.csv")).unwrap();
    let frames = frames(&std::fs::read_to_string(&out).unwrap());
    assert_eq!(frames.len(), 3);
    for (frame, k) in frames.iter().zip([3usize, 6, 9]) {
        let snapshot_path = dir.join(format!("snapshots/step_{k:06}.xyz"));
        let snapshot = std::fs::read_to_string(&snapshot_path).unwrap();
        let row = &steps.rows()[k];
        assert_eq!(row.step, k);
        let keys = format!(" step={k} energy={:?} event={}", row.energy_total, u8::from(row.event));
        // The snapshot's bytes, the row's keys at the end of the info line.
        let (count, rest) = snapshot.split_once('\n').unwrap();
        let (info, body) = rest.split_once('\n').unwrap();
        assert_eq!(*frame, format!("{count}\n{info}{keys}\n{body}"));
        // Each frame reads as the snapshot's state, bit for bit (the sheared Lattice included).
        let state = parse_extxyz(frame, &out).unwrap();
        let expected = read_extxyz(&snapshot_path).unwrap();
        assert_eq!(state.positions, expected.positions);
        assert_eq!(state.cell.strain_xy.to_bits(), row.strain_xy.to_bits());
        assert!(info.contains(&format!(
            "Lattice=\"{:?} 0.0 0.0 {:?} ",
            state.cell.length,
            row.strain_xy * state.cell.length
        )));
    }
    let json = run_ok(&["trajectory", dir.to_str().unwrap(), "-o", out.to_str().unwrap(), "--json"]);
    assert_eq!(json.trim(), r#"{"steps":[3,6,9],"left_out":[],"n":200}"#);
    let _ = std::fs::remove_dir_all(&dir);
    let _ = std::fs::remove_file(&out);
}

#[test]
fn refuses_what_is_not_a_run_with_snapshots_or_not_a_file() {
    let dir = tmp("trajectory-refused");
    let missing = dir.join("no-such-run");
    let (code, err) = run_fail(&["trajectory", missing.to_str().unwrap(), "-o", "t.xyz"]);
    assert!(code == EXIT_INPUT as i32 && err.contains("no such run directory"), "{err}");
    shear(&dir.join("plain"), 0);
    let plain = dir.join("plain");
    let (code, err) = run_fail(&["trajectory", plain.to_str().unwrap(), "-o", dir.join("t.xyz").to_str().unwrap()]);
    assert!(code == EXIT_INPUT as i32 && err.contains("the run has no snapshots"), "{err}");
    shear(&dir.join("saved"), 3);
    let saved = dir.join("saved");
    let (code, err) = run_fail(&["trajectory", saved.to_str().unwrap(), "-o", dir.to_str().unwrap()]);
    assert!(code == EXIT_USAGE as i32 && err.contains("is a directory, not a file"), "{err}");
    let snapshot = saved.join("snapshots/step_000003.xyz");
    let (code, err) = run_fail(&["trajectory", saved.to_str().unwrap(), "-o", snapshot.to_str().unwrap()]);
    assert!(code == EXIT_USAGE as i32 && err.contains("are the same file"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}
