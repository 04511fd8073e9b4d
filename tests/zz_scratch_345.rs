use chargran::branch::{regular_step, Point};
use chargran::control::Control;
use chargran::events::analyse_event;
use chargran::io::read_extxyz;
use chargran::minimize::{relax, RelaxOptions};
use chargran::observables::ForceField;
#[path = "common/mod.rs"]
mod common;
#[test]
#[ignore]
fn e345() {
    let mut s = read_extxyz(&common::example_path()).unwrap();
    let mut ff = ForceField::new(&s).unwrap();
    let r = relax(&mut s, &mut ff, &RelaxOptions::default(), None).unwrap();
    let mut cur = Point::from_relaxed(s, r, &mut ff).unwrap().unwrap();
    let mut prev = cur.clone();
    let opts = RelaxOptions { max_iter: 50_000, flow_displacement: Some(1.0), ..Default::default() };
    let control = Control::StrainXy;
    for step in [345usize, 395] {
        let mut kept = None;
        let mut cur = cur.clone();
        let mut prev = prev.clone();
        let mut ff = ff.clone();
        for k in 1..=step {
            let delta = k as f64 * 1e-4 - control.value(&cur.state);
            let st = regular_step(&cur, &mut ff, control, delta, &opts, 0.02).unwrap();
            if k == step {
                kept = Some((prev.clone(), cur.clone(), st.point.clone(), delta));
                break;
            }
            prev = std::mem::replace(&mut cur, st.point);
        }
        let (prev, last, after, delta) = kept.unwrap();
        let mut rng = common::Rng(0x5eed_0000 + step as u64);
        let mut variants = vec![("as run".to_string(), last.clone())];
        for k in 0..6 {
            let mut s = last.state.clone();
            for p in &mut s.positions {
                p[0] += 1e-14 * (2.0 * rng.uniform() - 1.0);
                p[1] += 1e-14 * (2.0 * rng.uniform() - 1.0);
            }
            let mut ff_k = ff.clone();
            let r = relax(&mut s, &mut ff_k, &RelaxOptions::default(), None).unwrap();
            variants.push((format!("pert {k}"), Point::from_relaxed(s, r, &mut ff_k).unwrap().unwrap()));
        }
        for (name, l) in variants.iter() {
            let mut ffc = ff.clone();
            let a =
                analyse_event(step, &prev, l, &after, &mut ffc, control, delta, 1e-10, &Default::default()).unwrap();
            println!(
                "=== {name}: bracket {:?} beta {:.4} ± {:.4} lam_lo {:.3e} cons {:.3}",
                a.bracket, a.exponent, a.exponent_error, a.lambda_at_lower_end, a.onset_consistency
            );
            let cp = a.onset;
            let ser: Vec<String> = a
                .lambda_series
                .iter()
                .filter(|p| cp - p[0] < 3e-9)
                .map(|p| format!("{:.2e}:{:.5e}", cp - p[0], p[1]))
                .collect();
            println!("  series {}", ser.join(" "));
        }
    }
}
