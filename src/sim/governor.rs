//! A reference governor: slows the clock of the reference when the vehicle
//! cannot keep up, so that it traces the whole path as fast as it can
//! instead of falling behind the clock and cutting corners.
//!
//! # Why a governor over the time parameter
//!
//! The reference `r(s)` of a [`Trajectory`](crate::trajectory::Trajectory)
//! is followed at a governed time `s` with `ṡ ∈ [rate_min, 1]` instead of
//! `s = t`; each OCP stage `k` gets `r(s + ṡ k h)` with the velocity scaled
//! by `ṡ` (the reference has no acceleration channel: the input reference
//! is hover). That needs nothing of the trajectory but its samples, keeps
//! the OCP as it is (no extra state, no new cost terms, nothing to
//! regenerate), and with `ṡ = 1` it is the time-parameterised reference to
//! the bit. Progress as an extra OCP state (MPCC-style contouring) would
//! find faster laps, but needs a path parameterisation by arc length, a
//! new model and new cost rows, and changes the benchmark's OCP.
//!
//! # The law
//!
//! The stress of a step ([`PlanStress`]) is read from the solved plan, which
//! looks one horizon ahead, so that it shows a demand the vehicle cannot
//! meet before the vehicle is behind: the largest distance, over the plan's
//! nodes `0..=N`, between the planned position and the governed reference,
//! and the largest rotor thrust the planned inputs need, in units of the
//! rotor's range (above 1: beyond what the rotors give; only an OCP without
//! the rotor limits, such as the nominal one whose input box is a
//! relaxation of them, plans that). The wanted rate is 1 while the error is
//! at most [`GovernorSettings::error_low`], `rate_min` from
//! [`GovernorSettings::error_high`] on, linear in between, and likewise for
//! the rotor use between [`GovernorSettings::rotor_low`] and
//! [`GovernorSettings::rotor_high`]; the smaller of the two wins. The rate moves
//! towards it at most [`GovernorSettings::slow_down`] per second down and
//! [`GovernorSettings::speed_up`] per second up, so that the reference
//! stays smooth. On a trajectory the vehicle can follow the stress stays
//! below `error_low`: the rate stays exactly 1 and the run is the one
//! without the governor.

use serde::Serialize;

/// The tuning of the [`Governor`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct GovernorSettings {
    /// Plan stress (m) up to which the clock runs at full rate.
    pub error_low: f64,
    /// Plan stress (m) from which the clock runs at `rate_min`.
    pub error_high: f64,
    /// Planned rotor use (largest thrust over `F_max`, or `1 +` the largest
    /// negative thrust over `F_max`) up to which the clock runs at full rate.
    pub rotor_low: f64,
    /// Planned rotor use from which the clock runs at `rate_min`.
    pub rotor_high: f64,
    /// Slowest clock rate (> 0, so that the path is always finished).
    pub rate_min: f64,
    /// Largest decrease of the rate per second (1/s²).
    pub slow_down: f64,
    /// Largest increase of the rate per second (1/s²).
    pub speed_up: f64,
    /// Longest run, as a multiple of the scenario's duration: the run ends
    /// when the governed clock reaches the scenario's duration, or at this
    /// cap.
    pub max_stretch: f64,
}

impl Default for GovernorSettings {
    /// Tuned on the benchmark's infeasible circle: full rate below 4 cm of
    /// planned error and while the plan stays within the rotors' range (the
    /// feasible scenarios stay below both: at most 2 cm and 0.96 of
    /// `F_max`), `rate_min` from 8 cm or 1.25 `F_max` on.
    fn default() -> Self {
        Self {
            error_low: 0.04,
            error_high: 0.08,
            rotor_low: 1.0,
            rotor_high: 1.25,
            rate_min: 0.1,
            slow_down: 4.0,
            speed_up: 0.5,
            max_stretch: 4.0,
        }
    }
}

impl GovernorSettings {
    /// Checks the settings.
    ///
    /// # Errors
    /// A message naming the setting that is out of range.
    pub fn validate(&self) -> Result<(), String> {
        let Self { error_low, error_high, rotor_low, rotor_high, rate_min, slow_down, speed_up, max_stretch } = *self;
        let positive = |name: &str, v: f64| {
            if v.is_finite() && v > 0.0 { Ok(()) } else { Err(format!("governor {name} must be positive, got {v}")) }
        };
        positive("error_low", error_low)?;
        positive("slow_down", slow_down)?;
        positive("speed_up", speed_up)?;
        positive("rotor_low", rotor_low)?;
        if !(rotor_high.is_finite() && rotor_high > rotor_low) {
            return Err(format!("governor rotor_high ({rotor_high}) must be above rotor_low ({rotor_low})"));
        }
        if !(error_high.is_finite() && error_high > error_low) {
            return Err(format!("governor error_high ({error_high}) must be above error_low ({error_low})"));
        }
        if !(rate_min > 0.0 && rate_min <= 1.0) {
            return Err(format!("governor rate_min must be in (0, 1], got {rate_min}"));
        }
        if !(max_stretch.is_finite() && max_stretch >= 1.0) {
            return Err(format!("governor max_stretch must be at least 1, got {max_stretch}"));
        }
        Ok(())
    }

    /// The rate the stress asks for (`rate_min` for a NaN stress: a failed
    /// step).
    #[must_use]
    pub fn wanted_rate(&self, stress: &PlanStress) -> f64 {
        let ramp = |v: f64, low: f64, high: f64| {
            if v <= low {
                1.0
            } else if v >= high || v.is_nan() {
                self.rate_min
            } else {
                1.0 - (v - low) / (high - low) * (1.0 - self.rate_min)
            }
        };
        ramp(stress.error, self.error_low, self.error_high).min(ramp(stress.rotor_use, self.rotor_low, self.rotor_high))
    }
}

/// What the governor reads from a solved plan.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanStress {
    /// Largest distance between a planned position and its governed
    /// reference (m).
    pub error: f64,
    /// Largest rotor thrust the planned inputs need over `F_max` (or `1 +`
    /// the largest negative one over `F_max`).
    pub rotor_use: f64,
}

impl PlanStress {
    /// No plan to read (a failed step): the worst stress.
    pub const FAILED: Self = Self { error: f64::NAN, rotor_use: f64::NAN };
}

/// The governed clock: `s = t - lag`, advancing at `rate` per second.
///
/// Kept as the lag behind real time so that an unengaged governor (lag 0,
/// rate 1) gives the real time to the bit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Governor {
    settings: GovernorSettings,
    lag: f64,
    rate: f64,
}

impl Governor {
    /// A clock at `s = t`, full rate.
    #[must_use]
    pub fn new(settings: GovernorSettings) -> Self {
        Self { settings, lag: 0.0, rate: 1.0 }
    }

    /// The settings.
    #[must_use]
    pub fn settings(&self) -> &GovernorSettings {
        &self.settings
    }

    /// Governed time of real time `t`.
    #[must_use]
    pub fn clock(&self, t: f64) -> f64 {
        t - self.lag
    }

    /// Governed time of a node `ahead` seconds after real time `t`, the rate
    /// held over the horizon.
    #[must_use]
    pub fn clock_ahead(&self, t: f64, ahead: f64) -> f64 {
        t - self.lag - (1.0 - self.rate) * ahead
    }

    /// The current rate `ṡ`.
    #[must_use]
    pub fn rate(&self) -> f64 {
        self.rate
    }

    /// How far the clock is behind real time (s).
    #[must_use]
    pub fn lag(&self) -> f64 {
        self.lag
    }

    /// Advances the clock by one control period `dt` at the current rate,
    /// then moves the rate towards what `stress` asks for.
    pub fn advance(&mut self, stress: &PlanStress, dt: f64) {
        self.lag += (1.0 - self.rate) * dt;
        let wanted = self.settings.wanted_rate(stress);
        let change = (wanted - self.rate).clamp(-self.settings.slow_down * dt, self.settings.speed_up * dt);
        self.rate = (self.rate + change).clamp(self.settings.rate_min, 1.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const CALM: PlanStress = PlanStress { error: 0.01, rotor_use: 0.9 };
    const HIGH: PlanStress = PlanStress { error: 1.0, rotor_use: 0.9 };

    #[test]
    fn unengaged_clock_is_real_time_to_the_bit() {
        let mut g = Governor::new(GovernorSettings::default());
        for i in 0..1000 {
            g.advance(&CALM, 0.01);
            let t = f64::from(i) * 0.01;
            assert_eq!(g.clock(t), t);
            assert_eq!(g.clock_ahead(t, 0.35), t);
            assert_eq!(g.rate(), 1.0);
        }
    }

    #[test]
    fn high_stress_slows_within_the_rate_limit_and_recovers() {
        let s = GovernorSettings::default();
        let mut g = Governor::new(s);
        g.advance(&HIGH, 0.01);
        assert!((g.rate() - (1.0 - s.slow_down * 0.01)).abs() < 1e-15);
        for _ in 0..1000 {
            g.advance(&HIGH, 0.01);
        }
        assert_eq!(g.rate(), s.rate_min);
        assert!(g.lag() > 0.0);
        let lag = g.lag();
        for _ in 0..1000 {
            g.advance(&CALM, 0.01);
        }
        assert_eq!(g.rate(), 1.0);
        assert!(g.lag() > lag, "the lag is kept: the clock does not jump ahead");
    }

    #[test]
    fn wanted_rate_is_monotone_and_bad_settings_are_named() {
        let s = GovernorSettings::default();
        let mid = s.wanted_rate(&PlanStress { error: 0.5 * (s.error_low + s.error_high), ..CALM });
        assert!(mid < 1.0 && mid > s.rate_min);
        let rotor = s.wanted_rate(&PlanStress { rotor_use: 0.5 * (s.rotor_low + s.rotor_high), ..CALM });
        assert!((rotor - mid).abs() < 1e-12, "the same ramp for both");
        assert_eq!(s.wanted_rate(&CALM), 1.0);
        assert_eq!(s.wanted_rate(&PlanStress { rotor_use: s.rotor_high, ..CALM }), s.rate_min);
        assert_eq!(s.wanted_rate(&PlanStress::FAILED), s.rate_min);
        assert!(s.validate().is_ok());
        let e = GovernorSettings { error_high: 0.01, ..s }.validate().unwrap_err();
        assert!(e.contains("error_high"), "{e}");
        let e = GovernorSettings { rate_min: 0.0, ..s }.validate().unwrap_err();
        assert!(e.contains("rate_min"), "{e}");
        let e = GovernorSettings { rotor_high: 0.5, ..s }.validate().unwrap_err();
        assert!(e.contains("rotor_high"), "{e}");
        let e = GovernorSettings { max_stretch: 0.5, ..s }.validate().unwrap_err();
        assert!(e.contains("max_stretch"), "{e}");
    }
}
