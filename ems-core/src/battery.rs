//! Battery pack by Coulomb counting (CS paper, Section III-B).
//!
//! `SoC(t) = SoC(0) − ∫ I_batt dτ / Q₀` with `Q₀` in coulombs (the paper
//! writes it in percent and ampere-hours: `100/3600 · ∫I/Q₀`). The pack is
//! modelled at a fixed nominal voltage (DESIGN.md: 36 V), so
//! `I_batt = P_batt / V`. The SoC is kept inside 0..=1: a step that would
//! leave that range is cut and the cut is *reported* in [`BatteryStep`], never
//! hidden.

use crate::math::clamp;
use crate::params::BatteryParams;

/// The battery state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Battery {
    /// Parameters.
    pub params: BatteryParams,
    soc: f64,
}

/// What one [`Battery::step`] did.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BatteryStep {
    /// Battery current actually flowing, A (positive discharging).
    pub current_a: f64,
    /// Power actually exchanged, W (positive discharging).
    pub power_w: f64,
    /// State of charge after the step.
    pub soc: f64,
    /// The pack ran empty: the requested discharge was cut.
    pub empty: bool,
    /// The pack is full: the requested charge was cut.
    pub full: bool,
}

impl Battery {
    /// A pack at `soc` (clamped into 0..=1; NaN becomes 0).
    pub fn new(params: BatteryParams, soc: f64) -> Self {
        Self {
            params,
            soc: clamp(soc, 0.0, 1.0),
        }
    }

    /// State of charge, fraction.
    pub fn soc(&self) -> f64 {
        self.soc
    }

    /// Charge acceptance of the regeneration taper: 1 below
    /// `regen_taper_start_soc`, falling linearly to 0 at `regen_taper_end_soc`
    /// (DESIGN.md: 0.90 → 0.95). Controllers scale regeneration by it.
    pub fn regen_acceptance(params: &BatteryParams, soc: f64) -> f64 {
        let (a, b) = (params.regen_taper_start_soc, params.regen_taper_end_soc);
        clamp((b - soc) / (b - a), 0.0, 1.0)
    }

    /// Exchange `power_w` (positive discharging) for `dt_s` seconds.
    pub fn step(&mut self, power_w: f64, dt_s: f64) -> BatteryStep {
        let v = self.params.nominal_voltage_v;
        let q0 = self.params.capacity_c();
        let mut current = if power_w.is_finite() {
            power_w / v
        } else {
            0.0
        };
        let mut out = BatteryStep::default();
        let soc_new = self.soc - current * dt_s / q0;
        if soc_new < 0.0 {
            // Only what is left can be drawn.
            current = self.soc * q0 / dt_s;
            self.soc = 0.0;
            out.empty = true;
        } else if soc_new > 1.0 {
            current = -(1.0 - self.soc) * q0 / dt_s;
            self.soc = 1.0;
            out.full = true;
        } else {
            self.soc = soc_new;
        }
        out.current_a = current;
        out.power_w = current * v;
        out.soc = self.soc;
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A constant 2 A for 30 minutes drains 1 Ah of the 4.44 Ah pack.
    #[test]
    fn constant_current_drains_as_coulomb_counting_says() {
        let p = BatteryParams::default();
        let mut b = Battery::new(p, 0.6);
        for _ in 0..180_000 {
            b.step(2.0 * 36.0, 0.01);
        }
        let q0_ah = 160.0 / 36.0;
        let expected = 0.6 - 1.0 / q0_ah;
        assert!(
            (b.soc() - expected).abs() < 1e-9,
            "{} vs {expected}",
            b.soc()
        );
    }

    #[test]
    fn empty_and_full_are_reported_not_hidden() {
        let p = BatteryParams::default();
        let mut b = Battery::new(p, 1e-6);
        let s = b.step(500.0, 1.0);
        assert!(s.empty);
        assert_eq!(s.soc, 0.0);
        assert!(s.power_w < 500.0);
        let mut b = Battery::new(p, 1.0 - 1e-6);
        let s = b.step(-500.0, 1.0);
        assert!(s.full);
        assert_eq!(s.soc, 1.0);
    }

    #[test]
    fn regen_taper_is_linear_between_90_and_95_percent() {
        let p = BatteryParams::default();
        assert_eq!(Battery::regen_acceptance(&p, 0.5), 1.0);
        assert!((Battery::regen_acceptance(&p, 0.925) - 0.5).abs() < 1e-12);
        assert_eq!(Battery::regen_acceptance(&p, 0.97), 0.0);
    }
}
