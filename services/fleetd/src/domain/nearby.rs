//! Ranking of free bikes for a rider: by walking distance, and by what the
//! fleet needs (DESIGN.md step 1: a bike low on charge is recommended to a
//! rider, who will recharge it on the ride).

pub use ems_core::plan::profile::EARTH_RADIUS_M;

/// Great-circle distance between two WGS84 points, m: ems-core's haversine, the
/// same one the planner measures GPX tracks with.
pub fn distance_m(lat1: f64, lon1: f64, lat2: f64, lon2: f64) -> f64 {
    ems_core::plan::profile::haversine_m(lat1, lon1, lat2, lon2)
}

/// The latitude/longitude half-widths of a box holding a circle of `radius_m`
/// around `lat` (used to pre-filter in the database).
pub fn bounding_box(lat: f64, radius_m: f64) -> (f64, f64) {
    let dlat = (radius_m / EARTH_RADIUS_M).to_degrees();
    let coslat = lat.to_radians().cos().max(0.01);
    (dlat, (dlat / coslat).min(180.0))
}

/// The longitude intervals, inside −180..=180, of the box `lon ± dlon`.
///
/// Why two: near the antimeridian the box runs past ±180° and a single
/// `BETWEEN` then matches nothing on the other side (a rider at 179.999° W
/// did not see a bike 200 m away at 179.999° E); the part beyond is wrapped
/// around. A box as wide as the world is the one interval −180..=180.
pub fn lon_ranges(lon: f64, dlon: f64) -> Vec<(f64, f64)> {
    let (lo, hi) = (lon - dlon, lon + dlon);
    if hi - lo >= 360.0 {
        vec![(-180.0, 180.0)]
    } else if lo < -180.0 {
        vec![(-180.0, hi), (lo + 360.0, 180.0)]
    } else if hi > 180.0 {
        vec![(lo, 180.0), (-180.0, hi - 360.0)]
    } else {
        vec![(lo, hi)]
    }
}

/// How much a bike needs charge, 0..1: how far below `target_soc` it stands,
/// relative to the target.
pub fn need(soc: f64, target_soc: f64) -> f64 {
    if target_soc <= 0.0 {
        return 0.0;
    }
    ((target_soc - soc) / target_soc).clamp(0.0, 1.0)
}

/// Ranking score, m (lower is better): the walking distance less a bonus of up
/// to `need_bonus_m` for a bike that needs charge. A rider walks a little
/// further to a needy bike, never much further.
pub fn score_m(distance_m: f64, soc: f64, target_soc: f64, need_bonus_m: f64) -> f64 {
    distance_m - need_bonus_m * need(soc, target_soc)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn distance_of_one_degree_of_latitude() {
        let d = distance_m(45.0, 9.0, 46.0, 9.0);
        assert!((d - 111_195.0).abs() < 50.0, "{d}");
        assert_eq!(distance_m(45.0, 9.0, 45.0, 9.0), 0.0);
    }

    #[test]
    fn a_needy_bike_a_little_further_ranks_first() {
        let near_full = score_m(100.0, 0.9, 0.6, 300.0);
        let further_low = score_m(250.0, 0.2, 0.6, 300.0);
        assert!(further_low < near_full);
        // ...but not one far away.
        assert!(score_m(900.0, 0.0, 0.6, 300.0) > near_full);
    }

    #[test]
    fn boxes_wrap_around_the_antimeridian() {
        assert_eq!(lon_ranges(9.0, 1.0), vec![(8.0, 10.0)]);
        assert_eq!(
            lon_ranges(179.5, 1.0),
            vec![(178.5, 180.0), (-180.0, -179.5)]
        );
        assert_eq!(
            lon_ranges(-179.5, 1.0),
            vec![(-180.0, -178.5), (179.5, 180.0)]
        );
        assert_eq!(lon_ranges(0.0, 180.0), vec![(-180.0, 180.0)]);
    }

    #[test]
    fn box_contains_the_circle() {
        let (dlat, dlon) = bounding_box(45.0, 1000.0);
        assert!(distance_m(45.0, 9.0, 45.0 + dlat, 9.0) >= 999.0);
        assert!(distance_m(45.0, 9.0, 45.0, 9.0 + dlon) >= 999.0);
    }
}
