use chargran::branch::Point;
use chargran::control::Control;
use chargran::io::read_extxyz;
use chargran::minimize::{relax, RelaxOptions};
use chargran::observables::ForceField;
#[test]
#[ignore]
fn ghost() {
    for k in 0..16 {
        let mut s =
            read_extxyz(std::path::Path::new(&format!("/tmp/runs/s21b/events/event_{k:03}_state.xyz"))).unwrap();
        let mut ff = ForceField::new(&s).unwrap();
        let r = relax(&mut s, &mut ff, &RelaxOptions::default(), None).unwrap();
        let p = Point::from_relaxed(s, r, &mut ff).unwrap().unwrap();
        let dfdc = Control::StrainXy.force_derivative(&p.state, &p.response.xi);
        let proj: f64 = p.psi_min.iter().zip(&dfdc).map(|(a, b)| a * b).sum();
        let mx = p.psi_min.chunks(2).map(|c| c[0].hypot(c[1])).fold(0.0, f64::max);
        let s = proj.abs() * mx;
        let f = p.evaluation.forces.iter().flat_map(|v| [v[0], v[1]]).collect::<Vec<f64>>();
        let rpsi: f64 = p.psi_min.iter().zip(&f).map(|(a, b)| a * b).sum();
        let maxf = p.evaluation.max_force();
        println!(
            "   |psi.F| {:.3e} max|F| {:.3e} mu_psi = |psi.F|/|psi.dF| {:.3e}",
            rpsi.abs(),
            maxf,
            rpsi.abs() / proj.abs()
        );
        println!(
            "event {k}: lambda {:.3e} |psi.dF/dg| {:.3e} max|psi| {:.3e} ghost mu = tol/s {:.3e}",
            p.lambda_min,
            proj.abs(),
            mx,
            1e-10 / s
        );
    }
}
