//! The command line as a user meets it: distinct exit codes for each kind of failure
//! (docs/commands.md, "Exit codes"), a closed or full stdout, `--threads` on every command, figures
//! without system fonts, negative numbers after flags, outputs checked before work and never
//! the input, outputs written through symlinks and into special files, `--max-iter` bounding
//! the whole relaxation, and `inspect --modes` beyond 2N − 2.

mod common;

use chargran::error::{EXIT_INPUT, EXIT_IO, EXIT_NO_STABLE_STATE, EXIT_USAGE};
use common::{bin, run_fail, run_ok, small_fixture, tmp};
use std::path::Path;
use std::process::Stdio;

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn a_closed_pipe_or_a_full_stdout_is_an_io_error_not_a_panic() {
    let f = small_fixture();
    // `inspect … | true`: the reader is gone before the first write.
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader);
    let out = bin().args(["inspect", s(&f)]).stdout(writer).stderr(Stdio::piped()).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(EXIT_IO as i32), "closed pipe: {err}");
    assert!(!err.contains("panicked"), "{err}");
    // stdout on a full disk.
    let full = std::fs::OpenOptions::new().write(true).open("/dev/full").unwrap();
    let out = bin().args(["inspect", s(&f), "--json"]).stdout(full).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(EXIT_IO as i32), "/dev/full: {err}");
    assert!(err.contains("standard output") && err.contains("No space left"), "{err}");
}

#[test]
fn each_kind_of_failure_exits_with_its_own_documented_code() {
    let f = small_fixture();
    let d = tmp("codes");
    let bad = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/bad/alpha_huge.xyz");
    // Bad usage.
    let (code, err) = run_fail(&["shear", s(&f), "--out", s(&d), "--steps", "0"]);
    assert!(code == EXIT_USAGE as i32 && err.contains("--steps"), "{code}: {err}");
    // A ramp that would leave the range where f64 results are meaningful (it hung in its
    // relaxations before).
    let (code, err) = run_fail(&["field", s(&f), "--out", s(&d), "--de", "1e300", "--steps", "2"]);
    assert!(code == EXIT_USAGE as i32 && err.contains("|E| ≤ 1e6"), "{code}: {err}");
    let (code, err) = run_fail(&["shear", s(&f), "--out", s(&f), "--steps", "1"]);
    assert!(code == EXIT_USAGE as i32 && err.contains("is not a directory"), "{code}: {err}");
    assert!(!d.exists());
    // Bad input.
    let (code, err) = run_fail(&["inspect", s(&bad)]);
    assert!(code == EXIT_INPUT as i32 && err.contains("alpha_huge.xyz:2"), "{code}: {err}");
    // I/O: a missing file.
    let (code, err) = run_fail(&["inspect", "/nonexistent/config.xyz"]);
    assert!(code == EXIT_IO as i32 && err.contains("no such file"), "{code}: {err}");
    // No stable state (physics): the minimizer's budget is spent.
    let unrelaxed = unrelaxed_input("codes-unrelaxed");
    let (code, err) = run_fail(&["relax", s(&unrelaxed), "-o", s(&tmp("codes-out.xyz")), "--max-iter", "2"]);
    assert!(code == EXIT_NO_STABLE_STATE as i32 && err.contains("--max-iter 2"), "{code}: {err}");
    let _ = std::fs::remove_file(&unrelaxed);
}

/// The small packing sheared affinely by 2 % and not relaxed.
fn unrelaxed_input(name: &str) -> std::path::PathBuf {
    let mut state = chargran::io::read_extxyz(&small_fixture()).unwrap();
    chargran::control::Control::StrainXy.apply(&mut state, 0.02);
    let path = tmp(&format!("{name}.xyz"));
    chargran::io::write_extxyz(&path, &state).unwrap();
    path
}

#[test]
fn max_iter_bounds_the_whole_relaxation() {
    let input = unrelaxed_input("maxiter");
    let out = tmp("maxiter-out.xyz");
    for cap in [1usize, 3] {
        let o =
            bin().args(["relax", s(&input), "-o", s(&out), "--max-iter", &cap.to_string(), "--json"]).output().unwrap();
        assert_eq!(o.status.code(), Some(EXIT_NO_STABLE_STATE as i32), "{}", String::from_utf8_lossy(&o.stderr));
        let report: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        let its = report["iterations"].as_u64().unwrap() as usize;
        assert!(its <= cap, "--max-iter {cap}: {its} iterations ({})", report["path"]);
        assert_eq!(report["converged"], false);
    }
    // Without the cap the same input relaxes, in more iterations than the caps allowed.
    let o = run_ok(&["relax", s(&input), "-o", s(&out), "--json"]);
    let report: serde_json::Value = serde_json::from_str(&o).unwrap();
    assert!(report["iterations"].as_u64().unwrap() > 3, "{report}");
    let _ = std::fs::remove_file(&input);
    let _ = std::fs::remove_file(&out);
}

#[test]
fn every_command_takes_threads() {
    let f = small_fixture();
    let d = tmp("threads");
    std::fs::create_dir_all(&d).unwrap();
    let fs = s(&f);
    let o = d.join("o.xyz");
    let runs = [d.join("shear"), d.join("field")];
    let lammps = d.join("lammps");
    let commands: Vec<Vec<&str>> = vec![
        vec!["inspect", fs, "--threads", "1"],
        vec!["relax", fs, "-o", s(&o), "--threads", "1"],
        vec!["shear", fs, "--out", s(&runs[0]), "--steps", "1", "--quiet", "--threads", "1"],
        vec!["field", fs, "--out", s(&runs[1]), "--steps", "1", "--quiet", "--threads", "1"],
        vec!["bench", "forces", fs, "--repeat", "1", "--threads", "1"],
        vec!["bench", "hessian", fs, "--repeat", "1", "--threads", "1"],
        vec!["bench", "relax", fs, "--repeat", "1", "--skip-fire", "--threads", "1"],
        vec!["export", fs, "--lammps", s(&lammps), "--threads", "1"],
        vec!["plot", s(&runs[0]), "--threads", "1"],
    ];
    for args in commands {
        run_ok(&args);
    }
    let report: serde_json::Value =
        serde_json::from_str(&run_ok(&["bench", "forces", fs, "--repeat", "1", "--json", "--threads", "1"])).unwrap();
    assert_eq!(report["threads"], 1);
    let toml = std::fs::read_to_string(runs[0].join("run.toml")).unwrap();
    assert!(toml.contains("threads = 1"), "{toml}");
    let (code, err) = run_fail(&["inspect", fs, "--threads", "0"]);
    assert!(code == EXIT_USAGE as i32 && err.contains("--threads must be at least 1"), "{err}");
    let (code, err) = run_fail(&["inspect", fs, "--threads", "100000"]);
    assert!(code == EXIT_USAGE as i32 && err.contains("--threads 100000: at most"), "{err}");
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn bench_hessian_analysis_only_predicts_the_factor_a_factorization_stores() {
    // The symbolic analysis alone (no factorization) must report the factor that the sparse
    // route then allocates and fills for the same state.
    let f = small_fixture();
    let fs = s(&f);
    let json = |args: &[&str]| -> serde_json::Value { serde_json::from_str(&run_ok(args)).unwrap() };
    let size = json(&["bench", "hessian", fs, "--analysis-only", "--repeat", "1", "--json"]);
    let full = json(&["bench", "hessian", fs, "--linear-algebra", "sparse", "--repeat", "1", "--json"]);
    let factorized = &full["sparse"];
    assert_eq!(size["n"], full["n"]);
    assert_eq!(size["nnz_operator"], factorized["nnz_operator"], "{size} against {factorized}");
    assert_eq!(size["nnz_factor"], factorized["nnz_factor"], "{size} against {factorized}");
    let nnz = size["nnz_factor"].as_f64().unwrap();
    assert!(nnz > 0.0 && (size["factor_mb"].as_f64().unwrap() - 8.0 * nnz / 1e6).abs() < 1e-9, "{size}");
    let (code, err) = run_fail(&["bench", "hessian", fs, "--analysis-only", "--linear-algebra", "dense"]);
    assert!(code == EXIT_USAGE as i32 && err.contains("--analysis-only") && err.contains("dense"), "{err}");
}

#[test]
fn prepare_draws_its_picture_without_system_fonts_or_skips_it() {
    let d = tmp("fonts");
    std::fs::create_dir_all(&d).unwrap();
    let args = |out: &str| -> Vec<String> {
        ["prepare", "--n", "200", "--l-in", "24", "--rc", "6", "--seed", "5", "--quiet", "-o"]
            .iter()
            .map(|x| x.to_string())
            .chain([d.join(out).to_str().unwrap().to_string()])
            .collect()
    };
    // A fontconfig that knows no fonts (a valid configuration with no font directory), as on a
    // machine without fonts: text comes from the embedded DejaVu Sans.
    let conf = d.join("no-fonts.conf");
    std::fs::write(&conf, "<?xml version=\"1.0\"?>\n<fontconfig></fontconfig>\n").unwrap();
    let o = bin().args(args("p.xyz")).env("FONTCONFIG_FILE", &conf).env("HOME", &d).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let png = std::fs::read(d.join("p.png")).unwrap();
    assert!(png.starts_with(b"\x89PNG") && png.len() > 10_000);
    let mut no_picture = args("q.xyz");
    no_picture.push("--no-picture".into());
    let o = bin().args(&no_picture).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(d.join("q.xyz").exists() && !d.join("q.png").exists());
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn negative_numbers_after_flags_are_values_with_a_correct_message() {
    let f = small_fixture();
    let d = tmp("negative");
    let (code, err) = run_fail(&["shear", s(&f), "--out", s(&d), "--steps", "2", "--dgamma", "-1e-4"]);
    assert!(code == EXIT_USAGE as i32 && err.contains("--dgamma -0.0001: the step must be a positive number"), "{err}");
    // A target below the input's strain shears back; one within half a step of it is a ramp of
    // no step, refused naming both options.
    let (code, err) = run_fail(&["shear", s(&f), "--out", s(&d), "--to-strain", "-0.00004"]);
    assert!(code == EXIT_USAGE as i32 && err.contains("--to-strain -0.00004 with --dgamma 0.0001"), "{err}");
    assert!(err.contains("no step"), "{err}");
    let (code, err) = run_fail(&["prepare", "--phi", "-0.5", "-o", s(&d.join("x.xyz"))]);
    assert!(code == EXIT_USAGE as i32 && err.contains("--phi -0.5"), "{err}");
    assert!(!d.exists(), "a refused run created its directory");
}

#[test]
fn outputs_are_checked_before_work_and_may_not_be_the_input() {
    let d = tmp("outputs");
    std::fs::create_dir_all(&d).unwrap();
    let input = d.join("in.xyz");
    std::fs::copy(small_fixture(), &input).unwrap();
    let original = std::fs::read(&input).unwrap();
    for args in [
        vec!["inspect", s(&input), "--forces", s(&input)],
        vec!["inspect", s(&input), "--hessian", s(&d.join("./in.xyz"))],
        vec!["inspect", s(&input), "--forces", s(&d.join("f.npy")), "--eigvecs", s(&d.join("f.npy"))],
        vec!["relax", s(&input), "-o", s(&input)],
    ] {
        let (code, err) = run_fail(&args);
        assert!(code == EXIT_USAGE as i32 && err.contains("are the same file"), "{args:?}: {err}");
    }
    assert_eq!(std::fs::read(&input).unwrap(), original, "the input was overwritten");
    // A directory that does not exist is reported before the work, naming it.
    let missing = d.join("no/such/dir/out.xyz");
    let (code, err) = run_fail(&["relax", s(&input), "-o", s(&missing)]);
    assert!(code == EXIT_IO as i32 && err.contains("no/such/dir") && err.contains("does not exist"), "{err}");
    let (_, err) = run_fail(&["inspect", s(&input), "--hessian", s(&missing)]);
    assert!(err.contains("does not exist"), "{err}");
    let (_, err) = run_fail(&["prepare", "--n", "200", "--rc", "6", "--l-in", "24", "-o", s(&missing)]);
    assert!(err.contains("does not exist"), "{err}");
    // --modes beyond the 2N − 2 modes of the translation complement.
    let (code, err) = run_fail(&["inspect", s(&input), "--modes", "399"]);
    assert!(code == EXIT_USAGE as i32 && err.contains("2N − 2 = 398 modes"), "{err}");
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn outputs_are_written_through_symlinks_and_into_special_files() {
    use std::os::unix::fs::FileTypeExt;
    let d = tmp("special");
    std::fs::create_dir_all(&d).unwrap();
    let f = small_fixture();
    // A symlink stays a link; its target gets the configuration.
    let target = d.join("target.xyz");
    std::fs::write(&target, "old").unwrap();
    let link = d.join("link.xyz");
    std::os::unix::fs::symlink(&target, &link).unwrap();
    run_ok(&["relax", s(&f), "-o", s(&link)]);
    assert!(std::fs::symlink_metadata(&link).unwrap().file_type().is_symlink(), "the symlink was replaced");
    assert!(chargran::io::read_extxyz(&target).is_ok());
    // A FIFO stays a FIFO; a reader gets the configuration through it.
    let fifo = d.join("pipe.xyz");
    assert!(std::process::Command::new("mkfifo").arg(&fifo).status().unwrap().success());
    let reader = {
        let fifo = fifo.clone();
        std::thread::spawn(move || std::fs::read_to_string(fifo).unwrap())
    };
    run_ok(&["relax", s(&f), "-o", s(&fifo)]);
    assert!(std::fs::metadata(&fifo).unwrap().file_type().is_fifo(), "the FIFO was replaced by a regular file");
    let text = reader.join().unwrap();
    assert!(text.starts_with("200\n"), "{}", &text[..text.len().min(80)]);
    // A character device stays one.
    run_ok(&["inspect", s(&f), "--forces", "/dev/null"]);
    assert!(std::fs::metadata("/dev/null").unwrap().file_type().is_char_device());
    let _ = std::fs::remove_dir_all(&d);
}

/// `chargran ARGS` must refuse with `code` within a few seconds, naming `option` and without a
/// panic.
fn refused_promptly(args: &[&str], code: u8, option: &str) -> String {
    let t = std::time::Instant::now();
    let (got, err) = run_fail(args);
    assert_eq!(got, code as i32, "{args:?}: {err}");
    assert!(err.contains(option) && !err.contains("panicked"), "{args:?}: {err}");
    assert!(t.elapsed() < std::time::Duration::from_secs(10), "{args:?} took {:?}", t.elapsed());
    err
}

#[test]
fn counts_and_steps_beyond_what_fits_are_refused_naming_the_option() {
    let f = small_fixture();
    let d = tmp("huge-counts");
    // A snapshot interval run.toml cannot record (it panicked there).
    refused_promptly(
        &["shear", s(&f), "--out", s(&d), "--steps", "2", "--save-every", "18446744073709551615"],
        EXIT_USAGE,
        "--save-every",
    );
    assert!(!d.exists());
    // Repetitions whose timings would not fit in memory (a capacity overflow, an 800 GB allocation).
    for n in ["18446744073709551615", "100000000000"] {
        refused_promptly(&["bench", "forces", s(&f), "--repeat", n], EXIT_USAGE, "--repeat");
        refused_promptly(&["bench", "hessian", s(&f), "--repeat", n], EXIT_USAGE, "--repeat");
        refused_promptly(&["bench", "relax", s(&f), "--repeat", n], EXIT_USAGE, "--repeat");
    }
    // A step that is no number (a panic) or leaves |γ| ≤ 100 (no answer): checked as shear checks it.
    refused_promptly(&["bench", "relax", s(&f), "--dgamma", "nan"], EXIT_USAGE, "--dgamma");
    let err = refused_promptly(&["bench", "relax", s(&f), "--dgamma", "1e10"], EXIT_USAGE, "--dgamma");
    assert!(err.contains("|γ| ≤ 100"), "{err}");
    refused_promptly(&["bench", "relax", s(&f), "--dgamma", "-1e-4"], EXIT_USAGE, "--dgamma");
    refused_promptly(&["bench", "relax", s(&f), "--tol", "1e300"], EXIT_USAGE, "--tol");
    // A force tolerance any state meets.
    refused_promptly(&["shear", s(&f), "--out", s(&d), "--steps", "2", "--tol", "1e300"], EXIT_USAGE, "--tol");
    refused_promptly(&["relax", s(&f), "-o", s(&tmp("huge-tol.xyz")), "--tol", "0.5"], EXIT_USAGE, "--tol");
}

#[test]
fn inspect_gives_every_mode_up_to_2n_minus_2() {
    // N = 100: Lanczos did not converge from K = 130 on (exit 5); the dense decomposition takes
    // the large shares of 2N.
    let packing = tmp("modes-n100.xyz");
    run_ok(&["prepare", "--n", "100", "--rc", "5", "--seed", "3", "-o", s(&packing), "--no-picture", "--quiet"]);
    let modes = |k: usize| -> Vec<f64> {
        let out = run_ok(&["inspect", s(&packing), "--json", "--modes", &k.to_string()]);
        let v: serde_json::Value = serde_json::from_str(&out).unwrap();
        v["modes"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect()
    };
    let all = modes(198);
    assert_eq!(all.len(), 198);
    assert!(all[0] > 0.0 && all.windows(2).all(|w| w[0] <= w[1]), "{all:?}");
    // The lowest ones as Lanczos finds them at a small K.
    let lanczos = modes(10);
    for (a, b) in lanczos.iter().zip(&all) {
        assert!((a - b).abs() <= 1e-9 * b.abs(), "Lanczos {a} against dense {b}");
    }
    assert_eq!(modes(130).len(), 130);
    let _ = std::fs::remove_file(&packing);
}

/// The help of `args` (e.g. `["study", "run"]`).
fn help(args: &[&str]) -> String {
    let mut all = args.to_vec();
    all.push("--help");
    run_ok(&all)
}

/// The paragraph of option `option` in a help text: from its line to the next option's.
fn option_help(text: &str, option: &str) -> String {
    let is_option = |l: &str| l.trim_start().starts_with('-');
    let lines: Vec<&str> = text.lines().collect();
    let start = lines
        .iter()
        .position(|l| is_option(l) && l.split([',', ' ', '=']).any(|w| w == option))
        .unwrap_or_else(|| panic!("{option} not in:\n{text}"));
    let end = lines[start + 1..].iter().position(|l| is_option(l)).map_or(lines.len(), |e| start + 1 + e);
    lines[start..end].join("\n")
}

#[test]
fn help_texts_give_units_defaults_as_written_and_no_contradiction() {
    let commands: &[&[&str]] = &[
        &["inspect"],
        &["reproduce"],
        &["prepare"],
        &["shear"],
        &["field"],
        &["relax"],
        &["export"],
        &["verify-events"],
        &["plot"],
        &["study", "run"],
        &["study", "slurm"],
        &["bench", "relax"],
        &["bench", "hessian"],
    ];
    for c in commands {
        let h = help(c);
        // A default such as 1e-10 is shown as written, not as 0.0000000001.
        assert!(!h.contains("0.0000"), "{c:?}: a default in positional notation:\n{h}");
    }
    assert!(option_help(&help(&["relax"]), "--tol").contains("[default: 1e-10]"));
    assert!(option_help(&help(&["prepare"]), "--kn").contains("K_n [q²/d⁴]"));
    assert!(option_help(&help(&["prepare"]), "--rc").contains("[d]"));
    assert!(option_help(&help(&["field"]), "--de").contains("[q/d²]"));
    assert!(option_help(&help(&["shear"]), "--tol").contains("[q²/d²]"));
    // --jobs has one default (1); the cores shared out are the default of --threads.
    let jobs = option_help(&help(&["study", "run"]), "--jobs");
    assert_eq!(jobs.matches("default").count(), 2, "{jobs}");
    assert!(jobs.contains("[default: 1]") && jobs.contains("by default the cores shared out"), "{jobs}");
}

#[test]
fn a_target_within_half_a_step_names_half_the_step() {
    let f = small_fixture();
    let d = tmp("half-step");
    let (code, err) = run_fail(&["shear", s(&f), "--out", s(&d), "--to-strain", "0.00004"]);
    // Half of the default step 1e-4.
    assert!(code == EXIT_USAGE as i32 && err.contains("within half a step (5e-5, half the step 0.0001)"), "{err}");
    assert!(!d.exists());
}

#[test]
fn inspect_of_a_directory_says_what_to_pass_and_a_finished_run_resumes_to_say_so() {
    let d = tmp("inspect-dir");
    std::fs::create_dir_all(&d).unwrap();
    let (code, err) = run_fail(&["inspect", s(&d)]);
    assert!(code == EXIT_USAGE as i32 && err.contains("is a directory: pass a state file"), "{err}");
    assert!(!err.contains("os error"), "{err}");
    let run = d.join("run");
    run_ok(&["shear", s(&small_fixture()), "--out", s(&run), "--steps", "2", "--quiet"]);
    let (code, err) = run_fail(&["inspect", s(&run)]);
    assert!(code == EXIT_USAGE as i32 && err.contains("is a run directory"), "{err}");
    assert!(err.contains(s(&run.join("final.xyz"))) && err.contains(s(&run.join("input.xyz"))), "{err}");
    // The state it names is one inspect reads.
    run_ok(&["inspect", s(&run.join("final.xyz"))]);
    // A resume of the finished run runs no step: it says the run is finished, with no NaN times.
    let out = run_ok(&["shear", "--resume", s(&run), "--quiet"]);
    assert!(out.contains("2 steps") && out.contains("the run is finished"), "{out}");
    assert!(!out.contains("NaN"), "{out}");
    let _ = std::fs::remove_dir_all(&d);
}

/// The first number of the line of `text` that starts with `label`.
fn row_value(text: &str, label: &str) -> f64 {
    let line = text.lines().find(|l| l.starts_with(label)).unwrap_or_else(|| panic!("no row {label}:\n{text}"));
    line[label.len()..].split_whitespace().next().unwrap().parse().unwrap()
}

#[test]
fn inspect_numeric_without_json_is_a_text_table_of_the_json_values() {
    let f = small_fixture();
    let text = run_ok(&["inspect", s(&f), "--moduli", "--numeric"]);
    assert!(!text.contains('{') && !text.contains('"'), "raw JSON in the text table:\n{text}");
    let json: serde_json::Value =
        serde_json::from_str(&run_ok(&["inspect", s(&f), "--moduli", "--numeric", "--json"])).unwrap();
    let nm = &json["numeric"];
    let table = &text[text.find("numeric moduli").expect("the numeric section")..];
    for (label, key) in
        [("μ = dσ^xy/dγ", "shear_modulus"), ("μ_Born", "born_shear"), ("e = dσ^xy/dE^x", "electrostriction")]
    {
        let (shown, value) = (row_value(table, label), nm[key].as_f64().unwrap());
        // The table prints 11 significant digits.
        assert!((shown - value).abs() <= 1e-10 * value.abs(), "{label}: {shown} against {value}");
    }
    assert!(
        (row_value(table, "χ^yx") - nm["chi"]["yx"].as_f64().unwrap()).abs()
            <= 1e-10 * nm["chi"]["yx"].as_f64().unwrap().abs()
    );
    assert!(table.contains("Maxwell (numeric)") && table.contains("δγ ="), "{table}");
}
