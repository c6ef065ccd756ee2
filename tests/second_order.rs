//! The kernels of the exact Hessian and of the declared costs against
//! central finite differences at 1000 seeded random points each (worst
//! entry of |exact − fd| / max(1, |exact|) ≤ 1e-6, as the dynamics checks):
//! every Hessian against finite differences of the gradient it is the
//! derivative of (the RK4 step's `Aᵀλ, Bᵀλ`; the path constraints'
//! `dhᵀμ`; a residual's `Jᵀv`; a general cost's own gradient), and every
//! residual Jacobian and cost gradient against differences of the value.
//! Run with `--nocapture` to see the worst errors.

mod common;

use common::Vehicle;
use kestrel::cost::{CostKernels, CostValues, ResidualValues};
use kestrel::model::Model;
use kestrel::nalgebra::{DMatrix, DVector, SMatrix, SVector};
use kestrel::verify::{Worst, fd_jacobian, worst_scaled_error};
use kestrel::{CostKind, Kernels, PathConstraintValues};
use kestrel_app::models::{cartpole, quadrotor};
use rand::Rng;

const SAMPLES: usize = 1000;

/// A fourth-order central difference (`O(h⁴)` truncation): the RK4 step's
/// second derivatives in the quadrotor's torques are ~1e7 (inertia ~1e-5
/// kg m²) and its third ones larger still, beyond what the second-order
/// stencil of the first-derivative checks resolves to 1e-6.
fn fd4_jacobian<const N: usize, const M: usize, E>(
    mut f: impl FnMut(&SVector<f64, N>) -> Result<SVector<f64, M>, E>,
    x: &SVector<f64, N>,
) -> Result<SMatrix<f64, M, N>, E> {
    let mut jac = SMatrix::<f64, M, N>::zeros();
    for j in 0..N {
        let h = 1e-3 * x[j].abs().max(1.0);
        let at = |d: f64| {
            let mut y = *x;
            y[j] += d;
            y
        };
        let column = (f(&at(-2.0 * h))? - f(&at(2.0 * h))? + (f(&at(h))? - f(&at(-h))?) * 8.0) / (12.0 * h);
        jac.set_column(j, &column);
    }
    Ok(jac)
}
const TOLERANCE: f64 = 1e-6;

/// `(x, u)` split out of `w`.
fn split<const NX: usize, const NU: usize, const NW: usize>(
    w: &SVector<f64, NW>,
) -> (SVector<f64, NX>, SVector<f64, NU>) {
    (w.fixed_rows::<NX>(0).into_owned(), w.fixed_rows::<NU>(NX).into_owned())
}

fn join<const NX: usize, const NU: usize, const NW: usize>(
    x: &SVector<f64, NX>,
    u: &SVector<f64, NU>,
) -> SVector<f64, NW> {
    let mut w = SVector::<f64, NW>::zeros();
    w.fixed_rows_mut::<NX>(0).copy_from(x);
    w.fixed_rows_mut::<NU>(NX).copy_from(u);
    w
}

fn fixed<const N: usize>(m: &DMatrix<f64>) -> SMatrix<f64, N, N> {
    SMatrix::<f64, N, N>::from_column_slice(m.as_slice())
}

/// The dynamics Hessian `∇²(λᵀF)` and, for a model with rows, the path
/// constraints' `∇²(μᵀh)`, at random points with random weights.
fn dynamics_and_constraints<M, const NX: usize, const NU: usize, const NP: usize, const NW: usize>(
    mut sample: impl FnMut() -> (SVector<f64, NX>, SVector<f64, NU>, SVector<f64, NP>),
    step: f64,
    seed: u64,
) -> (Worst, Worst)
where
    M: Model<NX, NU, NP>,
{
    let mut rng = common::rng(seed);
    let mut kernels = Kernels::<M, NX, NU, NP>::new().unwrap();
    let nh = M::CONSTRAINTS.len();
    let (mut dynamics, mut constraints) = (Worst::default(), Worst::default());
    let mut hess = DMatrix::zeros(NW, NW);
    for s in 0..SAMPLES {
        let (x, u, p) = sample();
        let lam = SVector::<f64, NX>::from_fn(|_, _| common::uniform(&mut rng, -1.0, 1.0));
        kernels.dynamics_hessian_into(&x, &u, &p, step, &lam, &mut hess).unwrap();
        let gradient = |w: &SVector<f64, NW>| -> Result<SVector<f64, NW>, kestrel::ModelError> {
            let (x, u) = split::<NX, NU, NW>(w);
            let sens = Kernels::<M, NX, NU, NP>::new()?.rk4_sensitivities(&x, &u, &p, step)?;
            Ok(join(&(sens.a.transpose() * lam), &(sens.b.transpose() * lam)))
        };
        let fd = fd4_jacobian(gradient, &join(&x, &u)).unwrap();
        dynamics.record(s, worst_scaled_error(&fixed::<NW>(&hess), &fd));
        if nh == 0 {
            continue;
        }
        let mu: Vec<f64> = (0..nh).map(|_| rng.random_range(-1.0..1.0)).collect();
        kernels.constraint_hessian_into(&x, &u, &p, &mu, &mut hess).unwrap();
        let mut values = PathConstraintValues::new(nh, NX, NU);
        let gradient = |w: &SVector<f64, NW>| -> Result<SVector<f64, NW>, kestrel::ModelError> {
            let (x, u) = split::<NX, NU, NW>(w);
            kernels.constraints_into(&x, &u, &p, &mut values)?;
            let mu = DVector::from_column_slice(&mu);
            let gx = values.dhdx.transpose() * &mu;
            let gu = values.dhdu.transpose() * &mu;
            Ok(join::<NX, NU, NW>(
                &SVector::from_column_slice(gx.as_slice()),
                &SVector::from_column_slice(gu.as_slice()),
            ))
        };
        let fd = fd_jacobian(gradient, &join(&x, &u)).unwrap();
        constraints.record(s, worst_scaled_error(&fixed::<NW>(&hess), &fd));
    }
    (dynamics, constraints)
}

#[test]
fn the_dynamics_and_constraint_hessians_match_finite_differences() {
    let mut rng = common::rng(0x2E_0001);
    let (dynamics, constraints) =
        dynamics_and_constraints::<quadrotor::Quadrotor, { quadrotor::NX }, { quadrotor::NU }, { quadrotor::NP }, 17>(
            || {
                (
                    common::random_quadrotor_state(&mut rng),
                    common::random_quadrotor_input(&mut rng, Vehicle::get()),
                    common::random_quadrotor_parameters(&mut rng),
                )
            },
            0.05,
            0x2E_0002,
        );
    println!("quadrotor: RK4 Hessian worst {dynamics:?}; tilt Hessian worst {constraints:?}");
    assert!(dynamics.within(TOLERANCE) && constraints.within(TOLERANCE), "{dynamics:?} {constraints:?}");

    let mut rng = common::rng(0x2E_0003);
    let (dynamics, _) =
        dynamics_and_constraints::<cartpole::Cartpole, { cartpole::NX }, { cartpole::NU }, { cartpole::NP }, 5>(
            || {
                (
                    common::random_cartpole_state(&mut rng),
                    common::random_cartpole_input(&mut rng),
                    common::random_cartpole_parameters(&mut rng),
                )
            },
            0.02,
            0x2E_0004,
        );
    println!("cartpole: RK4 Hessian worst {dynamics:?}");
    assert!(dynamics.within(TOLERANCE), "{dynamics:?}");
}

type CartX = SVector<f64, { cartpole::NX }>;
type CartU = SVector<f64, { cartpole::NU }>;
type CartP = SVector<f64, { cartpole::NP }>;
type CartW = SVector<f64, 5>;

fn cost(name: &str) -> &'static kestrel::CostDef {
    let costs: &'static [kestrel::CostDef] = <cartpole::Cartpole as Model<4, 1, 4>>::COSTS;
    costs.iter().find(|c| c.name == name).unwrap()
}

#[test]
fn the_cost_kernels_match_finite_differences() {
    let mut rng = common::rng(0x2E_0005);
    let upright = cost("upright");
    let calm = cost("calm");
    assert_eq!((upright.kind, calm.kind), (CostKind::LeastSquares, CostKind::General));
    assert!(!upright.stage_is_linear() && !upright.terminal_is_linear());
    let mut ls = CostKernels::<4, 1, 4>::new(upright).unwrap();
    let mut general = CostKernels::<4, 1, 4>::new(calm).unwrap();
    let (ny, ny_e) = (upright.ny, upright.ny_e);
    let mut worst = [Worst::default(); 8];
    let mut hess = DMatrix::zeros(5, 5);
    let mut hess_e = DMatrix::zeros(4, 4);
    let values = |n: usize| CostValues::<4, 1> {
        value: 0.0,
        dldx: SVector::zeros(),
        dldu: SVector::zeros(),
        hess: DMatrix::zeros(n, n),
    };
    let (mut l, mut l_e) = (values(5), values(4));
    for s in 0..SAMPLES {
        let x: CartX = common::random_cartpole_state(&mut rng);
        let u: CartU = common::random_cartpole_input(&mut rng);
        let p: CartP = common::random_cartpole_parameters(&mut rng);
        let w: CartW = join(&x, &u);

        // Least squares: Jacobians against differences of y; the Hessian of vᵀy
        // against differences of Jᵀv.
        let mut r = ResidualValues::new(ny, 4, 1);
        ls.residual_into(&x, &u, &p, &mut r).unwrap();
        let jac = SMatrix::<f64, 6, 5>::from_fn(|i, j| if j < 4 { r.dydx[(i, j)] } else { r.dydu[(i, j - 4)] });
        let fd = fd_jacobian(
            |w: &CartW| {
                let (x, u) = split::<4, 1, 5>(w);
                let mut r = ResidualValues::new(ny, 4, 1);
                ls.residual_into(&x, &u, &p, &mut r).map(|()| SVector::<f64, 6>::from_column_slice(r.y.as_slice()))
            },
            &w,
        )
        .unwrap();
        worst[0].record(s, worst_scaled_error(&jac, &fd));
        let v = DVector::from_fn(ny, |_, _| rng.random_range(-1.0..1.0));
        ls.residual_hessian_into(&x, &u, &p, &v, &mut hess).unwrap();
        let fd = fd_jacobian(
            |w: &CartW| {
                let (x, u) = split::<4, 1, 5>(w);
                let mut r = ResidualValues::new(ny, 4, 1);
                ls.residual_into(&x, &u, &p, &mut r)?;
                let (gx, gu) = (r.dydx.transpose() * &v, r.dydu.transpose() * &v);
                Ok::<_, kestrel::ModelError>(join(
                    &CartX::from_column_slice(gx.as_slice()),
                    &CartU::from_column_slice(gu.as_slice()),
                ))
            },
            &w,
        )
        .unwrap();
        worst[1].record(s, worst_scaled_error(&fixed::<5>(&hess), &fd));

        // The terminal residual, over x.
        let mut r_e = ResidualValues::new(ny_e, 4, 0);
        ls.terminal_residual_into(&x, &p, &mut r_e).unwrap();
        let fd = fd_jacobian(
            |x: &CartX| {
                let mut r = ResidualValues::new(ny_e, 4, 0);
                ls.terminal_residual_into(x, &p, &mut r).map(|()| SVector::<f64, 5>::from_column_slice(r.y.as_slice()))
            },
            &x,
        )
        .unwrap();
        worst[2].record(s, worst_scaled_error(&SMatrix::<f64, 5, 4>::from_column_slice(r_e.dydx.as_slice()), &fd));
        let v_e = DVector::from_fn(ny_e, |_, _| rng.random_range(-1.0..1.0));
        ls.terminal_residual_hessian_into(&x, &p, &v_e, &mut hess_e).unwrap();
        let fd = fd_jacobian(
            |x: &CartX| {
                let mut r = ResidualValues::new(ny_e, 4, 0);
                ls.terminal_residual_into(x, &p, &mut r)?;
                Ok::<_, kestrel::ModelError>(CartX::from_column_slice((r.dydx.transpose() * &v_e).as_slice()))
            },
            &x,
        )
        .unwrap();
        worst[3].record(s, worst_scaled_error(&fixed::<4>(&hess_e), &fd));

        // The general cost: gradient against differences of l, Hessian
        // against differences of the gradient; the same at the end.
        general.general_into(&x, &u, &p, &mut l).unwrap();
        let gradient = SMatrix::<f64, 1, 5>::from_fn(|_, j| if j < 4 { l.dldx[j] } else { l.dldu[j - 4] });
        let mut scratch = values(5);
        let fd = fd_jacobian(
            |w: &CartW| {
                let (x, u) = split::<4, 1, 5>(w);
                general.general_into(&x, &u, &p, &mut scratch).map(|()| SVector::<f64, 1>::new(scratch.value))
            },
            &w,
        )
        .unwrap();
        worst[4].record(s, worst_scaled_error(&gradient, &fd));
        let fd = fd_jacobian(
            |w: &CartW| {
                let (x, u) = split::<4, 1, 5>(w);
                general.general_into(&x, &u, &p, &mut scratch).map(|()| join(&scratch.dldx, &scratch.dldu))
            },
            &w,
        )
        .unwrap();
        worst[5].record(s, worst_scaled_error(&fixed::<5>(&l.hess), &fd));
        general.general_terminal_into(&x, &p, &mut l_e).unwrap();
        let mut scratch_e = values(4);
        let fd = fd_jacobian(
            |x: &CartX| {
                general.general_terminal_into(x, &p, &mut scratch_e).map(|()| SVector::<f64, 1>::new(scratch_e.value))
            },
            &x,
        )
        .unwrap();
        worst[6].record(s, worst_scaled_error(&l_e.dldx.transpose(), &fd));
        let fd =
            fd_jacobian(|x: &CartX| general.general_terminal_into(x, &p, &mut scratch_e).map(|()| scratch_e.dldx), &x)
                .unwrap();
        worst[7].record(s, worst_scaled_error(&fixed::<4>(&l_e.hess), &fd));
    }
    let names = [
        "residual Jacobian",
        "residual Hessian",
        "terminal residual Jacobian",
        "terminal residual Hessian",
        "general cost gradient",
        "general cost Hessian",
        "general terminal gradient",
        "general terminal Hessian",
    ];
    for (name, w) in names.iter().zip(&worst) {
        println!("cartpole {name}: worst {w:?}");
        assert!(w.within(TOLERANCE), "{name}: {w:?}");
    }
}

#[test]
fn the_quadrotor_tracking_cost_is_linear_and_is_the_benchmark_selection() {
    let costs: &'static [kestrel::CostDef] =
        <quadrotor::Quadrotor as Model<{ quadrotor::NX }, { quadrotor::NU }, { quadrotor::NP }>>::COSTS;
    let tracking = costs.iter().find(|c| c.name == "tracking").unwrap();
    assert!(tracking.stage_is_linear() && tracking.terminal_is_linear(), "emitted as constant matrices");
    assert!(tracking.stage.is_none() && tracking.terminal_kernel.is_none(), "no kernels for a linear residual");
    // y = [x; u], y_e = [r; q]: the benchmark's selection matrices.
    let (nx, nu) = (13, 4);
    let vx = DMatrix::from_column_slice(17, nx, tracking.vx.unwrap());
    let vu = DMatrix::from_column_slice(17, nu, tracking.vu.unwrap());
    let mut expected_vx = DMatrix::zeros(17, nx);
    expected_vx.view_mut((0, 0), (nx, nx)).fill_with_identity();
    let mut expected_vu = DMatrix::zeros(17, nu);
    expected_vu.view_mut((nx, 0), (nu, nu)).fill_with_identity();
    assert_eq!((vx, vu), (expected_vx, expected_vu));
    let vx_e = DMatrix::from_column_slice(7, nx, tracking.vx_e.unwrap());
    let rows = [0, 1, 2, 6, 7, 8, 9];
    assert_eq!(vx_e, DMatrix::from_fn(7, nx, |i, j| if rows[i] == j { 1.0 } else { 0.0 }));
}

/// `dx+/dp` against a fourth-order central difference in `p` whose step is
/// relative to each parameter (`1e-5 |p_j|`, at least 1e-8). The
/// quadrotor's inertias are ~1e-5 kg m², so the absolute step of
/// `fd_jacobian` would be a sizeable fraction of the value; and the
/// gyroscopic terms depend on the small differences `Iyy − Izz` etc., so
/// that even a 1e-3 relative step leaves a 3 % truncation error at some
/// points (measured), 1e-2 a wrong sign.
fn parameter_sensitivity<M, const NX: usize, const NU: usize, const NP: usize>(
    mut sample: impl FnMut() -> (SVector<f64, NX>, SVector<f64, NU>, SVector<f64, NP>),
    step: f64,
) -> Worst
where
    M: Model<NX, NU, NP>,
{
    let mut kernels = Kernels::<M, NX, NU, NP>::new().unwrap();
    assert!(kernels.has_parameter_sensitivity());
    let mut worst = Worst::default();
    let mut out = kestrel::ParameterSensitivities::<NX, NP>::default();
    for s in 0..SAMPLES {
        let (x, u, p) = sample();
        kernels.rk4_parameter_sensitivities_into(&x, &u, &p, step, &mut out).unwrap();
        // The value output is the plain RK4 step.
        let x_next = kernels.rk4(&x, &u, &p, step).unwrap();
        assert_eq!(out.x_next, x_next, "sample {s}");
        let mut fd = SMatrix::<f64, NX, NP>::zeros();
        for j in 0..NP {
            let h = 1e-5 * p[j].abs().max(1e-3);
            let mut at = |d: f64| {
                let mut q = p;
                q[j] += d;
                kernels.rk4(&x, &u, &q, step).unwrap()
            };
            let column = (at(-2.0 * h) - at(2.0 * h) + (at(h) - at(-h)) * 8.0) / (12.0 * h);
            fd.set_column(j, &column);
        }
        worst.record(s, worst_scaled_error(&out.dxdp, &fd));
    }
    worst
}

#[test]
fn the_parameter_sensitivity_matches_finite_differences() {
    let mut rng = common::rng(0x2E_0006);
    let quad = parameter_sensitivity::<quadrotor::Quadrotor, { quadrotor::NX }, { quadrotor::NU }, { quadrotor::NP }>(
        || {
            let mut p = common::random_quadrotor_parameters(&mut rng);
            // The torque disturbance too, about 10 % of the torque bounds.
            for i in [quadrotor::param::TAU_EXT_X, quadrotor::param::TAU_EXT_Y, quadrotor::param::TAU_EXT_Z] {
                p[i] = common::uniform(&mut rng, -1e-4, 1e-4);
            }
            (common::random_quadrotor_state(&mut rng), common::random_quadrotor_input(&mut rng, Vehicle::get()), p)
        },
        0.05,
    );
    println!("quadrotor: dx+/dp worst {quad:?}");
    assert!(quad.within(TOLERANCE), "{quad:?}");

    let mut rng = common::rng(0x2E_0007);
    let cart = parameter_sensitivity::<cartpole::Cartpole, { cartpole::NX }, { cartpole::NU }, { cartpole::NP }>(
        || {
            (
                common::random_cartpole_state(&mut rng),
                common::random_cartpole_input(&mut rng),
                common::random_cartpole_parameters(&mut rng),
            )
        },
        0.02,
    );
    println!("cartpole: dx+/dp worst {cart:?}");
    assert!(cart.within(TOLERANCE), "{cart:?}");
}
