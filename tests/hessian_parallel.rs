//! The parallel Hessian assembly and product against their serial references: the assembly is
//! the serial loop bit for bit, the product agrees with the serial one and with the dense
//! matrix to rounding, and both give the same bits on 1, 2 or 3 threads (fixed pieces, sums
//! in a fixed order: a resumed run repeats an uninterrupted one).

mod common;

use chargran::hessian::Hessian;
use chargran::io::read_extxyz;
use chargran::observables::ForceField;
use chargran::state::State;
use common::*;

fn in_pool<T: Send>(threads: usize, f: impl FnOnce() -> T + Send) -> T {
    rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap().install(f)
}

fn paper_packing() -> State {
    read_extxyz(&example_path()).unwrap()
}

fn pseudo_random(dim: usize, seed: u64) -> Vec<f64> {
    let mut rng = Rng(seed);
    (0..dim).map(|_| rng.uniform() - 0.5).collect()
}

fn same_bits(a: &Hessian, b: &Hessian) -> bool {
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    a.n == b.n
        && a.contacts == b.contacts
        && a.pairs.len() == b.pairs.len()
        && a.pairs.iter().zip(&b.pairs).all(|(p, q)| p.0 == q.0 && p.1 == q.1 && bits(&p.2) == bits(&q.2))
        && a.diagonal.iter().zip(&b.diagonal).all(|(p, q)| bits(p) == bits(q))
}

#[test]
fn the_parallel_assembly_is_the_serial_loop_bit_for_bit_on_any_number_of_threads() {
    // The paper's packing, and a sheared random state whose list holds pairs across the
    // Lees–Edwards boundary.
    for state in [paper_packing(), random_state(500, 30.0, 0.13, 7)] {
        let ff = ForceField::new(&state).unwrap();
        let serial = Hessian::assemble_serial(&state, &ff.potential, &ff.list);
        assert!(!serial.contacts.is_empty() && serial.pairs.len() > 1000);
        for threads in [1, 2, 3] {
            let parallel = in_pool(threads, || Hessian::assemble(&state, &ff.potential, &ff.list));
            assert!(same_bits(&parallel, &serial), "{threads} threads: the assembly differs from the serial loop");
        }
    }
}

#[test]
fn the_parallel_product_agrees_with_the_serial_one_and_the_dense_matrix_and_not_with_the_thread_count() {
    let state = paper_packing();
    let ff = ForceField::new(&state).unwrap();
    let h = Hessian::assemble(&state, &ff.potential, &ff.list);
    let dense = h.to_dense();
    let dim = h.dim();
    for seed in [1, 2] {
        let x = pseudo_random(dim, seed);
        let mut serial = vec![0.0; dim];
        h.matvec_serial(&x, &mut serial);
        // Rounding is relative to Σ_j |H_ij x_j| of each row, not to the (cancelling) sum.
        let scale: Vec<f64> = (0..dim).map(|i| (0..dim).map(|j| (dense[(i, j)] * x[j]).abs()).sum::<f64>()).collect();
        let reference: Vec<f64> = (0..dim).map(|i| (0..dim).map(|j| dense[(i, j)] * x[j]).sum()).collect();
        let mut first: Option<Vec<u64>> = None;
        for threads in [1, 2, 3] {
            let mut y = vec![f64::NAN; dim];
            in_pool(threads, || h.matvec(&x, &mut y));
            let worst_serial = (0..dim).map(|i| (y[i] - serial[i]).abs() / scale[i]).fold(0.0, f64::max);
            let worst_dense = (0..dim).map(|i| (y[i] - reference[i]).abs() / scale[i]).fold(0.0, f64::max);
            assert!(worst_serial < 1e-14, "{threads} threads: {worst_serial:e} from the serial product");
            assert!(worst_dense < 1e-14, "{threads} threads: {worst_dense:e} from the dense product");
            let bits: Vec<u64> = y.iter().map(|v| v.to_bits()).collect();
            match &first {
                None => first = Some(bits),
                Some(b) => assert!(*b == bits, "{threads} threads: other bits than on 1 thread"),
            }
        }
    }
}

#[test]
fn the_product_of_a_hessian_with_fewer_pairs_than_pieces_is_exact() {
    // Two disks in contact, alone in a box: one pair, so most of the fixed pieces are empty.
    let state = random_state(2, 30.0, 0.0, 3);
    let mut state = state;
    state.positions = vec![[10.0, 10.0], [10.9, 10.0]];
    state.diameters = vec![1.0, 1.0];
    let ff = ForceField::new(&state).unwrap();
    let h = Hessian::assemble(&state, &ff.potential, &ff.list);
    assert_eq!(h.pairs.len(), 1);
    let x = [0.3, -0.2, 0.7, 0.1];
    let (mut y, mut z) = ([0.0; 4], [0.0; 4]);
    h.matvec(&x, &mut y);
    h.matvec_serial(&x, &mut z);
    assert_eq!(y, z, "one pair: the parallel product adds the one block to the diagonal's, as the serial one");
}
