//! Checks that any generated model can run in its own tests: the same
//! verification kestrel's in-tree models get, in one call.
//!
//! - `ode_jac` (`df/dx`, `df/du`) against central finite differences of
//!   `ode`, and `rk4_sens` (`a`, `b`) against central differences of `rk4`;
//! - the values the derivative kernels return alongside against `ode` and
//!   `rk4`;
//! - `rk4` equals a classic RK4 step written over `ode`, and its one-step
//!   error against a fine integration shrinks by about 32 when the step is
//!   halved (fifth-order local error);
//! - bad inputs (NaN or infinite `x`, `u`, `p`, a step that is not positive,
//!   wrong slice lengths) are typed errors, and the kernels answer exactly
//!   as before afterwards.
//!
//! ```ignore
//! #[test]
//! fn car_kernels_are_verified() {
//!     let report = Checks::new(0.05).run::<Car, { car::NX }, { car::NU }, { car::NP }>(verify::around_defaults);
//!     println!("{}", report.as_ref().map_or_else(|e| e.to_string(), ToString::to_string));
//!     report.unwrap();
//! }
//! ```
//!
//! Error measure: the worst `|exact − estimate| / max(1, |exact|)` over all
//! entries and sample points.

use core::fmt;

use nalgebra::{SMatrix, SVector};

use crate::error::ModelError;
use crate::model::{Kernel, Kernels, Model};

/// A small deterministic generator (SplitMix64) for sample points, so the
/// checks need no random-number crate and repeat exactly for a seed.
#[derive(Debug, Clone)]
pub struct SampleRng(u64);

impl SampleRng {
    /// A generator with `seed`.
    #[must_use]
    pub fn new(seed: u64) -> Self {
        Self(seed)
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `[lo, hi)`.
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        // The top 53 bits as a fraction in [0, 1).
        let unit = (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
        lo + (hi - lo) * unit
    }
}

/// One sample point `(x, u, p)`.
pub type Point<const NX: usize, const NU: usize, const NP: usize> =
    (SVector<f64, NX>, SVector<f64, NU>, SVector<f64, NP>);

/// A sampler for models without structure to respect: `x` and `u` uniform
/// in `[-1, 1]`, each parameter its default times a factor in `[0.9, 1.1]`
/// (a default of 0 becomes a value in `[-0.1, 0.1]`).
pub fn around_defaults<M: Model<NX, NU, NP>, const NX: usize, const NU: usize, const NP: usize>(
    rng: &mut SampleRng,
) -> Point<NX, NU, NP> {
    let x = SVector::from_fn(|_, _| rng.uniform(-1.0, 1.0));
    let u = SVector::from_fn(|_, _| rng.uniform(-1.0, 1.0));
    let p = SVector::from_fn(|i, _| {
        let d = M::DEFAULT_PARAMETERS[i];
        if d == 0.0 { rng.uniform(-0.1, 0.1) } else { d * rng.uniform(0.9, 1.1) }
    });
    (x, u, p)
}

/// The per-entry step `h_j = cbrt(eps) max(1, |x_j|)` of a central
/// difference, which balances its `O(h²)` truncation against its
/// `eps |f| / h` rounding for functions and derivatives of order one.
#[must_use]
pub fn fd_step(xj: f64) -> f64 {
    f64::EPSILON.cbrt() * xj.abs().max(1.0)
}

/// Central-difference Jacobian `df/dx` at `x` with the step of [`fd_step`];
/// each column divides by the step actually taken in floating point.
pub fn fd_jacobian<const N: usize, const M: usize, E>(
    mut f: impl FnMut(&SVector<f64, N>) -> Result<SVector<f64, M>, E>,
    x: &SVector<f64, N>,
) -> Result<SMatrix<f64, M, N>, E> {
    let mut jac = SMatrix::<f64, M, N>::zeros();
    for j in 0..N {
        let h = fd_step(x[j]);
        let (mut xp, mut xm) = (*x, *x);
        xp[j] += h;
        xm[j] -= h;
        let step = xp[j] - xm[j];
        jac.set_column(j, &((f(&xp)? - f(&xm)?) / step));
    }
    Ok(jac)
}

/// The worst entry of `|exact − approx| / max(1, |exact|)` and its
/// `(row, column)`; NaN anywhere makes it NaN.
#[must_use]
pub fn worst_scaled_error<const R: usize, const C: usize>(
    exact: &SMatrix<f64, R, C>,
    approx: &SMatrix<f64, R, C>,
) -> (f64, (usize, usize)) {
    let mut worst = (0.0, (0, 0));
    for c in 0..C {
        for r in 0..R {
            let e = (exact[(r, c)] - approx[(r, c)]).abs() / exact[(r, c)].abs().max(1.0);
            if e.is_nan() || e > worst.0 {
                worst = (e, (r, c));
            }
        }
    }
    worst
}

/// A running maximum of an error over sample points, and where it was.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Worst {
    /// Largest error seen (NaN if any was NaN).
    pub error: f64,
    /// Sample index of it.
    pub sample: usize,
    /// Matrix entry `(row, column)` of it.
    pub entry: (usize, usize),
}

impl Worst {
    /// Records `(error, entry)` measured at sample `sample`.
    pub fn record(&mut self, sample: usize, (error, entry): (f64, (usize, usize))) {
        if !self.error.is_nan() && (error.is_nan() || error > self.error) {
            *self = Self { error, sample, entry };
        }
    }

    /// Whether the worst error is at most `tolerance` (never for NaN).
    #[must_use]
    pub fn within(&self, tolerance: f64) -> bool {
        self.error <= tolerance
    }
}

impl fmt::Display for Worst {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:.3e} (sample {}, entry {:?})", self.error, self.sample, self.entry)
    }
}

/// What to check and how strictly. [`Checks::new`] gives the tolerances
/// kestrel's own models are held to.
#[derive(Debug, Clone, PartialEq)]
pub struct Checks {
    /// Seed of the sample points.
    pub seed: u64,
    /// Sample points for the derivative and value checks.
    pub samples: usize,
    /// Worst scaled error of a derivative against central differences.
    pub fd_tolerance: f64,
    /// Worst scaled difference between values two kernels both return.
    pub value_tolerance: f64,
    /// RK4 step of the sensitivity checks (s): the OCP's shooting interval.
    pub step: f64,
    /// Sample points of the order check (each costs 2 × 1000 RK4 steps).
    pub order_points: usize,
    /// The step `h` whose error ratio `e(h) / e(h/2)` is asserted.
    pub order_step: f64,
    /// Accepted range of that ratio (32 for an exact `h⁵` law).
    pub order_ratio: (f64, f64),
    /// Generated `rk4` against RK4 written over `ode`.
    pub rk4_tolerance: f64,
}

impl Checks {
    /// The in-tree tolerances with sensitivity step `step`: 1000 points,
    /// derivatives to 1e-6, shared values to 1e-14, RK4 to 1e-13, 5 order
    /// points at `h = step / 2.5` with the ratio in `[24, 40]`.
    #[must_use]
    pub fn new(step: f64) -> Self {
        Self {
            seed: 0x5EED,
            samples: 1000,
            fd_tolerance: 1e-6,
            value_tolerance: 1e-14,
            step,
            order_points: 5,
            order_step: step / 2.5,
            order_ratio: (24.0, 40.0),
            rk4_tolerance: 1e-13,
        }
    }

    /// Runs every check on model `M` at points drawn by `sample`.
    ///
    /// # Errors
    /// [`VerifyError`] naming the first check that failed, with its worst
    /// error and where it occurred.
    pub fn run<M: Model<NX, NU, NP>, const NX: usize, const NU: usize, const NP: usize>(
        &self,
        mut sample: impl FnMut(&mut SampleRng) -> Point<NX, NU, NP>,
    ) -> Result<VerifyReport, VerifyError> {
        let fail = |check: &'static str, detail: String| VerifyError { model: M::NAME, check, detail };
        let model_error = |check: &'static str| move |e: ModelError| fail(check, e.to_string());
        let mut kernels = Kernels::<M, NX, NU, NP>::new().map_err(model_error("construction"))?;
        let mut report = VerifyReport { model: M::NAME, lines: Vec::new() };

        let mut rng = SampleRng::new(self.seed);
        let mut worst = [Worst::default(); 6];
        for i in 0..self.samples {
            let (x, u, p) = sample(&mut rng);
            let jac = kernels.ode_jacobians(&x, &u, &p).map_err(model_error("ode_jac"))?;
            let by_x = fd_jacobian(|x| kernels.ode(x, &u, &p), &x).map_err(model_error("ode"))?;
            let by_u = fd_jacobian(|u| kernels.ode(&x, u, &p), &u).map_err(model_error("ode"))?;
            worst[0].record(i, worst_scaled_error(&jac.dfdx, &by_x));
            worst[1].record(i, worst_scaled_error(&jac.dfdu, &by_u));
            let h = self.step;
            let sens = kernels.rk4_sensitivities(&x, &u, &p, h).map_err(model_error("rk4_sens"))?;
            let by_x = fd_jacobian(|x| kernels.rk4(x, &u, &p, h), &x).map_err(model_error("rk4"))?;
            let by_u = fd_jacobian(|u| kernels.rk4(&x, u, &p, h), &u).map_err(model_error("rk4"))?;
            worst[2].record(i, worst_scaled_error(&sens.a, &by_x));
            worst[3].record(i, worst_scaled_error(&sens.b, &by_u));
            let ode = kernels.ode(&x, &u, &p).map_err(model_error("ode"))?;
            let step = kernels.rk4(&x, &u, &p, h).map_err(model_error("rk4"))?;
            worst[4].record(i, worst_scaled_error(&ode, &jac.xdot));
            worst[5].record(i, worst_scaled_error(&step, &sens.x_next));
        }
        let derivative_checks = [
            ("ode_jac dfdx vs central differences of ode", self.fd_tolerance),
            ("ode_jac dfdu vs central differences of ode", self.fd_tolerance),
            ("rk4_sens a vs central differences of rk4", self.fd_tolerance),
            ("rk4_sens b vs central differences of rk4", self.fd_tolerance),
            ("ode_jac xdot vs ode", self.value_tolerance),
            ("rk4_sens x_next vs rk4", self.value_tolerance),
        ];
        for (w, (check, tolerance)) in worst.iter().zip(derivative_checks) {
            report.lines.push(format!("{check}: worst {w} (tolerance {tolerance:e})"));
            if !w.within(tolerance) {
                return Err(fail(check, format!("worst scaled error {w} exceeds {tolerance:e}")));
            }
        }

        let mut classic = Worst::default();
        for i in 0..self.samples {
            let (x, u, p) = sample(&mut rng);
            let generated = kernels.rk4(&x, &u, &p, self.step).map_err(model_error("rk4"))?;
            let hand = hand_rk4(&mut kernels, &x, &u, &p, self.step).map_err(model_error("ode"))?;
            classic.record(i, worst_scaled_error(&hand, &generated));
        }
        report.lines.push(format!("rk4 vs classic RK4 over ode: worst {classic} (tolerance {:e})", self.rk4_tolerance));
        if !classic.within(self.rk4_tolerance) {
            return Err(fail("rk4 vs classic RK4", format!("worst scaled error {classic}")));
        }

        // Where the one-step error is near the round-off of the reference
        // integration (nearly linear dynamics at that point), the ratio
        // says nothing: such points are reported and not asserted.
        let (lo, hi) = self.order_ratio;
        let mut asserted = 0;
        for i in 0..self.order_points {
            let (x, u, p) = sample(&mut rng);
            let h = self.order_step;
            let coarse = one_step_error(&mut kernels, &x, &u, &p, h).map_err(model_error("rk4 order"))?;
            let fine = one_step_error(&mut kernels, &x, &u, &p, h / 2.0).map_err(model_error("rk4 order"))?;
            let ratio = coarse / fine;
            let floor = ORDER_ERROR_FLOOR * x.amax().max(1.0);
            let line = format!("rk4 order, point {i}: error {coarse:.2e} -> {fine:.2e} at h = {h}, ratio {ratio:.2}");
            if fine < floor {
                report.lines.push(format!("{line} (below {floor:.0e}: round-off, not asserted)"));
                continue;
            }
            report.lines.push(line);
            asserted += 1;
            if !(lo..=hi).contains(&ratio) {
                return Err(fail(
                    "rk4 order",
                    format!(
                        "one-step error ratio {ratio:.2} for h = {h} -> {} at point {i}, expected {lo}..{hi}",
                        h / 2.0
                    ),
                ));
            }
        }
        if asserted == 0 && self.order_points > 0 {
            return Err(fail(
                "rk4 order",
                format!(
                    "the one-step error is below round-off at every point; raise `order_step` (now {})",
                    self.order_step
                ),
            ));
        }

        let (x, u, p) = sample(&mut rng);
        bad_inputs_are_rejected(&mut kernels, &x, &u, &p, self.step).map_err(|detail| fail("bad inputs", detail))?;
        report.lines.push("bad inputs: typed errors, kernels unchanged afterwards".into());
        Ok(report)
    }
}

/// What [`Checks::run`] measured, one line per check.
#[derive(Debug, Clone, PartialEq)]
pub struct VerifyReport {
    /// Model name.
    pub model: &'static str,
    /// One line per check, with its worst error.
    pub lines: Vec<String>,
}

impl fmt::Display for VerifyReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for line in &self.lines {
            writeln!(f, "{}: {line}", self.model)?;
        }
        Ok(())
    }
}

/// A failed check.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("model `{model}`, check `{check}`: {detail}")]
pub struct VerifyError {
    /// Model name.
    pub model: &'static str,
    /// Which check.
    pub check: &'static str,
    /// What went wrong.
    pub detail: String,
}

/// `x + h/6 (k1 + 2 k2 + 2 k3 + k4)` over the generated `ode`.
///
/// # Errors
/// Any [`ModelError`] of `ode`.
pub fn hand_rk4<M: Model<NX, NU, NP>, const NX: usize, const NU: usize, const NP: usize>(
    kernels: &mut Kernels<M, NX, NU, NP>,
    x: &SVector<f64, NX>,
    u: &SVector<f64, NU>,
    p: &SVector<f64, NP>,
    h: f64,
) -> Result<SVector<f64, NX>, ModelError> {
    let k1 = kernels.ode(x, u, p)?;
    let k2 = kernels.ode(&(x + k1 * (h / 2.0)), u, p)?;
    let k3 = kernels.ode(&(x + k2 * (h / 2.0)), u, p)?;
    let k4 = kernels.ode(&(x + k3 * h), u, p)?;
    Ok(x + (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0))
}

/// One-step errors below this (times `max(1, |x|)`) are round-off of the
/// reference integration rather than truncation error.
const ORDER_ERROR_FLOOR: f64 = 1e-11;

/// Substeps of the reference integration over one step: its error is
/// `1000⁴` times below the one-step error under test.
const REFERENCE_SUBSTEPS: usize = 1000;

/// Largest absolute entry of the generated `rk4`'s one-step error against
/// 1000 classic RK4 steps of `h / 1000`.
///
/// # Errors
/// Any [`ModelError`].
pub fn one_step_error<M: Model<NX, NU, NP>, const NX: usize, const NU: usize, const NP: usize>(
    kernels: &mut Kernels<M, NX, NU, NP>,
    x: &SVector<f64, NX>,
    u: &SVector<f64, NU>,
    p: &SVector<f64, NP>,
    h: f64,
) -> Result<f64, ModelError> {
    let step = kernels.rk4(x, u, p, h)?;
    let dt = h / REFERENCE_SUBSTEPS as f64;
    let mut reference = *x;
    for _ in 0..REFERENCE_SUBSTEPS {
        reference = hand_rk4(kernels, &reference, u, p, dt)?;
    }
    Ok((step - reference).amax())
}

/// Every bad input gives its typed error, and the kernels give bit-identical
/// answers afterwards.
fn bad_inputs_are_rejected<M: Model<NX, NU, NP>, const NX: usize, const NU: usize, const NP: usize>(
    kernels: &mut Kernels<M, NX, NU, NP>,
    x: &SVector<f64, NX>,
    u: &SVector<f64, NU>,
    p: &SVector<f64, NP>,
    h: f64,
) -> Result<(), String> {
    // kestrel-build rejects such a model; a hand-made one gets an error, not
    // a panic at the indices below.
    if NX == 0 || NU == 0 {
        return Err(format!("a model needs at least one state and one input, this one has {NX} and {NU}"));
    }
    let before = kernels.rk4_sensitivities(x, u, p, h).map_err(|e| e.to_string())?;
    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        let (mut bx, mut bu, mut bp) = (*x, *u, *p);
        bx[NX - 1] = bad;
        bu[0] = bad;
        let mut cases = vec![("x", kernels.rk4(&bx, u, p, h)), ("u", kernels.rk4(x, &bu, p, h))];
        if NP > 0 {
            bp[0] = bad;
            cases.push(("p", kernels.rk4(x, u, &bp, h)));
        }
        for (what, result) in cases {
            match result {
                Err(ModelError::NonFinite { what: w, .. }) if w == what => {}
                other => return Err(format!("`{what}` holding {bad}: expected a non-finite error, got {other:?}")),
            }
        }
        if !matches!(kernels.ode_jacobians(&bx, u, p), Err(ModelError::NonFinite { what: "x", .. })) {
            return Err(format!("ode_jacobians accepted `x` holding {bad}"));
        }
    }
    for h in [0.0, -h, f64::NAN, f64::INFINITY] {
        if !matches!(kernels.rk4_sensitivities(x, u, p, h), Err(ModelError::Step(_))) {
            return Err(format!("rk4_sensitivities accepted the step {h}"));
        }
    }
    let short = vec![0.0; NX - 1];
    let mut out = vec![0.0; NX];
    match kernels.eval_raw(Kernel::Ode, &[&short, u.as_slice(), p.as_slice()], &mut [&mut out]) {
        Err(ModelError::Dimension { .. }) => {}
        other => return Err(format!("eval_raw with a short `x`: expected a dimension error, got {other:?}")),
    }
    match kernels.eval_raw(Kernel::Ode, &[x.as_slice(), u.as_slice()], &mut [&mut out]) {
        Err(ModelError::Arity { .. }) => {}
        other => return Err(format!("eval_raw with a missing input: expected an arity error, got {other:?}")),
    }
    let after = kernels.rk4_sensitivities(x, u, p, h).map_err(|e| e.to_string())?;
    if after != before {
        return Err("the kernels answer differently after the bad inputs".into());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The difference helper on a function with a known Jacobian whose
    /// entries differ in scale by 4e4 (like `1 / inertia`), and the error
    /// measure on a wrong and a NaN Jacobian.
    #[test]
    fn central_differences_recover_an_analytic_jacobian() {
        let f = |x: &SVector<f64, 3>| {
            Ok::<_, ()>(SVector::<f64, 2>::new(x[0].sin() * x[1].powi(3), 4e4 * x[2] + (0.5 * x[1]).exp()))
        };
        let exact = |x: &SVector<f64, 3>| {
            SMatrix::<f64, 2, 3>::new(
                x[0].cos() * x[1].powi(3),
                3.0 * x[0].sin() * x[1].powi(2),
                0.0,
                0.0,
                0.5 * (0.5 * x[1]).exp(),
                4e4,
            )
        };
        let mut rng = SampleRng::new(0xFD_0001);
        let mut worst = Worst::default();
        for i in 0..1000 {
            let mut x = SVector::<f64, 3>::from_fn(|_, _| rng.uniform(-3.0, 3.0));
            x[2] *= 2e-3;
            worst.record(i, worst_scaled_error(&exact(&x), &fd_jacobian(f, &x).unwrap()));
        }
        assert!(worst.within(1e-8), "central differences: {worst}");
        let x = SVector::<f64, 3>::new(0.3, 1.7, -0.4);
        let mut wrong = exact(&x);
        wrong[(0, 1)] *= 1.0 + 1e-5;
        let (error, entry) = worst_scaled_error(&wrong, &fd_jacobian(f, &x).unwrap());
        assert!(error > 1e-6 && entry == (0, 1), "perturbation not detected: {error:e} at {entry:?}");
        wrong[(1, 2)] = f64::NAN;
        let mut nan = Worst::default();
        nan.record(0, worst_scaled_error(&wrong, &exact(&x)));
        nan.record(1, (0.5, (0, 0)));
        assert!(nan.error.is_nan() && !nan.within(1.0));
    }

    #[test]
    fn the_generator_is_uniform_and_repeatable() {
        let (mut a, mut b) = (SampleRng::new(7), SampleRng::new(7));
        let draws: Vec<f64> = (0..10_000).map(|_| a.uniform(-1.0, 1.0)).collect();
        assert!(draws.iter().zip((0..10_000).map(|_| b.uniform(-1.0, 1.0))).all(|(x, y)| *x == y));
        assert!(draws.iter().all(|v| (-1.0..1.0).contains(v)));
        let mean = draws.iter().sum::<f64>() / draws.len() as f64;
        assert!(mean.abs() < 0.03, "mean {mean}");
    }
}
