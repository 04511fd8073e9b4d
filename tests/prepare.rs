//! The preparation protocol: composition, neutrality, overlaps at the Hertz scale, mechanical
//! stability, reproducibility by seed, and refusal of bad arguments.

use chargran::observables::ForceField;
use chargran::protocols::prepare::{prepare, validate, PrepareOptions};
use chargran::state::{PotentialParams, State};

/// A small but complete run: N = 200 at φ = 0.9 needs R_c < L/2 − skin, so R_c = 6 here.
fn small() -> PrepareOptions {
    PrepareOptions {
        n: 200,
        l_in: 24.0,
        seed: 5,
        params: PotentialParams { rc: 6.0, ..Default::default() },
        ..Default::default()
    }
}

fn max_relative_overlap(state: &State) -> f64 {
    let mut worst = 0.0f64;
    for i in 0..state.n() {
        for j in i + 1..state.n() {
            let (a, b) = (state.positions[i], state.positions[j]);
            let (dx, dy) = state.cell.minimum_image(b[0] - a[0], b[1] - a[1]);
            let contact = 0.5 * (state.diameters[i] + state.diameters[j]);
            worst = worst.max((contact - (dx * dx + dy * dy).sqrt()) / contact);
        }
    }
    worst
}

#[test]
fn prepared_packing_is_neutral_jammed_and_stable() {
    let opts = small();
    let (state, summary) = prepare(&opts, |_, _| {}).unwrap();
    state.validate().unwrap();
    assert_eq!(state.n(), 200);
    assert!((state.packing_fraction() - 0.9).abs() < 1e-12);
    assert_eq!(state.cell.strain_xy, 0.0);
    assert_eq!(state.field, [0.0, 0.0]);
    for p in &state.positions {
        assert!(p[0] >= 0.0 && p[0] < state.cell.length && p[1] >= 0.0 && p[1] < state.cell.length);
    }
    let mut ff = ForceField::new(&state).unwrap();
    let ev = ff.evaluate(&state).unwrap();
    assert!(ev.max_force() <= 1e-10, "max|F| {}", ev.max_force());
    assert!(summary.lambda_min > 0.0);
    assert!(summary.pressure > 0.0);
    // Hertz scale: a typical contact force f ~ p d̄ gives δ ~ (f / (K_n sqrt(R_eff)))^{2/3}.
    let d_mean = 1.2;
    let k = opts.params.kn * (0.25f64 * 1.4 / 2.4 * 2.0).sqrt();
    let delta_typ = (summary.pressure * d_mean / k).powf(2.0 / 3.0) / d_mean;
    let worst = max_relative_overlap(&state);
    assert!(worst > 0.0 && worst < 5.0 * delta_typ, "largest overlap {worst} vs Hertz scale {delta_typ}");
}

#[test]
fn same_seed_same_bytes_other_seed_other_packing() {
    let a = chargran::io::format_extxyz(&prepare(&small(), |_, _| {}).unwrap().0);
    let b = chargran::io::format_extxyz(&prepare(&small(), |_, _| {}).unwrap().0);
    assert_eq!(a, b);
    let c = chargran::io::format_extxyz(&prepare(&PrepareOptions { seed: 6, ..small() }, |_, _| {}).unwrap().0);
    assert_ne!(a, c);
}

#[test]
fn bad_arguments_are_refused_with_the_option_named() {
    let cases: Vec<(PrepareOptions, &str)> = vec![
        (PrepareOptions { n: 1002, ..Default::default() }, "--n 1002"),
        (PrepareOptions { phi: 0.0, ..Default::default() }, "--phi 0"),
        (PrepareOptions { phi: 1.0, ..Default::default() }, "--phi 1"),
        (PrepareOptions { l_in: 40.0, ..Default::default() }, "--l-in 40"),
        (PrepareOptions { n: 100, ..Default::default() }, "too small for the cutoff"),
        (PrepareOptions { dphi: 1e-12, ..Default::default() }, "--dphi 0.000000000001: compressing"),
        (
            PrepareOptions { params: PotentialParams { alpha: 1e300, ..Default::default() }, ..Default::default() },
            "--alpha: keys 'alpha' = 1e300",
        ),
    ];
    for (opts, needle) in cases {
        let e = validate(&opts).unwrap_err().to_string();
        assert!(e.contains(needle), "{e}");
    }
}

#[test]
fn the_default_initial_box_is_accepted_at_every_size_and_is_the_papers_at_n_1000() {
    use chargran::protocols::prepare::{default_l_in, validate};
    assert_eq!(default_l_in(1000), 50.0);
    assert_eq!(PrepareOptions::default().l_in, 50.0);
    for n in [1000, 2000, 4000, 10_000, 100_000, 1_000_000] {
        let opts = PrepareOptions { n, l_in: default_l_in(n), ..Default::default() };
        validate(&opts).unwrap_or_else(|e| panic!("N = {n}: {e}"));
        // The same initial packing fraction (disk area ∝ N over L_in²) at every N.
        let area_per_particle = opts.l_in * opts.l_in / n as f64;
        assert!((area_per_particle - 2.5).abs() < 1e-12, "N = {n}: L_in²/N = {area_per_particle}");
    }
}
