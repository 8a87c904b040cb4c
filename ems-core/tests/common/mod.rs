//! What several of ems-core's integration tests share.

use ems_core::ems::profile::{PROFILE_VERSION, Profile};

/// A fit rider's profile with round numbers (4.8 m/s cruise, 55 % of the
/// ride in cruise), written out entry by entry so that a change to the
/// type defaults does not move these tests.
pub fn profile() -> Profile {
    Profile {
        version: PROFILE_VERSION,
        cruise_speed_mean_mps: 4.8,
        cruise_speed_var_m2ps2: 1.2,
        cruise_fraction: 0.55,
        cruise_efficiency: 1.35,
        alpha_start_w: 9.0,
        alpha_uphill_w: 6.0,
        beta_braking_w: -2.0,
        beta_downhill_w: -0.5,
    }
}
