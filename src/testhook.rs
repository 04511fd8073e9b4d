//! Test-only fault injection: named points of a run where the integration tests stop the
//! process with SIGKILL, to check that a run killed there resumes to the same bytes as an
//! uninterrupted one (docs/run-directories.md, "Run directories"), and computations they can make fail, to run
//! the fallbacks of rare failures.
//!
//! With the environment variable `CHARGRAN_TEST_PAUSE_AT=POINT` (or `POINT:STEP`) set, the first
//! thread to reach that point (at that protocol step) prints `chargran: test hook: paused at
//! POINT (step STEP)` on stderr and sleeps until the process is killed; the test waits for that
//! line and then kills the process. Without the variable a point costs one environment lookup.
//! Nothing else reads the variables (this one and `CHARGRAN_TEST_FAIL`, see
//! `forced_failure`), and no user-facing behaviour depends on them.

use std::io::Write;

/// The points (documented for the tests that use them).
pub const POINTS: [&str; 6] =
    ["initial_relaxation", "event_analysis", "event_files", "after_csv_append", "checkpoint", "study_moduli"];

/// Pause forever at `point` (of protocol step `step`) if the test hook asks for it.
pub(crate) fn pause_point(point: &str, step: usize) {
    let Some(want) = std::env::var_os("CHARGRAN_TEST_PAUSE_AT") else { return };
    let want = want.to_string_lossy();
    let hit = match want.split_once(':') {
        Some((p, s)) => p == point && s.parse::<usize>().ok() == Some(step),
        None => want == point,
    };
    if hit {
        let _ = writeln!(std::io::stderr(), "chargran: test hook: paused at {point} (step {step})");
        loop {
            std::thread::sleep(std::time::Duration::from_secs(3600));
        }
    }
}

/// The computations the tests can make fail (`CHARGRAN_TEST_FAIL=NAME`): "davidson", λ_min by
/// Davidson's method on a lagged factorization (`branch::fast_step`), so that its fallback to
/// the point's own factorization runs.
pub(crate) const FAILURES: [&str; 1] = ["davidson"];

/// Whether the test hook asks the computation `name` (one of [`FAILURES`]) to fail: with
/// `CHARGRAN_TEST_FAIL=NAME` set the caller takes the path it takes where that computation
/// fails for real. Without the variable this costs one environment lookup.
pub(crate) fn forced_failure(name: &str) -> bool {
    debug_assert!(FAILURES.contains(&name));
    std::env::var_os("CHARGRAN_TEST_FAIL").is_some_and(|v| v == name)
}

/// Report that a test could not check what it is for (a missing CPU feature or tool), on the
/// process's stderr itself: the test harness captures `eprintln!` of passing tests, so a skip
/// reported that way would look like a pass. Under CI (`CI` set) a missing tool that CI can
/// install is an error instead (`required_in_ci`).
pub fn report_skipped(test: &str, reason: &str, required_in_ci: bool) {
    if required_in_ci && std::env::var_os("CI").is_some() {
        panic!("{test}: {reason}, and CI must provide it (.ci/run installs it)");
    }
    let _ = writeln!(std::io::stderr(), "test {test} SKIPPED: {reason}");
}
