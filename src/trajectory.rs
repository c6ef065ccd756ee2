//! Time-parameterised reference trajectories.
//!
//! The formulas are those of the `[trajectory.*]` comments of
//! `data/benchmark/quadrotor.toml`, written in the same order of floating-point
//! operations as the acados anchor's `trajectories.py`, so that
//! `reference/trajectory_samples.json` is reproduced to round-off (the
//! integration test `tests/trajectories.rs` checks 1e-12).
//!
//! Every trajectory starts and ends at rest. Outside `[0, duration]` the
//! reference is held: `r(t) = r(0)` for `t < 0`, `r(t) = r(duration)` with
//! `v = 0` for `t > duration`, so that an OCP horizon that runs past the end
//! sees a hover. Build one from the benchmark with
//! [`BenchmarkSpec::trajectory`](crate::spec::BenchmarkSpec::trajectory).

use core::f64::consts::PI;

use kestrel::nalgebra::Vector3;

/// Quintic smoothstep `s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5` on `[0, 1]`:
/// `s(0) = 0`, `s(1) = 1`, first and second derivatives zero at both ends.
///
/// Not clamped: callers clamp `tau` where the formulas say so.
#[must_use]
pub fn smoothstep(tau: f64) -> f64 {
    // Horner form, as the anchor evaluates it.
    tau.powi(3) * (10.0 + tau * (-15.0 + 6.0 * tau))
}

/// `s'(tau) = 30 tau^2 (1 - tau)^2`, the derivative of [`smoothstep`].
#[must_use]
pub fn smoothstep_deriv(tau: f64) -> f64 {
    30.0 * tau.powi(2) * (1.0 - tau).powi(2)
}

/// `s''(tau) = 60 tau (1 - tau) (1 - 2 tau)`, the second derivative of
/// [`smoothstep`].
#[must_use]
pub fn smoothstep_deriv2(tau: f64) -> f64 {
    60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau)
}

/// `S(tau) = 2.5 tau^4 - 3 tau^5 + tau^6`, the integral of [`smoothstep`]
/// from 0 (`S(1) = 1/2`); the phase of the lemniscate's ramps.
#[must_use]
pub fn smoothstep_integral(tau: f64) -> f64 {
    tau.powi(4) * (2.5 + tau * (-3.0 + tau))
}

/// One sample of a reference: position and velocity (`v = dr/dt` exactly).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RefPoint {
    /// Desired position `r_des(t)` (m, world frame).
    pub r: Vector3<f64>,
    /// Desired velocity `v_des(t)` (m/s, world frame).
    pub v: Vector3<f64>,
}

/// Quintic point-to-point move, then hover (`kind = "quintic_line"`):
/// `r = start + (end - start) s(t / move_duration)`.
#[derive(Debug, Clone, PartialEq)]
pub struct QuinticLine {
    /// Position at `t = 0`.
    pub start: Vector3<f64>,
    /// Position from `t = move_duration` on.
    pub end: Vector3<f64>,
    /// Length of the move (s, > 0).
    pub move_duration: f64,
    /// Total length including the final hover (s, >= `move_duration`).
    pub duration: f64,
    /// Yaw of the reference (rad); the benchmark requires 0.
    pub yaw: f64,
}

impl QuinticLine {
    /// Reference at `t` in `[0, duration]` (no hold logic).
    fn eval(&self, t: f64) -> RefPoint {
        quintic_segment(&self.start, &self.end, self.move_duration, t)
    }
}

/// Quintic ascent to the circle, laps on a circle, hover
/// (`kind = "ascend_circle"`).
#[derive(Debug, Clone, PartialEq)]
pub struct AscendCircle {
    /// Position at `t = 0` (on the ground, at rest).
    pub start: Vector3<f64>,
    /// Length of the ascent `Ta` (s, > 0).
    pub ascent_duration: f64,
    /// Centre of the circle (horizontal plane).
    pub center: Vector3<f64>,
    /// Radius (m, > 0); the circle starts and ends at `center + radius e_x`.
    pub radius: f64,
    /// Number of laps (>= 1).
    pub laps: u32,
    /// Duration of one lap (s, > 0); the angle follows one quintic over all
    /// laps, so this is the mean, not the cruise, lap time.
    pub lap_duration: f64,
    /// Hover at the top after the laps (s, >= 0).
    pub hover_duration: f64,
}

impl AscendCircle {
    /// Start of the circle, `top = center + radius e_x`.
    #[must_use]
    pub fn top(&self) -> Vector3<f64> {
        self.center + Vector3::new(self.radius, 0.0, 0.0)
    }

    /// Time on the circle, `Tc = laps * lap_duration`.
    #[must_use]
    pub fn circle_duration(&self) -> f64 {
        self.lap_duration * f64::from(self.laps)
    }

    /// `Ta + Tc + hover_duration`.
    #[must_use]
    pub fn duration(&self) -> f64 {
        self.ascent_duration + self.circle_duration() + self.hover_duration
    }

    fn eval(&self, t: f64) -> RefPoint {
        let ta = self.ascent_duration;
        if t < ta {
            return quintic_segment(&self.start, &self.top(), ta, t);
        }
        let tc = self.circle_duration();
        let total_angle = 2.0 * PI * f64::from(self.laps);
        // Clamped: the hover after the laps holds beta = 2 pi laps.
        let tau = ((t - ta) / tc).min(1.0);
        let beta = total_angle * smoothstep(tau);
        let beta_rate = total_angle * smoothstep_deriv(tau) / tc;
        let (sb, cb) = beta.sin_cos();
        RefPoint {
            r: self.center + self.radius * Vector3::new(cb, sb, 0.0),
            v: self.radius * beta_rate * Vector3::new(-sb, cb, 0.0),
        }
    }
}

/// 3-D figure eight: Gerono lemniscate in x-y, cosine in z, with smooth
/// spin-up and spin-down of the phase (`kind = "lemniscate3d"`).
#[derive(Debug, Clone, PartialEq)]
pub struct Lemniscate3d {
    /// Centre of the figure.
    pub center: Vector3<f64>,
    /// `(a_x, a_y, a_z)` (m): `r = center + (a_x sin th, a_y sin 2th, a_z cos th)`.
    pub amplitude: Vector3<f64>,
    /// Lap period at the cruise rate (s, > 0).
    pub lap_period: f64,
    /// Number of laps (>= 1); the phase ends at `2 pi laps`.
    pub laps: u32,
    /// Length of each of the spin-up and spin-down ramps `Tr` (s, > 0,
    /// `<= laps * lap_period`).
    pub ramp_duration: f64,
    /// Hover after the spin-down (s, >= 0).
    pub hover_duration: f64,
}

impl Lemniscate3d {
    /// Cruise time at constant rate, `Tc = laps * lap_period - Tr`.
    #[must_use]
    pub fn cruise_duration(&self) -> f64 {
        f64::from(self.laps) * self.lap_period - self.ramp_duration
    }

    /// `2 Tr + Tc + hover_duration`.
    #[must_use]
    pub fn duration(&self) -> f64 {
        2.0 * self.ramp_duration + self.cruise_duration() + self.hover_duration
    }

    /// Phase `theta(t)` and its rate, as in the toml.
    #[must_use]
    pub fn phase(&self, t: f64) -> (f64, f64) {
        let w = 2.0 * PI / self.lap_period;
        let tr = self.ramp_duration;
        let tc = self.cruise_duration();
        let total = 2.0 * PI * f64::from(self.laps);
        if t < tr {
            let tau = t / tr;
            (w * tr * smoothstep_integral(tau), w * smoothstep(tau))
        } else if t < tr + tc {
            (w * tr / 2.0 + w * (t - tr), w)
        } else if t < 2.0 * tr + tc {
            let tau = (2.0 * tr + tc - t) / tr;
            (total - w * tr * smoothstep_integral(tau), w * smoothstep(tau))
        } else {
            (total, 0.0)
        }
    }

    fn eval(&self, t: f64) -> RefPoint {
        let (th, th_rate) = self.phase(t);
        let (s, c) = th.sin_cos();
        let (s2, c2) = (2.0 * th).sin_cos();
        let a = &self.amplitude;
        let dr_dth = Vector3::new(a.x * c, 2.0 * a.y * c2, -a.z * s);
        RefPoint { r: self.center + Vector3::new(a.x * s, a.y * s2, a.z * c), v: dr_dth * th_rate }
    }
}

/// A reference trajectory of the benchmark, one variant per `kind`
/// (`line_with_wind` flies its base line and has no variant of its own).
#[derive(Debug, Clone, PartialEq)]
pub enum Trajectory {
    /// `kind = "quintic_line"`.
    Line(QuinticLine),
    /// `kind = "ascend_circle"`.
    AscendCircle(AscendCircle),
    /// `kind = "lemniscate3d"`.
    Lemniscate(Lemniscate3d),
}

impl Trajectory {
    /// `r_des(t)`, `v_des(t)`. Held outside `[0, duration]`: `t < 0` gives the
    /// start at rest, `t > duration` gives `r_des(duration)` with `v = 0`.
    /// A NaN `t` gives NaN.
    #[must_use]
    pub fn sample(&self, t: f64) -> RefPoint {
        if t.is_nan() {
            // The piecewise formulas would silently pick a branch.
            let nan = Vector3::repeat(f64::NAN);
            return RefPoint { r: nan, v: nan };
        }
        let duration = self.duration();
        let tc = t.clamp(0.0, duration);
        let mut p = match self {
            Self::Line(l) => l.eval(tc),
            Self::AscendCircle(c) => c.eval(tc),
            Self::Lemniscate(l) => l.eval(tc),
        };
        // Valid specs end at rest anyway; forcing 0 keeps the hold exact
        // whatever round-off the formulas leave at the end point.
        if t > duration {
            p.v = Vector3::zeros();
        }
        p
    }

    /// Length of the trajectory (s); the reference is held afterwards.
    #[must_use]
    pub fn duration(&self) -> f64 {
        match self {
            Self::Line(l) => l.duration,
            Self::AscendCircle(c) => c.duration(),
            Self::Lemniscate(l) => l.duration(),
        }
    }

    /// `r_des(0)`, where the closed loop starts at rest.
    #[must_use]
    pub fn start(&self) -> Vector3<f64> {
        match self {
            Self::Line(l) => l.start,
            Self::AscendCircle(c) => c.start,
            Self::Lemniscate(l) => l.center + Vector3::new(0.0, 0.0, l.amplitude.z),
        }
    }

    /// Reference yaw (rad): the line's `yaw` field, 0 for the other kinds.
    #[must_use]
    pub fn yaw(&self) -> f64 {
        match self {
            Self::Line(l) => l.yaw,
            Self::AscendCircle(_) | Self::Lemniscate(_) => 0.0,
        }
    }

    /// The toml `kind` this trajectory was built from.
    #[must_use]
    pub fn kind(&self) -> &'static str {
        match self {
            Self::Line(_) => "quintic_line",
            Self::AscendCircle(_) => "ascend_circle",
            Self::Lemniscate(_) => "lemniscate3d",
        }
    }
}

/// The curve of a trajectory as a polyline, for the distance of a point to
/// the *path* (the nearest point of the whole curve), whatever the time.
#[derive(Debug, Clone, PartialEq)]
pub struct PathCurve {
    points: Vec<Vector3<f64>>,
    /// Bounding sphere `(centre, radius)` of each run of [`CHUNK`] segments,
    /// so that a query skips the runs that cannot hold the nearest point.
    chunks: Vec<(Vector3<f64>, f64)>,
}

/// Segments per bounding sphere of a [`PathCurve`].
const CHUNK: usize = 64;

/// Time step (s) of [`PathCurve::of`]: at the benchmark's fastest reference
/// (8 m/s) a chord of 8 mm on a 1 m circle is 8 µm off the arc.
pub const PATH_SAMPLE_STEP: f64 = 1e-3;

/// Most points of one [`PathCurve`]: longer trajectories are sampled more
/// coarsely.
pub const MAX_PATH_POINTS: usize = 100_000;

impl PathCurve {
    /// Samples `traj` every [`PATH_SAMPLE_STEP`] over `[0, duration]` (at
    /// most [`MAX_PATH_POINTS`] points), dropping repeated points (hovers).
    #[must_use]
    pub fn of(traj: &Trajectory) -> Self {
        let duration = traj.duration();
        let n = ((duration / PATH_SAMPLE_STEP).ceil() as usize).clamp(1, MAX_PATH_POINTS - 1);
        let mut points: Vec<Vector3<f64>> = Vec::with_capacity(n + 1);
        for i in 0..=n {
            let r = traj.sample(duration * i as f64 / n as f64).r;
            if points.last().is_none_or(|last| (r - last).norm() > 1e-12) {
                points.push(r);
            }
        }
        let chunks = (0..points.len().saturating_sub(1).max(1))
            .step_by(CHUNK)
            .map(|start| {
                let run = &points[start..(start + CHUNK + 1).min(points.len())];
                let centre = run.iter().sum::<Vector3<f64>>() / run.len() as f64;
                let radius = run.iter().map(|p| (p - centre).norm()).fold(0.0, f64::max);
                (centre, radius)
            })
            .collect();
        Self { points, chunks }
    }

    /// The polyline's vertices.
    #[must_use]
    pub fn points(&self) -> &[Vector3<f64>] {
        &self.points
    }

    /// Distance from `p` to the nearest point of the curve (NaN for a
    /// non-finite `p`).
    #[must_use]
    pub fn distance(&self, p: &Vector3<f64>) -> f64 {
        if !p.iter().all(|v| v.is_finite()) {
            return f64::NAN;
        }
        let chunk_distance = |c: usize| {
            let run = &self.points[c * CHUNK..(c * CHUNK + CHUNK + 1).min(self.points.len())];
            let mut best = (p - run[0]).norm_squared();
            for w in run.windows(2) {
                let d = w[1] - w[0];
                let len2 = d.norm_squared();
                let tau = if len2 > 0.0 { ((p - w[0]).dot(&d) / len2).clamp(0.0, 1.0) } else { 0.0 };
                best = best.min((p - (w[0] + d * tau)).norm_squared());
            }
            best.sqrt()
        };
        // Lower bound of each run: distance to its sphere. The run with the
        // smallest bound first, then only the runs that could beat it.
        let bound = |c: usize| {
            let (centre, radius) = &self.chunks[c];
            ((p - centre).norm() - radius).max(0.0)
        };
        let first = (0..self.chunks.len()).min_by(|&a, &b| bound(a).total_cmp(&bound(b))).unwrap_or(0);
        let mut best = chunk_distance(first);
        for c in 0..self.chunks.len() {
            if c != first && bound(c) < best {
                best = best.min(chunk_distance(c));
            }
        }
        best
    }
}

/// `p0 + (p1 - p0) s(t / T)` and its velocity, `tau` clamped to `[0, 1]`.
fn quintic_segment(p0: &Vector3<f64>, p1: &Vector3<f64>, duration: f64, t: f64) -> RefPoint {
    let d = p1 - p0;
    let tau = (t / duration).clamp(0.0, 1.0);
    RefPoint { r: p0 + d * smoothstep(tau), v: d * smoothstep_deriv(tau) / duration }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line() -> Trajectory {
        Trajectory::Line(QuinticLine {
            start: Vector3::new(0.0, 0.0, 0.0),
            end: Vector3::new(1.0, 2.0, 3.0),
            move_duration: 2.0,
            duration: 4.0,
            yaw: 0.0,
        })
    }

    fn circle() -> AscendCircle {
        AscendCircle {
            start: Vector3::new(1.0, 0.0, 0.0),
            ascent_duration: 1.0,
            center: Vector3::new(0.0, 0.0, 1.0),
            radius: 1.0,
            laps: 2,
            lap_duration: 5.0,
            hover_duration: 1.0,
        }
    }

    fn lemniscate() -> Lemniscate3d {
        Lemniscate3d {
            center: Vector3::new(0.0, 0.0, 1.0),
            amplitude: Vector3::new(1.0, 0.5, 0.25),
            lap_period: 4.5,
            laps: 2,
            ramp_duration: 2.0,
            hover_duration: 1.0,
        }
    }

    fn all() -> [Trajectory; 3] {
        [line(), Trajectory::AscendCircle(circle()), Trajectory::Lemniscate(lemniscate())]
    }

    /// Central difference of `f` at `x`.
    fn fd(f: impl Fn(f64) -> f64, x: f64) -> f64 {
        let h = 1e-6;
        (f(x + h) - f(x - h)) / (2.0 * h)
    }

    #[test]
    fn smoothstep_end_conditions_and_derivatives() {
        assert_eq!(smoothstep(0.0), 0.0);
        assert_eq!(smoothstep(1.0), 1.0);
        assert_eq!(smoothstep(0.5), 0.5);
        for end in [0.0, 1.0] {
            assert_eq!(smoothstep_deriv(end), 0.0);
            assert_eq!(smoothstep_deriv2(end), 0.0);
        }
        assert_eq!(smoothstep_integral(0.0), 0.0);
        assert!((smoothstep_integral(1.0) - 0.5).abs() < 1e-15);
        for tau in [0.1, 0.3, 0.5, 0.77, 0.95] {
            assert!((fd(smoothstep, tau) - smoothstep_deriv(tau)).abs() < 1e-8, "s' at {tau}");
            assert!((fd(smoothstep_deriv, tau) - smoothstep_deriv2(tau)).abs() < 1e-7, "s'' at {tau}");
            assert!((fd(smoothstep_integral, tau) - smoothstep(tau)).abs() < 1e-8, "S' at {tau}");
        }
    }

    #[test]
    fn line_endpoints_and_peak_speed() {
        let tr = line();
        assert_eq!(tr.sample(0.0).r, Vector3::zeros());
        assert_eq!(tr.sample(2.0).r, Vector3::new(1.0, 2.0, 3.0));
        assert_eq!(tr.sample(3.0).v, Vector3::zeros());
        // s'(1/2) = 30/16: peak speed |d| * 1.875 / T at the midpoint.
        let mid = tr.sample(1.0);
        assert!((mid.v - Vector3::new(1.0, 2.0, 3.0) * (1.875 / 2.0)).norm() < 1e-15);
        assert_eq!(tr.start(), Vector3::zeros());
        assert_eq!(tr.kind(), "quintic_line");
    }

    #[test]
    fn hold_outside_the_time_range() {
        for tr in all() {
            let end = tr.sample(tr.duration());
            for t in [tr.duration() + 1e-9, tr.duration() + 1.0, 1e9, f64::INFINITY] {
                let p = tr.sample(t);
                assert_eq!(p.r, end.r, "{} at {t}", tr.kind());
                assert_eq!(p.v, Vector3::zeros());
            }
            assert!(end.v.norm() < 1e-15, "{} ends at rest", tr.kind());
            for t in [-1e-9, -1.0, f64::NEG_INFINITY] {
                let p = tr.sample(t);
                assert_eq!(p.r, tr.start());
                assert_eq!(p.v, Vector3::zeros());
            }
            assert!((tr.sample(0.0).r - tr.start()).norm() < 1e-15);
            let p = tr.sample(f64::NAN);
            assert!(p.r.iter().chain(&p.v).all(|x| x.is_nan()));
        }
    }

    #[test]
    fn circle_joins_the_ascent_and_holds_the_top() {
        let c = circle();
        assert_eq!(c.duration(), 12.0);
        let tr = Trajectory::AscendCircle(c.clone());
        let before = tr.sample(c.ascent_duration - 1e-12);
        let at = tr.sample(c.ascent_duration);
        assert!((before.r - c.top()).norm() < 1e-9);
        assert!((at.r - c.top()).norm() < 1e-15);
        assert_eq!(at.v, Vector3::zeros());
        // After the laps (during the hover) the vehicle is back at the top.
        let hover = tr.sample(c.ascent_duration + c.circle_duration() + 0.5);
        assert!((hover.r - c.top()).norm() < 1e-14);
        assert_eq!(hover.v.norm(), 0.0);
        // On the circle: radius and altitude are constant, v is tangent.
        for t in [1.5, 3.0, 6.0, 9.9] {
            let p = tr.sample(t);
            let d = p.r - c.center;
            assert!((d.norm() - c.radius).abs() < 1e-14);
            assert!(d.dot(&p.v).abs() < 1e-14);
        }
    }

    #[test]
    fn lemniscate_phase_is_continuous_and_smooth() {
        let l = lemniscate();
        assert_eq!(l.duration(), 12.0);
        let tr = l.ramp_duration;
        let tc = l.cruise_duration();
        for knot in [tr, tr + tc, 2.0 * tr + tc] {
            let (a, ra) = l.phase(knot - 1e-10);
            let (b, rb) = l.phase(knot);
            assert!((a - b).abs() < 1e-8, "theta jumps at {knot}");
            assert!((ra - rb).abs() < 1e-8, "theta' jumps at {knot}");
        }
        assert_eq!(l.phase(2.0 * tr + tc).0, 4.0 * PI);
        for t in [0.5, 1.9, 2.1, 6.0, 9.0, 10.5] {
            assert!((fd(|t| l.phase(t).0, t) - l.phase(t).1).abs() < 1e-7, "theta' at {t}");
        }
        let traj = Trajectory::Lemniscate(l);
        assert_eq!(traj.start(), Vector3::new(0.0, 0.0, 1.25));
        assert!((traj.sample(11.5).r - traj.start()).norm() < 1e-14);
    }

    #[test]
    fn velocity_is_the_derivative_of_position() {
        for tr in all() {
            let n = 400;
            for i in 0..=n {
                let t = -0.5 + (tr.duration() + 1.0) * f64::from(i) / f64::from(n);
                let v = tr.sample(t).v;
                for k in 0..3 {
                    let d = fd(|t| tr.sample(t).r[k], t);
                    assert!((d - v[k]).abs() < 1e-6, "{} v[{k}] at {t}: {d} vs {}", tr.kind(), v[k]);
                }
            }
        }
    }

    #[test]
    fn path_distance_is_to_the_curve_not_to_the_clock() {
        let c = circle();
        let path = PathCurve::of(&Trajectory::AscendCircle(c.clone()));
        // On the circle at any angle, whatever the time: distance 0.
        for beta in [0.3_f64, 2.0, 4.5] {
            let p = c.center + c.radius * Vector3::new(beta.cos(), beta.sin(), 0.0);
            assert!(path.distance(&p) < 1e-5, "beta {beta}: {}", path.distance(&p));
        }
        // At the centre: one radius; above the centre by h: sqrt(r^2 + h^2).
        assert!((path.distance(&c.center) - c.radius).abs() < 1e-5);
        let above = c.center + Vector3::new(0.0, 0.0, 0.5);
        assert!((path.distance(&above) - (1.0_f64 + 0.25).sqrt()).abs() < 1e-5);
        // The ascent is part of the path: its midpoint, and beside it.
        let mid = 0.5 * (c.start + c.top());
        assert!(path.distance(&mid) < 1e-9);
        assert!((path.distance(&(mid + Vector3::new(0.0, 0.2, 0.0))) - 0.2).abs() < 1e-9);
        assert!(path.distance(&Vector3::new(f64::NAN, 0.0, 0.0)).is_nan());
        // The same as the nearest of all segments, brute force.
        let brute = |p: &Vector3<f64>| {
            path.points()
                .windows(2)
                .map(|w| {
                    let d = w[1] - w[0];
                    let tau = ((p - w[0]).dot(&d) / d.norm_squared()).clamp(0.0, 1.0);
                    (p - (w[0] + d * tau)).norm()
                })
                .fold(f64::INFINITY, f64::min)
        };
        for i in 0..200 {
            let a = f64::from(i) * 0.37;
            let p = Vector3::new(1.5 * a.cos(), 1.3 * (1.7 * a).sin(), 1.0 + 0.8 * (0.3 * a).sin());
            assert!((path.distance(&p) - brute(&p)).abs() < 1e-12, "at {p:?}");
        }
        // The hovers add no repeated vertices.
        assert!(path.points().windows(2).all(|w| (w[1] - w[0]).norm() > 0.0));
    }

    #[test]
    fn yaw_is_reported() {
        let [l, c, m] = all();
        assert_eq!(l.yaw(), 0.0);
        assert_eq!(c.yaw(), 0.0);
        assert_eq!(m.yaw(), 0.0);
    }
}
