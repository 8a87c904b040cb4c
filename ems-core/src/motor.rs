//! Hub motor and driver: torque, limits and the battery-to-wheel efficiency
//! map (CS paper, Section III-B and Fig. 3; DESIGN.md "Powertrain").
//!
//! The motor is direct drive: wheel speed is motor speed, `T_m = k_e·I`,
//! `P_m = T_m·ω`. The paper's Fig. 3 is a bench-measured map that is not
//! published, so the map here is *built* from a loss model of motor plus
//! driver and then used exactly as a measured map would be, by bilinear
//! lookup on a grid (replace the grid with bench data and nothing else
//! changes):
//!
//! - copper and driver conduction loss `R·I²` (R = 0.6 Ω by default);
//! - iron, bearing and switching loss proportional to speed, `c_fe·ω`
//!   (c_fe = 0.6 W·s/rad by default).
//!
//! Motoring: `η = P_m/(P_m + R I² + c_fe ω)`; generating:
//! `η = (|P_m| − R I² − c_fe ω)/|P_m|`, floored at 0 (the driver never
//! commands a regeneration that would draw from the battery). With the
//! defaults the map reaches ≈82 % at 25 km/h and 4.5 A and 84.5 % at the top
//! of the grid (38 km/h), inside the 80–85 % DESIGN.md asks for, and falls
//! off at low speed and high current as Fig. 3 does.
//!
//! Battery power: `P_batt = P_m/(η·η_gear)` when motoring and
//! `P_batt = P_m·η·η_gear` when generating (CS paper III-B), plus the loads
//! (added by the plant). η_gear = 1 for the hub motor.

use crate::math::{abs, clamp, segment_index};
use crate::params::MotorParams;

/// Current grid of the efficiency map, A (magnitude).
pub const MAP_CURRENTS_A: [f64; 9] = [0.0, 0.5, 1.0, 2.0, 3.5, 5.0, 7.5, 10.0, 15.0];
/// Wheel-speed grid of the efficiency map, rad/s (30 rad/s ≈ 38 km/h on a 0.35 m wheel).
pub const MAP_SPEEDS_RADPS: [f64; 13] = [
    0.0, 0.5, 1.0, 2.0, 3.0, 4.5, 6.0, 8.0, 10.0, 13.0, 16.0, 20.0, 30.0,
];

const NI: usize = MAP_CURRENTS_A.len();
const NW: usize = MAP_SPEEDS_RADPS.len();

/// The smallest efficiency used to turn mechanical into battery power when
/// motoring. Near stall the ratio P_m/η is 0/0; the floor bounds battery
/// power at 20·P_m there. It only matters below ≈1 km/h.
pub const MOTORING_EFFICIENCY_FLOOR: f64 = 0.05;

/// Which limit cut a motor command (all false: the command passed unchanged).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct MotorLimits {
    /// The driver's current limit.
    pub current: bool,
    /// The continuous rated power (250 W).
    pub power: bool,
    /// Assistance cut-off speed (25 km/h).
    pub cutoff: bool,
    /// The command was NaN or infinite and was replaced by zero.
    pub invalid_command: bool,
}

impl MotorLimits {
    /// True when any limit acted.
    pub fn any(&self) -> bool {
        self.current || self.power || self.cutoff || self.invalid_command
    }
}

/// Hub motor plus driver with its tabulated efficiency maps.
#[derive(Debug, Clone, PartialEq)]
pub struct Motor {
    /// Parameters.
    pub params: MotorParams,
    /// Wheel radius, m (to turn ground speed into wheel speed).
    pub wheel_radius_m: f64,
    motoring: [[f64; NW]; NI],
    generating: [[f64; NW]; NI],
}

impl Motor {
    /// Build the motor and tabulate its efficiency maps from the loss model.
    pub fn new(params: MotorParams, wheel_radius_m: f64) -> Self {
        let mut motoring = [[0.0; NW]; NI];
        let mut generating = [[0.0; NW]; NI];
        for (i, &current) in MAP_CURRENTS_A.iter().enumerate() {
            for (j, &omega) in MAP_SPEEDS_RADPS.iter().enumerate() {
                motoring[i][j] = loss_model_efficiency(&params, current, omega, true);
                generating[i][j] = loss_model_efficiency(&params, current, omega, false);
            }
        }
        Self {
            params,
            wheel_radius_m,
            motoring,
            generating,
        }
    }

    /// Wheel (= motor) speed for a ground speed, rad/s.
    pub fn wheel_speed_radps(&self, speed_mps: f64) -> f64 {
        speed_mps / self.wheel_radius_m
    }

    /// Motor torque at the wheel for a phase current, N·m (`T_m = k_e·I`).
    pub fn torque_nm(&self, current_a: f64) -> f64 {
        self.params.torque_constant_nm_per_a * current_a
    }

    /// Battery-to-wheel efficiency η(current, speed) by bilinear lookup, 0..1.
    ///
    /// The sign of `current_a` selects the motoring (≥ 0) or generating map.
    /// Outside the grid the value is clamped to the edge.
    pub fn efficiency(&self, current_a: f64, speed_mps: f64) -> f64 {
        let map = if current_a >= 0.0 {
            &self.motoring
        } else {
            &self.generating
        };
        bilinear(map, abs(current_a), abs(self.wheel_speed_radps(speed_mps)))
    }

    /// Mechanical power at the wheel, W (positive motoring).
    pub fn mechanical_power_w(&self, current_a: f64, speed_mps: f64) -> f64 {
        self.torque_nm(current_a) * self.wheel_speed_radps(speed_mps)
    }

    /// Battery-side electrical power of motor plus driver, W (loads excluded;
    /// positive discharging). CS paper III-B with η from the map.
    pub fn battery_power_w(&self, current_a: f64, speed_mps: f64) -> f64 {
        let p_m = self.mechanical_power_w(current_a, speed_mps);
        if p_m == 0.0 {
            // Nothing flows (the motor is off most of a ride): skip the map lookup.
            // Same bits as below, since 0/η and 0·η keep the zero's sign for η > 0.
            return p_m;
        }
        let eta = self.efficiency(current_a, speed_mps) * self.params.gear_efficiency;
        if p_m >= 0.0 {
            p_m / eta.max(MOTORING_EFFICIENCY_FLOOR)
        } else {
            p_m * eta
        }
    }

    /// Apply the driver's and the EPAC rules' limits to a current command:
    /// `|I| ≤ I_max`; assistance `P_m ≤` the rated 250 W and none above the
    /// cut-off speed (EN 15194 limits assistance only). Regeneration is
    /// limited by the current limit alone: braking peaks are short and the
    /// 250 W rating is a continuous (thermal) one. NaN/∞ commands become
    /// zero. Returns the applied current and what acted.
    pub fn limit_current(&self, current_a: f64, speed_mps: f64) -> (f64, MotorLimits) {
        let mut flags = MotorLimits::default();
        if !current_a.is_finite() {
            flags.invalid_command = true;
            return (0.0, flags);
        }
        let i_max = self.params.current_limit_a;
        let mut i = clamp(current_a, -i_max, i_max);
        flags.current = i != current_a;
        if i > 0.0 && speed_mps > self.params.assist_cutoff_mps {
            flags.cutoff = true;
            i = 0.0;
        }
        let omega = abs(self.wheel_speed_radps(speed_mps));
        if omega > 0.0 && i > 0.0 {
            let i_power =
                self.params.rated_power_w / (self.params.torque_constant_nm_per_a * omega);
            if i > i_power {
                flags.power = true;
                i = i_power;
            }
        }
        (i, flags)
    }
}

/// Efficiency of the loss model at one grid point (see the module doc).
fn loss_model_efficiency(p: &MotorParams, current_a: f64, omega_radps: f64, motoring: bool) -> f64 {
    let p_m = p.torque_constant_nm_per_a * current_a * omega_radps;
    if p_m <= 0.0 {
        return 0.0;
    }
    let losses =
        p.winding_resistance_ohm * current_a * current_a + p.iron_loss_w_s_per_rad * omega_radps;
    if motoring {
        p_m / (p_m + losses)
    } else {
        ((p_m - losses) / p_m).max(0.0)
    }
}

/// Bilinear interpolation in a map over (`MAP_CURRENTS_A`, `MAP_SPEEDS_RADPS`), clamped.
fn bilinear(map: &[[f64; NW]; NI], current_a: f64, omega_radps: f64) -> f64 {
    let x = clamp(current_a, MAP_CURRENTS_A[0], MAP_CURRENTS_A[NI - 1]);
    let y = clamp(omega_radps, MAP_SPEEDS_RADPS[0], MAP_SPEEDS_RADPS[NW - 1]);
    let i = segment_index(&MAP_CURRENTS_A, x).min(NI - 2);
    let j = segment_index(&MAP_SPEEDS_RADPS, y).min(NW - 2);
    let tx = (x - MAP_CURRENTS_A[i]) / (MAP_CURRENTS_A[i + 1] - MAP_CURRENTS_A[i]);
    let ty = (y - MAP_SPEEDS_RADPS[j]) / (MAP_SPEEDS_RADPS[j + 1] - MAP_SPEEDS_RADPS[j]);
    let a = map[i][j] + tx * (map[i + 1][j] - map[i][j]);
    let b = map[i][j + 1] + tx * (map[i + 1][j + 1] - map[i][j + 1]);
    a + ty * (b - a)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::kmh_to_mps;

    fn motor() -> Motor {
        Motor::new(MotorParams::default(), 0.35)
    }

    #[test]
    fn efficiency_map_is_at_most_one_and_peaks_between_80_and_85_percent() {
        let m = motor();
        let mut peak: f64 = 0.0;
        for k in 0..=300 {
            for l in 0..=200 {
                let i = -15.0 + 30.0 * k as f64 / 300.0;
                let v = 12.0 * l as f64 / 200.0;
                let eta = m.efficiency(i, v);
                assert!((0.0..=1.0).contains(&eta), "η({i}, {v}) = {eta}");
                if i > 0.0 {
                    peak = peak.max(eta);
                }
            }
        }
        assert!((0.80..=0.85).contains(&peak), "peak {peak}");
    }

    /// Continuity: a small step in current or speed changes η by a bounded
    /// amount (Lipschitz on the grid), with no jumps between cells.
    #[test]
    fn efficiency_map_is_continuous() {
        let m = motor();
        let (di, dv) = (1e-4, 1e-4);
        for k in 0..=150 {
            for l in 0..=120 {
                let i = 15.0 * k as f64 / 150.0;
                let v = 10.0 * l as f64 / 120.0;
                let e = m.efficiency(i, v);
                assert!(
                    (m.efficiency(i + di, v) - e).abs() < 0.02,
                    "jump in I at ({i},{v})"
                );
                assert!(
                    (m.efficiency(i, v + dv) - e).abs() < 0.02,
                    "jump in v at ({i},{v})"
                );
            }
        }
    }

    #[test]
    fn lookup_matches_the_loss_model_on_the_grid() {
        let m = motor();
        let p = MotorParams::default();
        let v = 16.0 * 0.35; // ω = 16 rad/s, a grid line
        let eta = m.efficiency(5.0, v);
        let p_m = 1.2 * 5.0 * 16.0;
        let expected = p_m / (p_m + 0.6 * 25.0 + 0.6 * 16.0);
        assert!((eta - expected).abs() < 1e-12);
        assert!((m.battery_power_w(5.0, v) - p_m / expected).abs() < 1e-9);
        assert_eq!(p.gear_efficiency, 1.0);
    }

    #[test]
    fn regeneration_returns_less_than_the_mechanical_power() {
        let m = motor();
        let v = kmh_to_mps(20.0);
        let p_m = m.mechanical_power_w(-5.0, v);
        let p_b = m.battery_power_w(-5.0, v);
        assert!(p_m < 0.0 && p_b < 0.0 && p_b > p_m, "{p_m} {p_b}");
    }

    #[test]
    fn limits_cut_current_power_and_assistance_above_25_kmh() {
        let m = motor();
        let (i, f) = m.limit_current(40.0, kmh_to_mps(5.0));
        assert_eq!(i, 15.0);
        assert!(f.current);
        let (i, f) = m.limit_current(10.0, kmh_to_mps(26.0));
        assert_eq!(i, 0.0);
        assert!(f.cutoff);
        // Regeneration is still allowed above the cut-off, and above 250 W.
        let (i, _) = m.limit_current(-3.0, kmh_to_mps(30.0));
        assert_eq!(i, -3.0);
        let (i, f) = m.limit_current(-15.0, kmh_to_mps(25.0));
        assert_eq!(i, -15.0);
        assert!(!f.power);
        // 15 A at 24 km/h would be 343 W: cut to 250 W.
        let v = kmh_to_mps(24.0);
        let (i, f) = m.limit_current(15.0, v);
        assert!(f.power);
        assert!((m.mechanical_power_w(i, v) - 250.0).abs() < 1e-9);
        let (i, f) = m.limit_current(f64::NAN, v);
        assert_eq!(i, 0.0);
        assert!(f.invalid_command);
    }
}
