//! Parameter sets of the fleet bike, with the defaults settled in DESIGN.md.
//!
//! Every set validates on construction ([`BikeParams::validate`]) and reports
//! the offending field by its dotted path. Under `std` a set loads from TOML
//! or JSON; a file must give every field (no silent defaults for a typo).

use crate::error::{ParamError, check_range};
use serde::{Deserialize, Serialize};

/// Longitudinal vehicle parameters (CS paper, Section III-A; values from DESIGN.md).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleParams {
    /// Total equivalent mass of bicycle and cyclist, kg.
    pub mass_kg: f64,
    /// Wheel rolling radius r, m.
    pub wheel_radius_m: f64,
    /// Rolling-resistance coefficient C_r (dimensionless).
    pub rolling_coeff: f64,
    /// Drag area C_x·A, m².
    pub drag_area_m2: f64,
    /// Air density ρ, kg/m³.
    pub air_density_kg_per_m3: f64,
    /// Mechanical friction coefficient D_v, N·s/m.
    pub friction_n_s_per_m: f64,
}

impl Default for VehicleParams {
    fn default() -> Self {
        Self {
            mass_kg: 100.0,
            wheel_radius_m: 0.35,
            rolling_coeff: 0.0036,
            drag_area_m2: 0.9 * 0.4,
            air_density_kg_per_m3: 1.18,
            friction_n_s_per_m: 0.1,
        }
    }
}

impl VehicleParams {
    /// Reject non-physical values.
    pub fn validate(&self) -> Result<(), ParamError> {
        check_range("vehicle.mass_kg", self.mass_kg, 20.0, 400.0)?;
        check_range("vehicle.wheel_radius_m", self.wheel_radius_m, 0.1, 0.5)?;
        check_range("vehicle.rolling_coeff", self.rolling_coeff, 0.0, 0.05)?;
        check_range("vehicle.drag_area_m2", self.drag_area_m2, 0.0, 2.0)?;
        check_range(
            "vehicle.air_density_kg_per_m3",
            self.air_density_kg_per_m3,
            0.5,
            1.5,
        )?;
        check_range(
            "vehicle.friction_n_s_per_m",
            self.friction_n_s_per_m,
            0.0,
            10.0,
        )
    }
}

/// Hub motor and driver (CS paper, Section III-B; DESIGN.md "Powertrain").
///
/// The efficiency map is built from a loss model, see [`crate::motor`]:
/// copper loss `R·I²` and iron/friction loss `c_fe·ω`, with the defaults
/// chosen so the map peaks between 80 and 85 % (DESIGN.md): ≈82 % at
/// 25 km/h, 84.5 % at the top of the map (38 km/h).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotorParams {
    /// Motor constant k_e, N·m/A (torque per ampere, also V·s/rad of back-EMF).
    pub torque_constant_nm_per_a: f64,
    /// Driver current limit, A (both directions).
    pub current_limit_a: f64,
    /// Continuous rated mechanical power, W (EN 15194: 250 W).
    pub rated_power_w: f64,
    /// Speed above which assistance is cut, m/s (EN 15194: 25 km/h).
    pub assist_cutoff_mps: f64,
    /// Winding plus driver resistance seen by the phase current, Ω (copper loss R·I²).
    pub winding_resistance_ohm: f64,
    /// Iron and bearing loss per unit wheel speed, W·s/rad (loss c_fe·ω).
    pub iron_loss_w_s_per_rad: f64,
    /// Transmission efficiency η_gear between motor and wheel (1 for a hub motor).
    pub gear_efficiency: f64,
}

impl Default for MotorParams {
    fn default() -> Self {
        Self {
            torque_constant_nm_per_a: 1.2,
            current_limit_a: 15.0,
            rated_power_w: 250.0,
            assist_cutoff_mps: 25.0 / 3.6,
            winding_resistance_ohm: 0.6,
            iron_loss_w_s_per_rad: 0.6,
            gear_efficiency: 1.0,
        }
    }
}

impl MotorParams {
    /// Reject non-physical values.
    pub fn validate(&self) -> Result<(), ParamError> {
        check_range(
            "motor.torque_constant_nm_per_a",
            self.torque_constant_nm_per_a,
            0.05,
            10.0,
        )?;
        check_range("motor.current_limit_a", self.current_limit_a, 0.1, 100.0)?;
        check_range("motor.rated_power_w", self.rated_power_w, 1.0, 2000.0)?;
        check_range("motor.assist_cutoff_mps", self.assist_cutoff_mps, 0.0, 20.0)?;
        check_range(
            "motor.winding_resistance_ohm",
            self.winding_resistance_ohm,
            0.0,
            10.0,
        )?;
        check_range(
            "motor.iron_loss_w_s_per_rad",
            self.iron_loss_w_s_per_rad,
            0.0,
            20.0,
        )?;
        check_range("motor.gear_efficiency", self.gear_efficiency, 0.5, 1.0)
    }

    /// Largest motor torque the driver can produce, N·m.
    pub fn torque_limit_nm(&self) -> f64 {
        self.torque_constant_nm_per_a * self.current_limit_a
    }
}

/// Battery pack (CS paper, Section III-B; DESIGN.md "Battery").
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BatteryParams {
    /// Usable energy capacity, Wh.
    pub capacity_wh: f64,
    /// Fixed nominal voltage used by Coulomb counting, V.
    pub nominal_voltage_v: f64,
    /// SoC at which the EMS starts to taper regeneration (fraction).
    pub regen_taper_start_soc: f64,
    /// SoC at which regeneration has tapered to zero (fraction).
    pub regen_taper_end_soc: f64,
    /// Reserve kept for the sharing box: below it the bike gives no
    /// assistance, still regenerates and stays rentable (fraction).
    pub reserve_soc: f64,
}

impl Default for BatteryParams {
    fn default() -> Self {
        Self {
            capacity_wh: 160.0,
            nominal_voltage_v: 36.0,
            regen_taper_start_soc: 0.90,
            regen_taper_end_soc: 0.95,
            reserve_soc: 0.03,
        }
    }
}

impl BatteryParams {
    /// Reject non-physical values.
    pub fn validate(&self) -> Result<(), ParamError> {
        check_range("battery.capacity_wh", self.capacity_wh, 1.0, 10_000.0)?;
        check_range(
            "battery.nominal_voltage_v",
            self.nominal_voltage_v,
            6.0,
            100.0,
        )?;
        check_range(
            "battery.regen_taper_start_soc",
            self.regen_taper_start_soc,
            0.0,
            1.0,
        )?;
        check_range(
            "battery.regen_taper_end_soc",
            self.regen_taper_end_soc,
            0.0,
            1.0,
        )?;
        check_range("battery.reserve_soc", self.reserve_soc, 0.0, 0.5)?;
        if self.regen_taper_end_soc <= self.regen_taper_start_soc {
            return Err(ParamError::Inconsistent {
                field: "battery.regen_taper_end_soc",
                reason: "must be above battery.regen_taper_start_soc",
            });
        }
        Ok(())
    }

    /// Capacity Q₀ in coulombs (A·s): `capacity_wh · 3600 / V`.
    pub fn capacity_c(&self) -> f64 {
        self.capacity_wh * 3600.0 / self.nominal_voltage_v
    }

    /// Capacity in joules.
    pub fn capacity_j(&self) -> f64 {
        self.capacity_wh * 3600.0
    }
}

/// Electrical loads of the accessories and the sharing box (CS paper, III-B).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LoadParams {
    /// Load while the bike is rented and ridden, W.
    pub riding_w: f64,
    /// Load while the bike stands idle between rentals (P_idle), W.
    pub idle_w: f64,
}

impl Default for LoadParams {
    fn default() -> Self {
        Self {
            riding_w: 2.5,
            idle_w: 0.3,
        }
    }
}

impl LoadParams {
    /// Reject non-physical values.
    pub fn validate(&self) -> Result<(), ParamError> {
        check_range("loads.riding_w", self.riding_w, 0.0, 100.0)?;
        check_range("loads.idle_w", self.idle_w, 0.0, 100.0)
    }
}

/// Everything that describes one fleet bike.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BikeParams {
    /// Longitudinal dynamics.
    pub vehicle: VehicleParams,
    /// Hub motor and driver.
    pub motor: MotorParams,
    /// Battery pack.
    pub battery: BatteryParams,
    /// Electrical loads.
    pub loads: LoadParams,
}

impl BikeParams {
    /// Validate every part; the error names the first offending field.
    pub fn validate(&self) -> Result<(), ParamError> {
        self.vehicle.validate()?;
        self.motor.validate()?;
        self.battery.validate()?;
        self.loads.validate()
    }

    /// Parse and validate a TOML parameter file.
    #[cfg(feature = "std")]
    pub fn from_toml(text: &str) -> Result<Self, ParamError> {
        let p: Self = toml::from_str(text).map_err(|e| ParamError::Parse(e.to_string()))?;
        p.validate()?;
        Ok(p)
    }

    /// Parse and validate a JSON parameter file.
    #[cfg(feature = "std")]
    pub fn from_json(text: &str) -> Result<Self, ParamError> {
        let p: Self = serde_json::from_str(text).map_err(|e| ParamError::Parse(e.to_string()))?;
        p.validate()?;
        Ok(p)
    }
}

#[cfg(all(test, feature = "std"))]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid() {
        BikeParams::default().validate().unwrap();
    }

    #[test]
    fn toml_round_trip() {
        let text = toml::to_string(&BikeParams::default()).unwrap();
        assert_eq!(BikeParams::from_toml(&text).unwrap(), BikeParams::default());
    }

    #[test]
    fn rejects_missing_field_by_name() {
        let mut v = serde_json::to_value(BikeParams::default()).unwrap();
        v["vehicle"].as_object_mut().unwrap().remove("mass_kg");
        let err = BikeParams::from_json(&v.to_string()).unwrap_err();
        assert!(err.to_string().contains("mass_kg"), "{err}");
    }

    #[test]
    fn rejects_negative_value_by_name() {
        let text = toml::to_string(&BikeParams::default())
            .unwrap()
            .replace("capacity_wh = 160.0", "capacity_wh = -5.0");
        let err = BikeParams::from_toml(&text).unwrap_err();
        assert!(err.to_string().contains("battery.capacity_wh"), "{err}");
    }

    #[test]
    fn rejects_non_finite_value_by_name() {
        let mut p = BikeParams::default();
        p.motor.current_limit_a = f64::NAN;
        let err = p.validate().unwrap_err();
        assert!(err.to_string().contains("motor.current_limit_a"), "{err}");
        // TOML can spell infinity; it must be refused too.
        let text = toml::to_string(&BikeParams::default())
            .unwrap()
            .replace("mass_kg = 100.0", "mass_kg = inf");
        let err = BikeParams::from_toml(&text).unwrap_err();
        assert!(err.to_string().contains("vehicle.mass_kg"), "{err}");
    }

    #[test]
    fn rejects_inverted_taper() {
        let mut p = BikeParams::default();
        p.battery.regen_taper_end_soc = 0.85;
        assert!(p.validate().is_err());
    }
}
