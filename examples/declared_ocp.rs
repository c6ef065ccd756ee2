//! The constrained quadrotor OCP as the model file declares it
//! (`codegen/models/quadrotor.py`: cost `tracking`, rotor rows, soft tilt
//! and floor), its numbers changed by name, solved once from hover towards
//! a point 0.2 m up and 0.2 m sideways. Prints the cost and the rotor thrusts
//! of the first stage.
//!
//!     cargo run --release --example declared_ocp

use kestrel::Model;
use kestrel::nalgebra::SVector;
use kestrel::ocp::SoftPenalty;
use kestrel::sqp::SqpSettings;
use kestrel_app::models::quadrotor::{self, Quadrotor, state};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let (horizon, step) = (20, 0.05);
    // Rows, bounds and penalties with the model file's defaults; then the
    // declared least-squares cost, weights by output name.
    let ocp =
        quadrotor::Ocp::from_declaration(horizon, step, &Quadrotor::DEFAULT_PARAMETERS, &Quadrotor::declaration())?;
    let mut ocp = ocp.with_cost(&Quadrotor::COSTS[0])?;
    for name in ["px", "py", "pz"] {
        ocp.set_weight(name, 20.0)?;
        ocp.set_terminal_weight(name, 40.0)?;
    }
    // Any declared row by name, on all its stages or one stage at a time.
    ocp.set_all_bounds("tilt", 40f64.to_radians().cos(), f64::INFINITY)?;
    ocp.set_all_penalties("tilt", SoftPenalty { l1_lower: 200.0, l2_lower: 1000.0, ..SoftPenalty::default() })?;
    ocp.set_bounds(horizon, "pz", 0.1, f64::INFINITY)?;

    let mut x0 = SVector::<f64, { quadrotor::NX }>::zeros();
    x0[state::QW] = 1.0;
    ocp.set_x0(x0.as_slice())?;
    let hover_thrust = Quadrotor::DEFAULT_PARAMETERS[quadrotor::param::MASS]
        * Quadrotor::DEFAULT_PARAMETERS[quadrotor::param::GRAVITY];
    let mut yref = vec![0.0; quadrotor::NX + quadrotor::NU];
    (yref[state::PY], yref[state::PZ], yref[state::QW], yref[quadrotor::NX]) = (0.2, 0.2, 1.0, hover_thrust);
    for k in 0..horizon {
        ocp.set_yref(k, &yref)?;
    }
    ocp.set_yref_e(&[0.0, 0.2, 0.2, 1.0, 0.0, 0.0, 0.0])?;

    let mut solver = quadrotor::Solver::with_riccati(ocp, SqpSettings::default())?;
    solver.set_constant_guess(&x0, &SVector::from([hover_thrust, 0.0, 0.0, 0.0]))?;
    let report = solver.solve()?;
    let u0 = solver.inputs()[0];
    let (c, d) = solver.ocp().general_constraints();
    let thrusts = c * x0 + d * u0;
    println!("{:?} after {} iterations, cost {:.6}", report.status, report.sqp_iterations, solver.cost());
    println!("rotor thrusts at stage 0: {:.4?} N", thrusts.as_slice());
    Ok(())
}
