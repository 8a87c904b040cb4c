//! The rider's energy profile ψ (CS paper, Eq. 15) and its update (Eq. 17).
//!
//! ψ is what a bike sends to the fleet service when it is locked and what the
//! service hands back at the next reservation, so its serde form is stable and
//! versioned: `{"version": 1, "cruise_speed_mean_mps": .., ...}`, every value
//! by name and in SI units.

use crate::error::{ParamError, check_range};
use serde::{Deserialize, Serialize};

/// Version of the serialised form of [`Profile`]. Bump on any change of meaning.
pub const PROFILE_VERSION: u32 = 1;

/// Weight γ of the old profile in the EMA of Eq. (17) (CS paper: γ = 2/3).
pub const PROFILE_GAMMA: f64 = 2.0 / 3.0;

/// ψ = [v̄_cruise, σ²_cruise, ρ_cruise, η̄*, α₂, α₃, β_braking, β_downhill] (Eq. 15).
///
/// Sign conventions (DESIGN.md): battery power is positive when discharging;
/// α₂, α₃ > 0 (more assistance draws more); β terms are ≤ 0 (regeneration);
/// η̄* is the cruise-regeneration ratio of mechanical to battery energy (> 1).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Profile {
    /// Serialisation version; must equal [`PROFILE_VERSION`].
    pub version: u32,
    /// Mean speed while cruising v̄_cruise, m/s.
    pub cruise_speed_mean_mps: f64,
    /// Variance of the cruise speed σ²_cruise, m²/s².
    pub cruise_speed_var_m2ps2: f64,
    /// Fraction of ride time spent cruising ρ_cruise (0..1).
    pub cruise_fraction: f64,
    /// Mean generalised efficiency η̄* in cruise regeneration (mechanical / battery energy, ≥ 1).
    pub cruise_efficiency: f64,
    /// α₂: average battery power per unit of start-assistance scale u₂, W.
    pub alpha_start_w: f64,
    /// α₃: average battery power per unit of uphill-compensation scale u₃, W.
    pub alpha_uphill_w: f64,
    /// β_braking: average battery power of the braking manoeuvre, W (≤ 0).
    pub beta_braking_w: f64,
    /// β_downhill: average battery power of the downhill manoeuvre, W (≤ 0).
    pub beta_downhill_w: f64,
}

impl Profile {
    /// Check every entry: finite and inside its physical range.
    pub fn validate(&self) -> Result<(), ParamError> {
        if self.version != PROFILE_VERSION {
            return Err(ParamError::Inconsistent {
                field: "profile.version",
                reason: "unsupported profile version",
            });
        }
        check_range(
            "profile.cruise_speed_mean_mps",
            self.cruise_speed_mean_mps,
            0.0,
            20.0,
        )?;
        check_range(
            "profile.cruise_speed_var_m2ps2",
            self.cruise_speed_var_m2ps2,
            0.0,
            100.0,
        )?;
        check_range("profile.cruise_fraction", self.cruise_fraction, 0.0, 1.0)?;
        check_range(
            "profile.cruise_efficiency",
            self.cruise_efficiency,
            1.0,
            20.0,
        )?;
        check_range("profile.alpha_start_w", self.alpha_start_w, 0.0, 1000.0)?;
        check_range("profile.alpha_uphill_w", self.alpha_uphill_w, 0.0, 1000.0)?;
        check_range("profile.beta_braking_w", self.beta_braking_w, -1000.0, 0.0)?;
        check_range(
            "profile.beta_downhill_w",
            self.beta_downhill_w,
            -1000.0,
            0.0,
        )
    }

    /// The EMA of Eq. (17): ψ(k+1) = γ·ψ(k) + (1 − γ)·ψ_j.
    ///
    /// The paper prints ψ(k+1) on both sides; the filter is meant on the old
    /// profile ψ(k). The variance is blended as a variance, not averaged as a
    /// raw number: we blend the second moments so the mixture stays consistent.
    pub fn ema_update(&self, ride: &Profile, gamma: f64) -> Profile {
        let g = gamma;
        let h = 1.0 - gamma;
        let mean = g * self.cruise_speed_mean_mps + h * ride.cruise_speed_mean_mps;
        let m2_old =
            self.cruise_speed_var_m2ps2 + self.cruise_speed_mean_mps * self.cruise_speed_mean_mps;
        let m2_new =
            ride.cruise_speed_var_m2ps2 + ride.cruise_speed_mean_mps * ride.cruise_speed_mean_mps;
        let var = (g * m2_old + h * m2_new - mean * mean).max(0.0);
        Profile {
            version: PROFILE_VERSION,
            cruise_speed_mean_mps: mean,
            cruise_speed_var_m2ps2: var,
            cruise_fraction: g * self.cruise_fraction + h * ride.cruise_fraction,
            cruise_efficiency: g * self.cruise_efficiency + h * ride.cruise_efficiency,
            alpha_start_w: g * self.alpha_start_w + h * ride.alpha_start_w,
            alpha_uphill_w: g * self.alpha_uphill_w + h * ride.alpha_uphill_w,
            beta_braking_w: g * self.beta_braking_w + h * ride.beta_braking_w,
            beta_downhill_w: g * self.beta_downhill_w + h * ride.beta_downhill_w,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(mean: f64, var: f64) -> Profile {
        Profile {
            version: PROFILE_VERSION,
            cruise_speed_mean_mps: mean,
            cruise_speed_var_m2ps2: var,
            cruise_fraction: 0.5,
            cruise_efficiency: 1.25,
            alpha_start_w: 10.0,
            alpha_uphill_w: 5.0,
            beta_braking_w: -2.0,
            beta_downhill_w: -1.0,
        }
    }

    #[test]
    fn ema_weights_old_profile_by_gamma() {
        let old = sample(5.0, 1.0);
        let mut ride = sample(5.0, 1.0);
        ride.alpha_start_w = 40.0;
        let new = old.ema_update(&ride, PROFILE_GAMMA);
        assert!((new.alpha_start_w - 20.0).abs() < 1e-12);
        // Same speed statistics in and out: the mixture keeps them.
        assert!((new.cruise_speed_mean_mps - 5.0).abs() < 1e-12);
        assert!((new.cruise_speed_var_m2ps2 - 1.0).abs() < 1e-12);
    }

    #[test]
    fn ema_variance_includes_the_spread_of_means() {
        let new = sample(4.0, 0.0).ema_update(&sample(7.0, 0.0), 0.5);
        assert!((new.cruise_speed_mean_mps - 5.5).abs() < 1e-12);
        assert!((new.cruise_speed_var_m2ps2 - 2.25).abs() < 1e-12);
    }

    #[test]
    fn rejects_wrong_version_and_nan() {
        let mut p = sample(5.0, 1.0);
        p.version = 2;
        assert!(p.validate().is_err());
        let mut p = sample(5.0, 1.0);
        p.cruise_fraction = f64::NAN;
        assert!(p.validate().is_err());
        sample(5.0, 1.0).validate().unwrap();
    }
}
