//! The Riccati interior-point engine against Clarabel on random well-posed
//! OCP-structured QPs: unstable dynamics, PSD state costs, PD input costs,
//! active input, state, general and terminal bounds, soft rows with L1, L2
//! and mixed penalties, horizons from 1 to 40.

use kestrel::nalgebra::{DMatrix, SMatrix, SVector};
use kestrel::qp::clarabel::{ClarabelQp, ClarabelSettings};
use kestrel::qp::riccati::{RiccatiQp, RiccatiSettings};
use kestrel::qp::{OcpQp, OcpQpSolution, QpDims, QpError, QpSolver, SoftRow, SoftRows};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

const NX: usize = 4;
const NU: usize = 2;

fn uniform<const R: usize, const C: usize>(rng: &mut StdRng, scale: f64) -> SMatrix<f64, R, C> {
    SMatrix::from_fn(|_, _| rng.random_range(-scale..scale))
}

fn random_qp(rng: &mut StdRng, n: usize, with_state_bounds: bool, ng: usize) -> OcpQp<NX, NU> {
    let idxbx = if with_state_bounds { vec![0, 2] } else { Vec::new() };
    random_qp_with(rng, QpDims { ng, ..QpDims::new(n, idxbx) })
}

/// A random QP of the given dimensions (soft rows get zero penalties).
fn random_qp_with(rng: &mut StdRng, dims: QpDims) -> OcpQp<NX, NU> {
    let (n, ng, idxbx) = (dims.n, dims.ng, dims.idxbx.clone());
    let mut qp = OcpQp::<NX, NU>::new(dims);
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
    // Rows that differ from stage to stage, and terminal rows.
    for k in 0..=n {
        let rows = qp.dims.general_rows(k);
        qp.C[k] = DMatrix::from_fn(rows, NX, |_, _| rng.random_range(-0.5..0.5));
        if k < n {
            qp.D[k] = DMatrix::from_fn(ng, NU, |_, _| rng.random_range(-1.0..1.0));
        }
        for g in 0..rows {
            qp.lg[k][g] = -rng.random_range(0.2..1.0);
            qp.ug[k][g] = rng.random_range(0.2..1.0);
        }
    }
    qp
}

/// How the soft rows of a random QP are penalised.
#[derive(Debug, Clone, Copy)]
enum Penalty {
    L1,
    L2,
    Mixed,
}

/// A random QP with soft state bounds, one soft general row of two, one
/// soft terminal row and a soft input bound; `squeeze` makes the soft state
/// bounds contradict the dynamics (an infeasible hard problem).
fn random_soft_qp(rng: &mut StdRng, n: usize, penalty: Penalty, squeeze: bool) -> OcpQp<NX, NU> {
    let soft = SoftRows { input: vec![1], state: vec![0, 1], general: vec![1], general_e: vec![0] };
    let dims = QpDims { ng: 2, ng_e: 1, soft, ..QpDims::new(n, vec![0, 2]) };
    let mut qp = random_qp_with(rng, dims);
    for k in 0..=n {
        for i in 0..qp.dims.soft_count(k) {
            let (l1, l2) = match penalty {
                Penalty::L1 => (rng.random_range(0.1..10.0), 0.0),
                Penalty::L2 => (0.0, rng.random_range(0.1..100.0)),
                Penalty::Mixed => (rng.random_range(0.0..5.0), rng.random_range(0.0..50.0)),
            };
            (qp.zl[k][i], qp.Zl[k][i]) = (l1, l2);
            (qp.zu[k][i], qp.Zu[k][i]) = (rng.random_range(0.5..1.5) * l1, rng.random_range(0.5..1.5) * l2);
        }
    }
    for k in 1..=n {
        // Narrow state boxes, so the soft ones are often violated.
        qp.lbx[k][0] = -rng.random_range(0.05..0.5);
        qp.ubx[k][0] = rng.random_range(0.05..0.5);
        if squeeze && k <= 2 {
            // x[0] in [50, 60] is unreachable from |x0| <= 1 with small inputs.
            (qp.lbx[k][0], qp.ubx[k][0]) = (50.0, 60.0);
        }
    }
    qp
}

/// KKT residual of `sol` for `qp` (stationarity, primal feasibility,
/// complementarity, sign of multipliers), inf-norm.
fn kkt_residual(qp: &OcpQp<NX, NU>, sol: &OcpQpSolution<NX, NU>) -> f64 {
    let n = qp.horizon();
    let mut worst = (sol.x[0] - qp.x0).amax();
    // Soft rows: slacks, their penalties' stationarity and complementarity.
    // Returns the slacks and their residual.
    let soft_parts = |k: usize, row: SoftRow, lb: f64, ub: f64, ll: f64, lu: f64| -> (f64, f64, f64) {
        let Some(i) = qp.dims.soft_rows(k).position(|r| r == row) else { return (0.0, 0.0, 0.0) };
        let (sl, su) = (sol.sl[k][i], sol.su[k][i]);
        let (nl, nu) = (sol.lam_sl[k][i], sol.lam_su[k][i]);
        let mut worst = 0.0f64;
        if lb.is_finite() {
            let stat = qp.zl[k][i] + qp.Zl[k][i] * sl - ll - nl;
            worst = worst.max(stat.abs()).max(-sl).max(-nl).max((sl * nl).abs());
        }
        if ub.is_finite() {
            let stat = qp.zu[k][i] + qp.Zu[k][i] * su - lu - nu;
            worst = worst.max(stat.abs()).max(-su).max(-nu).max((su * nu).abs());
        }
        (sl, su, worst)
    };
    let bound = |v: f64, lb: f64, ub: f64, ll: f64, lu: f64, (sl, su, slack_residual): (f64, f64, f64)| {
        let mut w = (lb - sl - v).max(v - ub - su).max(0.0).max(-ll).max(-lu).max(slack_residual);
        if lb.is_finite() {
            w = w.max((ll * (v - lb + sl)).abs());
        }
        if ub.is_finite() {
            w = w.max((lu * (ub + su - v)).abs());
        }
        w
    };
    for k in 0..=n {
        let mut gx = qp.Q[k] * sol.x[k] + qp.q[k];
        let mut gu = SVector::<f64, NU>::zeros();
        if k < n {
            worst = worst.max((qp.A[k] * sol.x[k] + qp.B[k] * sol.u[k] + qp.b[k] - sol.x[k + 1]).amax());
            gx += qp.S[k].transpose() * sol.u[k] + qp.A[k].transpose() * sol.pi[k];
            gu = qp.R[k] * sol.u[k] + qp.S[k] * sol.x[k] + qp.r[k] + qp.B[k].transpose() * sol.pi[k];
            gu += sol.lam_ubu[k] - sol.lam_lbu[k];
            for j in 0..NU {
                let (lb, ub, ll, lu) = (qp.lbu[k][j], qp.ubu[k][j], sol.lam_lbu[k][j], sol.lam_ubu[k][j]);
                let slacks = soft_parts(k, SoftRow::Input(j), lb, ub, ll, lu);
                worst = worst.max(bound(sol.u[k][j], lb, ub, ll, lu, slacks));
            }
        }
        for g in 0..qp.dims.general_rows(k) {
            let dl = sol.lam_ug[k][g] - sol.lam_lg[k][g];
            let mut v = 0.0;
            for j in 0..NX {
                gx[j] += qp.C[k][(g, j)] * dl;
                v += qp.C[k][(g, j)] * sol.x[k][j];
            }
            if k < n {
                for j in 0..NU {
                    gu[j] += qp.D[k][(g, j)] * dl;
                    v += qp.D[k][(g, j)] * sol.u[k][j];
                }
            }
            let (lb, ub, ll, lu) = (qp.lg[k][g], qp.ug[k][g], sol.lam_lg[k][g], sol.lam_ug[k][g]);
            let slacks = soft_parts(k, SoftRow::General(g), lb, ub, ll, lu);
            worst = worst.max(bound(v, lb, ub, ll, lu, slacks));
        }
        worst = worst.max(gu.amax());
        if k > 0 {
            gx -= sol.pi[k - 1];
            for (b, &i) in qp.dims.idxbx.iter().enumerate() {
                gx[i] += sol.lam_ubx[k][b] - sol.lam_lbx[k][b];
                let (lb, ub, ll, lu) = (qp.lbx[k][b], qp.ubx[k][b], sol.lam_lbx[k][b], sol.lam_ubx[k][b]);
                let slacks = soft_parts(k, SoftRow::State(b), lb, ub, ll, lu);
                worst = worst.max(bound(sol.x[k][i], lb, ub, ll, lu, slacks));
            }
            worst = worst.max(gx.amax());
        }
    }
    worst
}

fn max_diff(a: &OcpQpSolution<NX, NU>, b: &OcpQpSolution<NX, NU>) -> f64 {
    let (primal, slacks) = diffs(a, b);
    primal.max(slacks)
}

/// Largest differences of the states and inputs, and of the slacks.
fn diffs(a: &OcpQpSolution<NX, NU>, b: &OcpQpSolution<NX, NU>) -> (f64, f64) {
    let dx = a.x.iter().zip(&b.x).map(|(p, q)| (p - q).amax()).fold(0.0, f64::max);
    let du = a.u.iter().zip(&b.u).map(|(p, q)| (p - q).amax()).fold(0.0, f64::max);
    let ds = a.sl.iter().zip(&b.sl).chain(a.su.iter().zip(&b.su)).map(|(p, q)| (p - q).amax()).fold(0.0, f64::max);
    (dx.max(du), ds)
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
    let mut worst_roll_out_kkt = 0.0f64;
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
                let kkt = kkt_residual(&qp, &a);
                assert!(kkt <= 1e-6, "case {case}: KKT");
                worst = worst.max(diff);
                if stats.factorizations == 0 {
                    // Accepted from the roll-out alone: its residuals must be
                    // as small as those of a converged solve.
                    worst_roll_out_kkt = worst_roll_out_kkt.max(kkt);
                }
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
        "hot starts: worst |Riccati - Clarabel| {worst:.2e}; small changes without factorisation (solved / tried) by general rows 0, 1, 2: {hot:?}; worst KKT residual without factorisation {worst_roll_out_kkt:.2e}"
    );
    assert!(worst_roll_out_kkt <= 1e-9, "a hot start without factorisation left KKT residual {worst_roll_out_kkt:e}");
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

/// Clarabel for soft rows: with an L2-only penalty an inactive slack is a
/// degenerate zero whose accuracy goes with the square root of the duality
/// gap, and Clarabel's default relative gap (1e-12 of a cost that reaches
/// 1e5 where a slack of 50 is needed) leaves such slacks at 1e-5.
fn clarabel_for_soft_rows() -> ClarabelQp<NX, NU> {
    let mut settings = ClarabelSettings::default();
    (settings.clarabel.tol_gap_abs, settings.clarabel.tol_gap_rel) = (1e-14, 1e-16);
    settings.clarabel.max_iter = 200;
    ClarabelQp::new(settings)
}

/// The largest bound or slack multiplier of a solution.
fn largest_multiplier(s: &OcpQpSolution<NX, NU>) -> f64 {
    let dynamic =
        s.lam_lbx.iter().chain(&s.lam_ubx).chain(&s.lam_lg).chain(&s.lam_ug).chain(&s.lam_sl).chain(&s.lam_su);
    let inputs = s.lam_lbu.iter().chain(&s.lam_ubu).map(|l| l.amax());
    dynamic.map(|l| l.amax()).chain(inputs).fold(0.0, f64::max)
}

/// Soft rows, both engines, L1-only, L2-only and mixed penalties: the same
/// solution (slacks included) to 1e-6 and a KKT residual below 1e-6 (times
/// the largest multiplier over 10, where that is larger), also where the
/// hard problem is infeasible and only the slacks make it feasible.
#[test]
fn soft_rows_match_clarabel_for_l1_l2_and_mixed_penalties() {
    let mut rng = StdRng::seed_from_u64(41);
    let (mut solved, mut squeezed, mut worst_diff, mut worst_kkt, mut active) = (0, 0, 0.0f64, 0.0f64, 0usize);
    for case in 0..240 {
        let n = [1, 2, 5, 10, 20, 40][case % 6];
        let penalty = [Penalty::L1, Penalty::L2, Penalty::Mixed][(case / 6) % 3];
        let squeeze = case % 4 == 3 && n >= 2;
        let qp = random_soft_qp(&mut rng, n, penalty, squeeze);
        let dims = qp.dims.clone();
        let mut riccati = RiccatiQp::<NX, NU>::new(dims.clone(), RiccatiSettings::default());
        let mut clarabel = clarabel_for_soft_rows();
        let (mut a, mut b) = (OcpQpSolution::new(&dims), OcpQpSolution::new(&dims));
        match (riccati.solve(&qp, &mut a), clarabel.solve(&qp, &mut b)) {
            (Ok(_), Ok(_)) => {
                solved += 1;
                squeezed += usize::from(squeeze);
                // Squeezed cases carry multipliers of 1e3 and costs of 1e5:
                // the KKT residual is judged relative to the multipliers.
                let tolerance = 1e-6 * largest_multiplier(&a).max(10.0) / 10.0;
                let (diff, kkt) = (max_diff(&a, &b), kkt_residual(&qp, &a));
                assert!(
                    diff <= 1e-6,
                    "case {case} ({penalty:?}, N={n}): engines differ by {:?}, KKT {kkt:e} vs {:e}",
                    diffs(&a, &b),
                    kkt_residual(&qp, &b)
                );
                assert!(kkt <= tolerance, "case {case} ({penalty:?}, N={n}): KKT residual {kkt:e}");
                assert!(kkt_residual(&qp, &b) <= tolerance, "case {case}: Clarabel's own KKT residual");
                worst_diff = worst_diff.max(diff);
                worst_kkt = worst_kkt.max(kkt);
                active += a.sl.iter().chain(&a.su).flat_map(|s| s.iter()).filter(|&&s| s > 1e-6).count();
                if squeeze {
                    assert!(a.max_slack() > 40.0, "case {case}: the squeezed bound needs a slack of ~50");
                }
            }
            // The hard input and general rows can still contradict each other.
            (Err(QpError::Infeasible), Err(QpError::Infeasible)) if !squeeze => {}
            (ra, rb) => panic!("case {case} ({penalty:?}, N={n}, squeeze {squeeze}): {ra:?} vs {rb:?}"),
        }
    }
    println!(
        "soft rows: {solved} solved ({squeezed} feasible only through slacks), worst |Riccati - Clarabel| {worst_diff:.2e}, worst KKT {worst_kkt:.2e}, {active} active slacks"
    );
    assert!(solved >= 180 && squeezed >= 40, "{solved} solved, {squeezed} squeezed");
    assert!(active > 500, "the cases must exercise active slacks: {active}");
}

/// A soft row whose L1 penalty exceeds the hard problem's multiplier is
/// exact: the slack stays zero and the solution is the hard one.
#[test]
fn a_large_l1_penalty_makes_a_soft_row_exact() {
    let mut rng = StdRng::seed_from_u64(43);
    let mut checked = 0;
    for case in 0..60 {
        let mut soft = random_soft_qp(&mut rng, 10, Penalty::Mixed, false);
        let mut hard = soft.clone();
        hard.dims.soft = SoftRows::default();
        for v in [&mut hard.Zl, &mut hard.Zu, &mut hard.zl, &mut hard.zu] {
            *v = (0..=10).map(|_| kestrel::nalgebra::DVector::zeros(0)).collect();
        }
        let dims = hard.dims.clone();
        let mut engine = RiccatiQp::<NX, NU>::new(dims.clone(), RiccatiSettings::default());
        let mut h = OcpQpSolution::new(&dims);
        if engine.solve(&hard, &mut h).is_err() {
            continue;
        }
        let largest = h.lam_lbx.iter().chain(&h.lam_ubx).chain(&h.lam_lg).chain(&h.lam_ug).map(|l| l.amax());
        let largest = largest.chain(h.lam_lbu.iter().chain(&h.lam_ubu).map(|l| l.amax())).fold(0.0, f64::max);
        for v in [&mut soft.zl, &mut soft.zu] {
            v.iter_mut().for_each(|z| z.fill(2.0 * largest + 1.0));
        }
        let mut engine = RiccatiQp::<NX, NU>::new(soft.dims.clone(), RiccatiSettings::default());
        let mut s = OcpQpSolution::new(&soft.dims);
        engine.solve(&soft, &mut s).unwrap();
        assert!(s.max_slack() < 1e-7, "case {case}: slack {:e}", s.max_slack());
        let diff = h.x.iter().zip(&s.x).map(|(a, b)| (a - b).amax()).fold(0.0, f64::max);
        assert!(diff < 1e-6, "case {case}: exact penalty moved the solution by {diff:e}");
        checked += 1;
    }
    assert!(checked >= 15, "only {checked} feasible hard problems");
}

/// Warm and hot starts with soft rows: sequences of nearby QPs and new
/// initial states give Clarabel's answer from scratch.
#[test]
fn warm_and_hot_started_soft_qps_match_clarabel() {
    let mut rng = StdRng::seed_from_u64(47);
    let (mut worst, mut compared) = (0.0f64, 0);
    for case in 0..30 {
        let penalty = [Penalty::L1, Penalty::L2, Penalty::Mixed][case % 3];
        let mut qp = random_soft_qp(&mut rng, 8 + case % 10, penalty, case % 5 == 0);
        let dims = qp.dims.clone();
        let mut riccati = RiccatiQp::<NX, NU>::new(dims.clone(), RiccatiSettings::default());
        let (mut a, mut b) = (OcpQpSolution::new(&dims), OcpQpSolution::new(&dims));
        for step in 0..8 {
            if step % 2 == 1 {
                riccati.hot_start_next();
                qp.x0 += uniform::<NX, 1>(&mut rng, 1e-3);
            } else {
                for k in 0..qp.horizon() {
                    qp.q[k] += uniform::<NX, 1>(&mut rng, 0.05);
                }
                qp.x0 += uniform::<NX, 1>(&mut rng, 0.05);
            }
            let mut clarabel = clarabel_for_soft_rows();
            match (riccati.solve(&qp, &mut a), clarabel.solve(&qp, &mut b)) {
                (Ok(_), Ok(_)) => {
                    let diff = max_diff(&a, &b);
                    assert!(diff <= 1e-6, "case {case} step {step}: differs by {diff:e}");
                    assert!(kkt_residual(&qp, &a) <= 1e-6, "case {case} step {step}: KKT");
                    worst = worst.max(diff);
                    compared += 1;
                }
                (Err(QpError::Infeasible), Err(QpError::Infeasible)) => {}
                (ra, rb) => panic!("case {case} step {step}: {ra:?} vs {rb:?}"),
            }
        }
    }
    println!("warm/hot soft sequences: {compared} compared, worst |Riccati - Clarabel| {worst:.2e}");
    assert!(compared >= 150);
}
