//! The Riccati interior-point engine against Clarabel on random well-posed
//! OCP-structured QPs: unstable dynamics, PSD state costs, PD input costs,
//! active input, state and general bounds, horizons from 1 to 40.

use kestrel::nalgebra::{DMatrix, SMatrix, SVector};
use kestrel::qp::clarabel::{ClarabelQp, ClarabelSettings};
use kestrel::qp::riccati::{RiccatiQp, RiccatiSettings};
use kestrel::qp::{OcpQp, OcpQpSolution, QpDims, QpError, QpSolver};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

const NX: usize = 4;
const NU: usize = 2;

fn uniform<const R: usize, const C: usize>(rng: &mut StdRng, scale: f64) -> SMatrix<f64, R, C> {
    SMatrix::from_fn(|_, _| rng.random_range(-scale..scale))
}

fn random_qp(rng: &mut StdRng, n: usize, with_state_bounds: bool, ng: usize) -> OcpQp<NX, NU> {
    let idxbx = if with_state_bounds { vec![0, 2] } else { Vec::new() };
    let mut qp = OcpQp::<NX, NU>::new(QpDims { n, idxbx: idxbx.clone(), ng });
    for k in 0..n {
        // Eigenvalues up to ~1.3 in modulus: unstable open loop, but not so
        // unstable over N = 40 that the QP becomes ill-posed.
        qp.A[k] = SMatrix::identity() + uniform::<NX, NX>(rng, 0.3);
        qp.B[k] = uniform(rng, 1.0);
        qp.b[k] = uniform(rng, 0.1);
        // [Q S'; S R] = M M' (PSD, rank 3 of 6: singular Q), plus 0.1 I on R.
        let m: SMatrix<f64, { NX + NU }, 3> = uniform(rng, 1.0);
        let h = m * m.transpose();
        qp.Q[k] = h.fixed_view::<NX, NX>(0, 0).into_owned();
        qp.S[k] = h.fixed_view::<NU, NX>(NX, 0).into_owned();
        qp.R[k] = h.fixed_view::<NU, NU>(NX, NX).into_owned() + SMatrix::identity() * 0.1;
        qp.q[k] = uniform(rng, 1.0);
        qp.r[k] = uniform(rng, 1.0);
        // Tight enough that some bounds are active.
        qp.lbu[k] = SVector::repeat(-rng.random_range(0.05..0.5));
        qp.ubu[k] = SVector::repeat(rng.random_range(0.05..0.5));
        if rng.random_bool(0.2) {
            qp.lbu[k][0] = f64::NEG_INFINITY; // some one-sided bounds
        }
    }
    let l: SMatrix<f64, NX, NX> = uniform(rng, 1.0);
    qp.Q[n] = l * l.transpose() + SMatrix::identity();
    qp.q[n] = uniform(rng, 1.0);
    qp.x0 = uniform(rng, 1.0);
    for k in 1..=n {
        for b in 0..idxbx.len() {
            qp.lbx[k][b] = -rng.random_range(0.5..3.0);
            qp.ubx[k][b] = rng.random_range(0.5..3.0);
        }
    }
    if ng > 0 {
        qp.C = DMatrix::from_fn(ng, NX, |_, _| rng.random_range(-0.5..0.5));
        qp.D = DMatrix::from_fn(ng, NU, |_, _| rng.random_range(-1.0..1.0));
        for k in 0..n {
            for g in 0..ng {
                qp.lg[k][g] = -rng.random_range(0.2..1.0);
                qp.ug[k][g] = rng.random_range(0.2..1.0);
            }
        }
    }
    qp
}

/// KKT residual of `sol` for `qp` (stationarity, primal feasibility,
/// complementarity, sign of multipliers), inf-norm.
fn kkt_residual(qp: &OcpQp<NX, NU>, sol: &OcpQpSolution<NX, NU>) -> f64 {
    let n = qp.horizon();
    let mut worst = (sol.x[0] - qp.x0).amax();
    let bound = |v: f64, lb: f64, ub: f64, ll: f64, lu: f64| {
        let mut w = (lb - v).max(v - ub).max(0.0).max(-ll).max(-lu);
        if lb.is_finite() {
            w = w.max((ll * (v - lb)).abs());
        }
        if ub.is_finite() {
            w = w.max((lu * (ub - v)).abs());
        }
        w
    };
    for k in 0..=n {
        let mut gx = qp.Q[k] * sol.x[k] + qp.q[k];
        if k < n {
            worst = worst.max((qp.A[k] * sol.x[k] + qp.B[k] * sol.u[k] + qp.b[k] - sol.x[k + 1]).amax());
            gx += qp.S[k].transpose() * sol.u[k] + qp.A[k].transpose() * sol.pi[k];
            let mut gu = qp.R[k] * sol.u[k] + qp.S[k] * sol.x[k] + qp.r[k] + qp.B[k].transpose() * sol.pi[k];
            gu += sol.lam_ubu[k] - sol.lam_lbu[k];
            for j in 0..NU {
                worst = worst.max(bound(sol.u[k][j], qp.lbu[k][j], qp.ubu[k][j], sol.lam_lbu[k][j], sol.lam_ubu[k][j]));
            }
            for g in 0..qp.dims.ng {
                let dl = sol.lam_ug[k][g] - sol.lam_lg[k][g];
                let mut v = 0.0;
                for j in 0..NX {
                    gx[j] += qp.C[(g, j)] * dl;
                    v += qp.C[(g, j)] * sol.x[k][j];
                }
                for j in 0..NU {
                    gu[j] += qp.D[(g, j)] * dl;
                    v += qp.D[(g, j)] * sol.u[k][j];
                }
                worst = worst.max(bound(v, qp.lg[k][g], qp.ug[k][g], sol.lam_lg[k][g], sol.lam_ug[k][g]));
            }
            worst = worst.max(gu.amax());
        }
        if k > 0 {
            gx -= sol.pi[k - 1];
            for (b, &i) in qp.dims.idxbx.iter().enumerate() {
                gx[i] += sol.lam_ubx[k][b] - sol.lam_lbx[k][b];
                worst = worst.max(bound(sol.x[k][i], qp.lbx[k][b], qp.ubx[k][b], sol.lam_lbx[k][b], sol.lam_ubx[k][b]));
            }
            worst = worst.max(gx.amax());
        }
    }
    worst
}

fn max_diff(a: &OcpQpSolution<NX, NU>, b: &OcpQpSolution<NX, NU>) -> f64 {
    let dx = a.x.iter().zip(&b.x).map(|(p, q)| (p - q).amax()).fold(0.0, f64::max);
    let du = a.u.iter().zip(&b.u).map(|(p, q)| (p - q).amax()).fold(0.0, f64::max);
    dx.max(du)
}

#[test]
fn riccati_matches_clarabel_on_random_qps() {
    let mut rng = StdRng::seed_from_u64(7);
    let (mut worst_diff, mut worst_kkt, mut active, mut solved) = (0.0f64, 0.0f64, 0usize, 0usize);
    for case in 0..200 {
        let n = [1, 2, 5, 10, 20, 40][case % 6];
        let (with_x, ng) = (case % 3 == 1, if case % 4 == 3 { 2 } else { 0 });
        let qp = random_qp(&mut rng, n, with_x, ng);
        let dims = qp.dims.clone();
        let mut riccati = RiccatiQp::<NX, NU>::new(dims.clone(), RiccatiSettings::default());
        let mut clarabel = ClarabelQp::<NX, NU>::new(ClarabelSettings::default());
        let (mut a, mut b) = (OcpQpSolution::new(&dims), OcpQpSolution::new(&dims));
        let ra = riccati.solve(&qp, &mut a);
        let rb = clarabel.solve(&qp, &mut b);
        match (&ra, &rb) {
            (Ok(_), Ok(_)) => {
                solved += 1;
                let diff = max_diff(&a, &b);
                let kkt = kkt_residual(&qp, &a);
                let kkt_clarabel = kkt_residual(&qp, &b);
                assert!(
                    diff <= 1e-6,
                    "case {case} (N={n}): Riccati and Clarabel differ by {diff:e} (KKT {:e} vs {kkt_clarabel:e})",
                    kkt_residual(&qp, &a)
                );
                assert!(kkt <= 1e-6, "case {case} (N={n}): Riccati KKT residual {kkt:e}");
                worst_diff = worst_diff.max(diff);
                worst_kkt = worst_kkt.max(kkt);
                active += a.lam_lbu.iter().chain(&a.lam_ubu).flat_map(|l| l.iter()).filter(|&&l| l > 1e-6).count();
            }
            // Random state bounds can be infeasible; both engines must agree.
            (Err(QpError::Infeasible), Err(QpError::Infeasible)) => {}
            _ => panic!("case {case} (N={n}): engines disagree: riccati {ra:?}, clarabel {rb:?}"),
        }
    }
    println!(
        "{solved} solved QPs; worst |Riccati - Clarabel| {worst_diff:.2e}, worst KKT {worst_kkt:.2e}, {active} active input bounds"
    );
    assert!(solved >= 150, "too few feasible cases: {solved}");
    assert!(active > 100, "the cases must exercise active bounds");
}

#[test]
fn riccati_reports_infeasible_bounds_and_recovers() {
    let mut rng = StdRng::seed_from_u64(3);
    let mut qp = random_qp(&mut rng, 10, true, 0);
    let dims = qp.dims.clone();
    let mut engine = RiccatiQp::<NX, NU>::new(dims.clone(), RiccatiSettings::default());
    let mut sol = OcpQpSolution::new(&dims);
    // x[0] >= 50 at stage 1 is unreachable with |u| <= 0.5 from |x0| <= 1.
    qp.lbx[1][0] = 50.0;
    qp.ubx[1][0] = 60.0;
    assert_eq!(engine.solve(&qp, &mut sol), Err(QpError::Infeasible));
    qp.lbx[1][0] = -3.0;
    qp.ubx[1][0] = 3.0;
    let ok = engine.solve(&qp, &mut sol);
    assert!(ok.is_ok(), "{ok:?}");
    assert!(kkt_residual(&qp, &sol) <= 1e-6);
    // Non-finite data is an error, not a NaN solution.
    qp.A[3][(0, 0)] = f64::NAN;
    assert!(matches!(engine.solve(&qp, &mut sol), Err(QpError::Numerical(_))));
}

#[test]
fn warm_started_riccati_matches_clarabel_on_sequences() {
    // A sequence of nearby QPs, as in an SQP or RTI loop: one engine keeps
    // its warm start across the sequence, Clarabel solves each from scratch.
    let mut rng = StdRng::seed_from_u64(11);
    let mut worst = 0.0f64;
    for case in 0..20 {
        let mut qp = random_qp(&mut rng, 10 + case, case % 2 == 0, 0);
        let dims = qp.dims.clone();
        let mut riccati = RiccatiQp::<NX, NU>::new(dims.clone(), RiccatiSettings::default());
        let (mut a, mut b) = (OcpQpSolution::new(&dims), OcpQpSolution::new(&dims));
        for _ in 0..10 {
            for k in 0..qp.horizon() {
                qp.q[k] += uniform::<NX, 1>(&mut rng, 0.05);
                qp.r[k] += uniform::<NU, 1>(&mut rng, 0.05);
            }
            qp.x0 += uniform::<NX, 1>(&mut rng, 0.05);
            let mut clarabel = ClarabelQp::<NX, NU>::new(ClarabelSettings::default());
            match (riccati.solve(&qp, &mut a), clarabel.solve(&qp, &mut b)) {
                (Ok(_), Ok(_)) => {
                    let diff = max_diff(&a, &b);
                    assert!(diff <= 1e-6, "case {case}: warm-started Riccati differs by {diff:e}");
                    assert!(kkt_residual(&qp, &a) <= 1e-6);
                    worst = worst.max(diff);
                }
                (Err(QpError::Infeasible), Err(QpError::Infeasible)) => {}
                (ra, rb) => panic!("case {case}: engines disagree: {ra:?} vs {rb:?}"),
            }
        }
    }
    println!("warm-started sequences: worst |Riccati - Clarabel| {worst:.2e}");
}

fn all_finite(s: &OcpQpSolution<NX, NU>) -> bool {
    s.x.iter().chain(&s.pi).all(|v| v.iter().all(|e| e.is_finite()))
        && s.u.iter().all(|v| v.iter().all(|e| e.is_finite()))
}

#[test]
fn hot_started_riccati_matches_clarabel_for_a_new_x0() {
    // RTI's feedback: the same QP solved again for a new x0 after
    // `hot_start_next`. The answer must be the new QP's (Clarabel from
    // scratch); for small changes it must mostly come without a
    // factorisation. At the strict default tolerances rows that were nearly
    // active can push the roll-out off tolerance, and interior-point
    // iterations then finish the job.
    let mut rng = StdRng::seed_from_u64(23);
    let mut worst = 0.0f64;
    // Per number of general rows: (small changes, solved without factorising).
    let mut hot = [(0usize, 0usize); 3];
    for case in 0..180 {
        let ng = case % 3;
        let mut qp = random_qp(&mut rng, 5 + case % 20, (case / 3) % 2 == 0, ng);
        let dims = qp.dims.clone();
        let mut riccati = RiccatiQp::<NX, NU>::new(dims.clone(), RiccatiSettings::default());
        let (mut a, mut b) = (OcpQpSolution::new(&dims), OcpQpSolution::new(&dims));
        if riccati.solve(&qp, &mut a).is_err() {
            continue; // an infeasible draw
        }
        let change = [1e-6, 1e-3, 1e-1][(case / 6) % 3];
        riccati.hot_start_next();
        qp.x0 += uniform::<NX, 1>(&mut rng, change);
        let mut clarabel = ClarabelQp::<NX, NU>::new(ClarabelSettings::default());
        match (riccati.solve(&qp, &mut a), clarabel.solve(&qp, &mut b)) {
            (Ok(stats), Ok(_)) => {
                assert!(all_finite(&a), "case {case}: non-finite hot-started solution");
                let diff = max_diff(&a, &b);
                assert!(diff <= 1e-6, "case {case}: hot-started Riccati differs by {diff:e}");
                assert!(kkt_residual(&qp, &a) <= 1e-6, "case {case}: KKT");
                worst = worst.max(diff);
                if change <= 1e-6 {
                    hot[ng].0 += 1;
                    hot[ng].1 += usize::from(stats.factorizations == 0);
                }
            }
            (Err(QpError::Infeasible), Err(QpError::Infeasible)) => {}
            (ra, rb) => panic!("case {case}: engines disagree: {ra:?} vs {rb:?}"),
        }
        // Still usable for an unrelated solve afterwards.
        riccati.solve(&qp, &mut a).unwrap();
    }
    println!(
        "hot starts: worst |Riccati - Clarabel| {worst:.2e}; small changes without factorisation (solved / tried) by general rows 0, 1, 2: {hot:?}"
    );
    let (tried, solved) = hot.iter().fold((0, 0), |(t, s), h| (t + h.0, s + h.1));
    assert!(hot.iter().all(|h| h.0 >= 10 && h.1 * 2 >= h.0), "{hot:?}");
    assert!(solved * 3 >= tried * 2, "only {solved} of {tried} hot starts needed no factorisation");
}

#[test]
fn hot_start_on_non_finite_data_is_an_error_not_a_nan_solution() {
    // A caller that breaks the hot-start contract with a NaN: the engine
    // must not return it as a solution, and must stay usable.
    let mut rng = StdRng::seed_from_u64(29);
    for case in 0..20 {
        let mut qp = random_qp(&mut rng, 10, false, case % 2);
        let dims = qp.dims.clone();
        let mut riccati = RiccatiQp::<NX, NU>::new(dims.clone(), RiccatiSettings::default());
        let mut a = OcpQpSolution::new(&dims);
        if riccati.solve(&qp, &mut a).is_err() {
            continue;
        }
        riccati.hot_start_next();
        let good = qp.clone();
        qp.A[7][(1, 2)] = f64::NAN;
        qp.x0 += uniform::<NX, 1>(&mut rng, 1e-6);
        match riccati.solve(&qp, &mut a) {
            Err(QpError::Numerical(_)) => {}
            other => panic!("case {case}: NaN in A after a hot-start hint gave {other:?}"),
        }
        riccati.solve(&good, &mut a).unwrap();
        assert!(all_finite(&a));
    }
}

/// Many cold solves (no warm-start fallback behind them): every QP Clarabel
/// solves, the Riccati engine solves too, with the same answer. (A step
/// fraction allowed to reach 1 once failed 5 of these with NaN.)
#[test]
fn cold_riccati_solves_thousands_of_random_qps() {
    let mut rng = StdRng::seed_from_u64(1234);
    let (mut solved, mut worst) = (0, 0.0f64);
    for case in 0..3000 {
        let qp = random_qp(&mut rng, [1, 2, 5, 10, 20, 40][case % 6], case % 2 == 0, case % 3);
        let dims = qp.dims.clone();
        let settings = RiccatiSettings { warm_start: false, ..RiccatiSettings::default() };
        let mut riccati = RiccatiQp::<NX, NU>::new(dims.clone(), settings);
        let (mut a, mut b) = (OcpQpSolution::new(&dims), OcpQpSolution::new(&dims));
        let mut clarabel = ClarabelQp::<NX, NU>::new(ClarabelSettings::default());
        match (riccati.solve(&qp, &mut a), clarabel.solve(&qp, &mut b)) {
            (Ok(_), Ok(_)) => {
                solved += 1;
                worst = worst.max(max_diff(&a, &b));
                assert!(all_finite(&a) && max_diff(&a, &b) <= 1e-6, "case {case}: {:e}", max_diff(&a, &b));
            }
            (Err(QpError::Infeasible), Err(QpError::Infeasible)) => {}
            (ra, rb) => panic!("case {case}: {ra:?} vs {rb:?}"),
        }
    }
    println!("{solved} of 3000 cold random QPs solved by both, worst |Riccati - Clarabel| {worst:.2e}");
    assert!(solved > 2500);
}
