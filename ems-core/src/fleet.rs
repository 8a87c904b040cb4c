//! The fleet-level reference: the recharging objective P̄_goal and the SoC
//! reference SoC₀(t) of a ride (CS paper, Section IV-C), in consistent units
//! as DESIGN.md settles them, plus the per-bike correction that the paper
//! leaves to a "fleet-level manager".
//!
//! Units: powers in W (positive discharging the battery), times in s, energy
//! in Wh only where the battery capacity is given so, SoC as a fraction.

use crate::error::{ParamError, check_range};
use serde::{Deserialize, Serialize};

/// Seconds in a day.
pub const DAY_S: f64 = 86_400.0;

/// Fleet statistics that set the recharging objective.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FleetStats {
    /// ν: rides per bike per day (CS paper V: ν = 3).
    pub rides_per_bike_per_day: f64,
    /// t̄_ride: mean ride duration, s.
    pub mean_ride_s: f64,
    /// P_idle: load of the sharing box while the bike stands idle, W.
    pub idle_load_w: f64,
}

impl Default for FleetStats {
    fn default() -> Self {
        Self {
            rides_per_bike_per_day: 3.0,
            mean_ride_s: 1200.0,
            idle_load_w: 0.3,
        }
    }
}

impl FleetStats {
    /// The riding fraction of the day f = ν·t̄_ride/86 400; must satisfy 0 < f < 1.
    pub fn riding_fraction(&self) -> Result<f64, ParamError> {
        check_range(
            "fleet.rides_per_bike_per_day",
            self.rides_per_bike_per_day,
            0.0,
            1000.0,
        )?;
        check_range("fleet.mean_ride_s", self.mean_ride_s, 0.0, DAY_S)?;
        check_range("fleet.idle_load_w", self.idle_load_w, 0.0, 100.0)?;
        let f = self.rides_per_bike_per_day * self.mean_ride_s / DAY_S;
        if !(f > 0.0 && f < 1.0) {
            return Err(ParamError::Inconsistent {
                field: "fleet.rides_per_bike_per_day",
                reason: "riding fraction nu * t_ride / 86400 must lie strictly between 0 and 1",
            });
        }
        Ok(f)
    }

    /// P̄_goal = −P_idle·(1 − f)/f, W (CS paper IV-C, the recharging objective with
    /// ΔSoC = 0; DESIGN.md). Negative: the ride must charge the battery.
    /// With the defaults: −6.9 W.
    pub fn power_goal_w(&self) -> Result<f64, ParamError> {
        let f = self.riding_fraction()?;
        Ok(-self.idle_load_w * (1.0 - f) / f)
    }
}

/// The SoC reference of a ride, SoC₀(t) = SoC_init − P̄_goal·t/(3600·E_Wh)
/// (CS paper Eq. 18 in consistent units, DESIGN.md), capped at `cap_soc`
/// (below the regeneration taper, where the battery cannot follow).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SocReference {
    /// SoC at pick-up (fraction).
    pub soc_init: f64,
    /// The ride's power objective, W (negative charges).
    pub power_goal_w: f64,
    /// Battery capacity, Wh.
    pub capacity_wh: f64,
    /// Upper cap of the reference (fraction).
    pub cap_soc: f64,
}

impl SocReference {
    /// SoC₀ at `t_s` seconds after pick-up.
    pub fn at(&self, t_s: f64) -> f64 {
        let soc = self.soc_init - self.power_goal_w * t_s / (3600.0 * self.capacity_wh);
        // The cap never pulls the reference below where the ride started.
        soc.min(self.cap_soc.max(self.soc_init)).clamp(0.0, 1.0)
    }

    /// Rate of the reference, fraction per second (feed-forward of the SoC loop).
    pub fn rate_per_s(&self, t_s: f64) -> f64 {
        let capped = self.at(t_s) >= self.cap_soc.max(self.soc_init) && self.power_goal_w < 0.0;
        if capped {
            0.0
        } else {
            -self.power_goal_w / (3600.0 * self.capacity_wh)
        }
    }
}

/// The per-bike correction (DESIGN.md, "Settled readings"):
/// P̄_goal,i = P̄_goal + K·(SoC_i − SoC_target)·E/t̄_ride, saturated.
///
/// DESIGN.md prints the term with a minus; with battery power positive when
/// discharging (our convention everywhere) that would ask a *low* bike to
/// charge *less*, the opposite of its purpose, so the minus belongs to the
/// "power put back" reading. Here a bike below target gets a more negative
/// (more charging) goal, which is what the correction is for.
///
/// Why: the fleet average alone lets rarely ridden bikes drain (0.3 W idle is
/// 4.5 % of charge a day). A bike below target asks its rider for a little
/// more harvest, one above gives more assistance. `gain` is dimensionless: 1
/// would try to close the whole SoC gap in one ride; the default 0.25 spreads
/// it over about four rides so no single rider carries a large burden.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BikeCorrection {
    /// K, dimensionless.
    pub gain: f64,
    /// SoC the fleet aims to hold, fraction.
    pub target_soc: f64,
    /// Most negative (most charging) goal a rider is asked for, W.
    pub min_power_w: f64,
    /// Most positive (most assisting) goal, W.
    pub max_power_w: f64,
}

impl Default for BikeCorrection {
    fn default() -> Self {
        Self {
            gain: 0.25,
            target_soc: 0.6,
            // About 2.5 times the fleet goal: harvest a rider does not notice.
            min_power_w: -18.0,
            max_power_w: 10.0,
        }
    }
}

/// The result of [`BikeCorrection::apply`], with its terms exposed.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CorrectedGoal {
    /// Fleet goal P̄_goal, W.
    pub fleet_goal_w: f64,
    /// Correction term K·(SoC_i − SoC_target)·E/t̄_ride, W.
    pub correction_w: f64,
    /// Final, saturated goal for this bike, W.
    pub power_goal_w: f64,
    /// Whether saturation cut the goal.
    pub saturated: bool,
}

impl BikeCorrection {
    /// Check every field: finite, K ≥ 0, the target a SoC, and the goal's
    /// bounds an interval that holds 0 (`f64::clamp` panics on a reversed or
    /// NaN interval, and this runs for every reservation).
    pub fn validate(&self) -> Result<(), ParamError> {
        check_range("correction.gain", self.gain, 0.0, 100.0)?;
        check_range("correction.target_soc", self.target_soc, 0.0, 1.0)?;
        check_range("correction.min_power_w", self.min_power_w, -1000.0, 0.0)?;
        check_range("correction.max_power_w", self.max_power_w, 0.0, 1000.0)?;
        Ok(())
    }

    /// Per-bike goal for a bike at `soc` with `capacity_wh`, given the fleet statistics.
    pub fn apply(
        &self,
        stats: &FleetStats,
        soc: f64,
        capacity_wh: f64,
    ) -> Result<CorrectedGoal, ParamError> {
        self.validate()?;
        check_range("bike.soc", soc, 0.0, 1.0)?;
        check_range("bike.capacity_wh", capacity_wh, 1.0, 10_000.0)?;
        let fleet_goal_w = stats.power_goal_w()?;
        let correction_w =
            self.gain * (soc - self.target_soc) * capacity_wh * 3600.0 / stats.mean_ride_s;
        let raw = fleet_goal_w + correction_w;
        let power_goal_w = crate::math::clamp(raw, self.min_power_w, self.max_power_w);
        Ok(CorrectedGoal {
            fleet_goal_w,
            correction_w,
            power_goal_w,
            saturated: power_goal_w != raw,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_reversed_or_nan_correction_is_an_error_not_a_panic() {
        let stats = FleetStats::default();
        for bad in [
            BikeCorrection {
                min_power_w: 10.0,
                max_power_w: -18.0,
                ..Default::default()
            },
            BikeCorrection {
                max_power_w: f64::NAN,
                ..Default::default()
            },
            BikeCorrection {
                gain: f64::INFINITY,
                ..Default::default()
            },
            BikeCorrection {
                target_soc: 1.5,
                ..Default::default()
            },
        ] {
            let e = bad.apply(&stats, 0.5, 160.0).unwrap_err();
            assert!(e.to_string().contains("correction."), "{e}");
        }
        assert!(BikeCorrection::default().apply(&stats, 0.5, 160.0).is_ok());
    }

    #[test]
    fn default_goal_is_minus_6_9_w() {
        let p = FleetStats::default().power_goal_w().unwrap();
        // f = 3·1200/86400 = 1/24; P = −0.3·(23/24)/(1/24) = −6.9 W.
        assert!((p + 6.9).abs() < 1e-9, "{p}");
        // Energy per 20-minute ride: 6.9 W · 1200 s = 2.3 Wh = 1.4375 % of 160 Wh.
        let wh = -p * 1200.0 / 3600.0;
        assert!((wh - 2.3).abs() < 1e-9);
    }

    #[test]
    fn riding_fraction_must_be_inside_zero_one() {
        let mut s = FleetStats {
            rides_per_bike_per_day: 0.0,
            ..FleetStats::default()
        };
        assert!(s.power_goal_w().is_err());
        s.rides_per_bike_per_day = 100.0; // 100·1200 s > a day
        assert!(s.power_goal_w().is_err());
        s.rides_per_bike_per_day = f64::NAN;
        assert!(s.power_goal_w().is_err());
    }

    #[test]
    fn soc_reference_rises_by_the_goal_and_caps() {
        let r = SocReference {
            soc_init: 0.6,
            power_goal_w: -6.9,
            capacity_wh: 160.0,
            cap_soc: 0.9,
        };
        assert!((r.at(1200.0) - (0.6 + 2.3 / 160.0)).abs() < 1e-12);
        let high = SocReference {
            soc_init: 0.895,
            ..r
        };
        assert_eq!(high.at(1200.0), 0.9);
        assert_eq!(high.rate_per_s(1200.0), 0.0);
    }

    #[test]
    fn correction_asks_low_bikes_for_more_and_saturates() {
        let c = BikeCorrection::default();
        let s = FleetStats::default();
        let at_target = c.apply(&s, 0.6, 160.0).unwrap();
        assert_eq!(at_target.correction_w, 0.0);
        assert!((at_target.power_goal_w + 6.9).abs() < 1e-9);
        // 5 points low: 0.25·(−0.05)·160 Wh·3600/1200 s = −6 W: a low bike charges more.
        let low = c.apply(&s, 0.55, 160.0).unwrap();
        assert!((low.correction_w + 6.0).abs() < 1e-9, "{low:?}");
        assert!(!low.saturated);
        let very_low = c.apply(&s, 0.2, 160.0).unwrap();
        assert!(very_low.saturated);
        assert_eq!(very_low.power_goal_w, c.min_power_w);
        let high = c.apply(&s, 0.95, 160.0).unwrap();
        assert!(high.power_goal_w > 0.0);
        assert!(c.apply(&s, 1.5, 160.0).is_err());
    }
}
