//! Elevation profiles z(s) along a route, and their two input formats: a CSV with
//! columns `s_m,z_m` and a GPX track with elevations.
//!
//! The paper (Section 2.1) uses an analytic C∞ profile; real routes are sequences
//! of points. The planner needs a slope that is continuous in s (the exact
//! reference differentiates the dynamics along s), so the profile is read as:
//! slope σ_i at each point by the standard three-point derivative (one-sided at the
//! ends), slope linear between points, and z(s) its exact integral from z_0. For
//! points sampled from a smooth profile this differs from the data by O(h³); for a
//! noisy GPS track it is a light smoothing. Every energy balance (the heuristic's
//! potential-energy term) uses this same z(s), so the bound stays consistent with
//! the dynamics. Beyond the last point the road is flat.

use alloc::string::{String, ToString};
use alloc::vec::Vec;
use thiserror::Error;

use crate::math;

/// Most points a profile may have (a 100 km route at one point per metre).
pub const MAX_POINTS: usize = 100_000;
/// Largest GPX or CSV text accepted, bytes.
pub const MAX_TEXT_BYTES: usize = 8 * 1024 * 1024;
/// Longest route accepted, m.
pub const MAX_LENGTH_M: f64 = 100_000.0;
/// Steepest segment accepted, |dz/ds| (a 35 % grade is beyond any cycle path).
pub const MAX_GRADE: f64 = 0.35;
/// Altitudes accepted, m: from below the Dead Sea shore (−430 m) to above
/// Everest (8 849 m), the same range as fleetd's reservation routes. Only
/// differences enter the planner, but an altitude of 1e12 m is a unit or
/// parsing error upstream, and at that magnitude f64 keeps only 0.1 mm of
/// the differences.
pub const ALTITUDE_RANGE_M: (f64, f64) = (-500.0, 9_000.0);
/// GPX points closer than this to the previous one are dropped (GPS jitter at rest), m.
pub const GPX_MIN_STEP_M: f64 = 0.1;
/// Mean Earth radius used by the haversine distance, m (IUGG).
pub const EARTH_RADIUS_M: f64 = 6_371_008.8;

/// Why a profile was refused. Messages are meant for the user who sent the file.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ProfileError {
    /// Fewer than two points.
    #[error("the profile needs at least 2 points, got {0}")]
    TooFewPoints(usize),
    /// The two columns differ in length.
    #[error("the profile has {s_m} distances but {z_m} altitudes")]
    LengthMismatch {
        /// Distances given.
        s_m: usize,
        /// Altitudes given.
        z_m: usize,
    },
    /// Too many points.
    #[error("the profile has {got} points, more than the {max} accepted")]
    TooManyPoints {
        /// Points given.
        got: usize,
        /// Limit.
        max: usize,
    },
    /// The input text is too large.
    #[error("the profile input is {got} bytes, more than the {max} accepted")]
    TooLarge {
        /// Bytes given.
        got: usize,
        /// Limit.
        max: usize,
    },
    /// A value is NaN or infinite.
    #[error("profile point {index}: {field} must be a finite number")]
    NotFinite {
        /// Index of the point (0-based).
        index: usize,
        /// Which column.
        field: &'static str,
    },
    /// s does not increase strictly.
    #[error("profile point {index}: s_m must be strictly increasing ({s_m} after {prev_s_m})")]
    NotIncreasing {
        /// Index of the point (0-based).
        index: usize,
        /// Its abscissa, m.
        s_m: f64,
        /// The previous abscissa, m.
        prev_s_m: f64,
    },
    /// An altitude outside [`ALTITUDE_RANGE_M`].
    #[error(
        "profile point {index}: altitude {z_m} m is outside the {} to {} m accepted",
        ALTITUDE_RANGE_M.0,
        ALTITUDE_RANGE_M.1
    )]
    AltitudeOutOfRange {
        /// 0-based point index.
        index: usize,
        /// The altitude given, m.
        z_m: f64,
    },
    /// The route is longer than accepted.
    #[error("the profile is {0:.0} m long, more than the {MAX_LENGTH_M} m accepted")]
    TooLong(f64),
    /// A segment is steeper than any road.
    #[error("profile segment {index}: grade {grade:.3} is steeper than the {MAX_GRADE} accepted")]
    TooSteep {
        /// Index of the segment's first point.
        index: usize,
        /// Its grade dz/ds.
        grade: f64,
    },
    /// A CSV line could not be read.
    #[error("CSV line {line}: {reason}")]
    Csv {
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        reason: String,
    },
    /// A GPX document could not be read.
    #[error("GPX: {0}")]
    Gpx(String),
}

/// One input point of an elevation profile (unknown fields are refused, as
/// everywhere in fleetd's API: a misspelt `z_m` must not become a flat route).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ElevationPoint {
    /// Curvilinear abscissa along the route, m.
    pub s_m: f64,
    /// Altitude, m.
    pub z_m: f64,
}

/// One segment of the piecewise-linear slope ([`Profile::slope`]).
#[derive(Debug, Clone, Copy, PartialEq)]
struct SlopeSegment {
    /// Start, m.
    s_m: f64,
    /// Slope at the start.
    slope: f64,
    /// Slope change per metre, 1/m.
    rate_per_m: f64,
}

/// A validated elevation profile, shifted so that it starts at s = 0.
#[derive(Debug, Clone, PartialEq)]
pub struct Profile {
    s_m: Vec<f64>,
    /// Model altitude at each point (the integral of the slope), m.
    z_m: Vec<f64>,
    /// Slope dz/ds at each point.
    slope: Vec<f64>,
    /// Per segment i: `(s_i, σ_i, (σ_{i+1} − σ_i)/(s_{i+1} − s_i))`. The slope lookup
    /// runs in every RK4 stage of the planner: one record (one bounds check, one cache
    /// line) and one multiply-add instead of three arrays and a division.
    segments: Vec<SlopeSegment>,
    /// Spacing when the points are equally spaced (fast lookup), m.
    uniform_step_m: Option<f64>,
    /// `1/uniform_step_m` (0 when the spacing is not uniform), 1/m: the segment index
    /// without a division.
    inv_step_per_m: f64,
}

impl Profile {
    /// Build from abscissae `s_m` (strictly increasing) and altitudes `z_m`.
    pub fn new(s_m: Vec<f64>, z_m: Vec<f64>) -> Result<Self, ProfileError> {
        // Columns of different lengths are a caller's mistake, not a shorter
        // route: dropping the extra points silently planned a route the
        // caller did not give.
        if s_m.len() != z_m.len() {
            return Err(ProfileError::LengthMismatch {
                s_m: s_m.len(),
                z_m: z_m.len(),
            });
        }
        let n = s_m.len();
        if n < 2 {
            return Err(ProfileError::TooFewPoints(n));
        }
        if n > MAX_POINTS {
            return Err(ProfileError::TooManyPoints {
                got: n,
                max: MAX_POINTS,
            });
        }
        for i in 0..n {
            if !s_m[i].is_finite() {
                return Err(ProfileError::NotFinite {
                    index: i,
                    field: "s_m",
                });
            }
            if !z_m[i].is_finite() {
                return Err(ProfileError::NotFinite {
                    index: i,
                    field: "z_m",
                });
            }
            if !(ALTITUDE_RANGE_M.0..=ALTITUDE_RANGE_M.1).contains(&z_m[i]) {
                return Err(ProfileError::AltitudeOutOfRange {
                    index: i,
                    z_m: z_m[i],
                });
            }
            if i > 0 && (s_m[i] <= s_m[i - 1] || s_m[i].is_nan()) {
                return Err(ProfileError::NotIncreasing {
                    index: i,
                    s_m: s_m[i],
                    prev_s_m: s_m[i - 1],
                });
            }
        }
        let s0 = s_m[0];
        let s: Vec<f64> = s_m[..n].iter().map(|v| v - s0).collect();
        let length = s[n - 1];
        if length > MAX_LENGTH_M {
            return Err(ProfileError::TooLong(length));
        }
        let mut seg = Vec::with_capacity(n - 1);
        for i in 0..n - 1 {
            let g = (z_m[i + 1] - z_m[i]) / (s[i + 1] - s[i]);
            if math::abs(g) > MAX_GRADE {
                return Err(ProfileError::TooSteep { index: i, grade: g });
            }
            seg.push(g);
        }
        // Three-point derivative at interior points, one-sided at the ends.
        let mut slope = Vec::with_capacity(n);
        slope.push(seg[0]);
        for i in 1..n - 1 {
            let (h0, h1) = (s[i] - s[i - 1], s[i + 1] - s[i]);
            slope.push((seg[i - 1] * h1 + seg[i] * h0) / (h0 + h1));
        }
        slope.push(seg[n - 2]);
        // z is the exact integral of the piecewise-linear slope (trapezoids).
        let mut z = Vec::with_capacity(n);
        z.push(z_m[0]);
        for i in 1..n {
            let h = s[i] - s[i - 1];
            z.push(z[i - 1] + 0.5 * (slope[i - 1] + slope[i]) * h);
        }
        let h = s[1];
        let uniform = s
            .iter()
            .enumerate()
            .all(|(i, &v)| math::abs(v - i as f64 * h) <= 1e-9 * (1.0 + v));
        let segments = (0..n - 1)
            .map(|i| SlopeSegment {
                s_m: s[i],
                slope: slope[i],
                rate_per_m: (slope[i + 1] - slope[i]) / (s[i + 1] - s[i]),
            })
            .collect();
        Ok(Self {
            s_m: s,
            z_m: z,
            slope,
            segments,
            uniform_step_m: uniform.then_some(h),
            inv_step_per_m: if uniform { 1.0 / h } else { 0.0 },
        })
    }

    /// Build from input points.
    pub fn from_points(points: &[ElevationPoint]) -> Result<Self, ProfileError> {
        Self::new(
            points.iter().map(|p| p.s_m).collect(),
            points.iter().map(|p| p.z_m).collect(),
        )
    }

    /// Sample `f(s)` every `step_m` over `[0, length_m]` (the last point at `length_m`).
    ///
    /// The length and the point count are checked before anything is allocated:
    /// the count comes from the caller's numbers, and a 1e9 m route (or a step of
    /// 0, whose count saturated to `usize::MAX`) allocated gigabytes, or panicked,
    /// before [`Profile::new`] could refuse it.
    pub fn from_fn(
        length_m: f64,
        step_m: f64,
        f: impl Fn(f64) -> f64,
    ) -> Result<Self, ProfileError> {
        if !length_m.is_finite() {
            return Err(ProfileError::NotFinite {
                index: 0,
                field: "length_m",
            });
        }
        if !step_m.is_finite() {
            return Err(ProfileError::NotFinite {
                index: 0,
                field: "step_m",
            });
        }
        if length_m > MAX_LENGTH_M {
            return Err(ProfileError::TooLong(length_m));
        }
        if !(length_m > 0.0 && step_m > 0.0) {
            return Err(ProfileError::TooFewPoints(1));
        }
        let count = libm::ceil(length_m / step_m).max(1.0);
        if count >= MAX_POINTS as f64 {
            return Err(ProfileError::TooManyPoints {
                got: if count < usize::MAX as f64 {
                    count as usize + 1
                } else {
                    usize::MAX
                },
                max: MAX_POINTS,
            });
        }
        let n = count as usize;
        let s: Vec<f64> = (0..=n).map(|i| (i as f64 * step_m).min(length_m)).collect();
        let z = s.iter().map(|&v| f(v)).collect();
        Self::new(s, z)
    }

    /// Route length, m.
    pub fn length_m(&self) -> f64 {
        self.s_m[self.s_m.len() - 1]
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.s_m.len()
    }

    /// Always false: a profile has at least two points.
    pub fn is_empty(&self) -> bool {
        false
    }

    /// Abscissae of the points, m (from 0).
    pub fn s_points_m(&self) -> &[f64] {
        &self.s_m
    }

    /// Slope at each point.
    pub fn slope_points(&self) -> &[f64] {
        &self.slope
    }

    #[inline(always)]
    fn segment(&self, s_m: f64) -> usize {
        let n = self.s_m.len();
        if self.uniform_step_m.is_some() {
            // s·(1/h) may round to the neighbouring segment at a point; the slope and z
            // are continuous there, so either segment gives the same value.
            // Through i64: the saturating f64 → usize conversion costs three times as
            // much on x86-64, and s ≥ 0 here.
            let i = (s_m * self.inv_step_per_m) as i64 as usize;
            if i > n - 2 { n - 2 } else { i }
        } else {
            math::segment_index(&self.s_m, s_m).min(n - 2)
        }
    }

    /// Slope dz/ds at `s_m` (linear between points, 0 outside the route). Inlined
    /// into every RK4 stage (a call was a quarter of its cost).
    #[inline(always)]
    pub fn slope(&self, s_m: f64) -> f64 {
        if s_m.is_nan() || s_m < 0.0 || s_m > self.length_m() {
            return 0.0;
        }
        let i = self.segment(s_m);
        let g = &self.segments[i];
        g.slope + (s_m - g.s_m) * g.rate_per_m
    }

    /// Derivative of the slope d²z/ds² at `s_m` (piecewise constant), 1/m.
    #[inline]
    pub fn curvature_per_m(&self, s_m: f64) -> f64 {
        if s_m.is_nan() || s_m < 0.0 || s_m > self.length_m() {
            return 0.0;
        }
        self.segments[self.segment(s_m)].rate_per_m
    }

    /// Altitude z(s) consistent with [`Profile::slope`] (flat beyond the ends), m.
    pub fn z(&self, s_m: f64) -> f64 {
        let n = self.s_m.len();
        if s_m.is_nan() || s_m <= 0.0 {
            return self.z_m[0];
        }
        if s_m >= self.length_m() {
            return self.z_m[n - 1];
        }
        let i = self.segment(s_m);
        let d = s_m - self.s_m[i];
        self.z_m[i] + (self.slope[i] + 0.5 * self.segments[i].rate_per_m * d) * d
    }

    /// Smallest and largest slope over `[a_m, b_m]` (exact: the slope is linear
    /// between points, so its extremes lie at points or at the ends).
    pub fn slope_range(&self, a_m: f64, b_m: f64) -> (f64, f64) {
        let (sa, sb) = (self.slope(a_m), self.slope(b_m));
        let (mut lo, mut hi) = if sa < sb { (sa, sb) } else { (sb, sa) };
        if b_m > a_m && a_m < self.length_m() && b_m > 0.0 {
            let start = if a_m <= 0.0 { 0 } else { self.segment(a_m) + 1 };
            let mut i = start;
            while i < self.s_m.len() && self.s_m[i] < b_m {
                lo = lo.min(self.slope[i]);
                hi = hi.max(self.slope[i]);
                i += 1;
            }
            if b_m > self.length_m() || a_m < 0.0 {
                lo = lo.min(0.0);
                hi = hi.max(0.0);
            }
        }
        (lo, hi)
    }
}

/// Parse a CSV with columns `s_m,z_m` (a header line naming them is optional;
/// blank lines and lines starting with `#` are skipped).
pub fn parse_csv(text: &str) -> Result<Profile, ProfileError> {
    if text.len() > MAX_TEXT_BYTES {
        return Err(ProfileError::TooLarge {
            got: text.len(),
            max: MAX_TEXT_BYTES,
        });
    }
    let (mut s, mut z) = (Vec::new(), Vec::new());
    for (k, raw) in text.lines().enumerate() {
        let line = raw.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let mut cols = line.split(',').map(str::trim);
        let (a, b) = match (cols.next(), cols.next()) {
            (Some(a), Some(b)) => (a, b),
            _ => {
                return Err(ProfileError::Csv {
                    line: k + 1,
                    reason: "expected two columns s_m,z_m".to_string(),
                });
            }
        };
        if s.is_empty() && z.is_empty() && a.parse::<f64>().is_err() {
            if a == "s_m" && b == "z_m" {
                continue;
            }
            return Err(ProfileError::Csv {
                line: k + 1,
                reason: alloc::format!("header must be `s_m,z_m`, got `{line}`"),
            });
        }
        let parse = |v: &str, name: &str| {
            v.parse::<f64>().map_err(|_| ProfileError::Csv {
                line: k + 1,
                reason: alloc::format!("{name} `{v}` is not a number"),
            })
        };
        s.push(parse(a, "s_m")?);
        z.push(parse(b, "z_m")?);
        if s.len() > MAX_POINTS {
            return Err(ProfileError::TooManyPoints {
                got: s.len(),
                max: MAX_POINTS,
            });
        }
    }
    Profile::new(s, z)
}

/// Great-circle distance between two WGS84 positions (haversine on the mean sphere), m.
pub fn haversine_m(lat1_deg: f64, lon1_deg: f64, lat2_deg: f64, lon2_deg: f64) -> f64 {
    let (p1, p2) = (math::deg_to_rad(lat1_deg), math::deg_to_rad(lat2_deg));
    let dp = p2 - p1;
    let dl = math::deg_to_rad(lon2_deg - lon1_deg);
    let a = libm::pow(math::sin(dp / 2.0), 2.0)
        + math::cos(p1) * math::cos(p2) * libm::pow(math::sin(dl / 2.0), 2.0);
    2.0 * EARTH_RADIUS_M * libm::asin(math::sqrt(math::clamp(a, 0.0, 1.0)))
}

/// Value of attribute `name` inside a tag's text (`lat="…"` or `lat='…'`).
fn attribute<'a>(tag: &'a str, name: &str) -> Option<&'a str> {
    let mut rest = tag;
    while let Some(pos) = rest.find(name) {
        let before_ok = pos == 0 || rest.as_bytes()[pos - 1].is_ascii_whitespace();
        let after = rest[pos + name.len()..].trim_start();
        if before_ok && let Some(after_eq) = after.strip_prefix('=') {
            let after_eq = after_eq.trim_start();
            let quote = after_eq.chars().next()?;
            if quote == '"' || quote == '\'' {
                let body = &after_eq[1..];
                let end = body.find(quote)?;
                return Some(&body[..end]);
            }
            return None;
        }
        rest = &rest[pos + name.len()..];
    }
    None
}

/// Parse the track points (`<trkpt lat=… lon=…><ele>…</ele></trkpt>`) of a GPX
/// document into a profile: s is the cumulated haversine distance, z the `<ele>`.
/// Route points (`<rtept>`) are read when there is no track. Every point must carry
/// an elevation. Points closer than [`GPX_MIN_STEP_M`] to the previous kept point are
/// dropped.
pub fn parse_gpx(text: &str) -> Result<Profile, ProfileError> {
    if text.len() > MAX_TEXT_BYTES {
        return Err(ProfileError::TooLarge {
            got: text.len(),
            max: MAX_TEXT_BYTES,
        });
    }
    if !text.contains("<gpx") {
        return Err(ProfileError::Gpx("no <gpx> element".to_string()));
    }
    let tag = if text.contains("<trkpt") {
        "trkpt"
    } else {
        "rtept"
    };
    let open = alloc::format!("<{tag}");
    let (mut s, mut z) = (Vec::new(), Vec::new());
    let mut prev: Option<(f64, f64)> = None;
    let mut dist = 0.0;
    let mut rest = text;
    let mut index = 0usize;
    while let Some(pos) = rest.find(&open) {
        rest = &rest[pos + open.len()..];
        let head_end = rest.find('>').ok_or_else(|| {
            ProfileError::Gpx(alloc::format!("point {index}: unterminated <{tag}>"))
        })?;
        let head = &rest[..head_end];
        let num = |name: &str| -> Result<f64, ProfileError> {
            let v = attribute(head, name).ok_or_else(|| {
                ProfileError::Gpx(alloc::format!("point {index}: missing attribute {name}"))
            })?;
            let x: f64 = v.trim().parse().map_err(|_| {
                ProfileError::Gpx(alloc::format!(
                    "point {index}: {name} `{v}` is not a number"
                ))
            })?;
            if !x.is_finite() {
                return Err(ProfileError::Gpx(alloc::format!(
                    "point {index}: {name} must be finite"
                )));
            }
            Ok(x)
        };
        let (lat, lon) = (num("lat")?, num("lon")?);
        if !(-90.0..=90.0).contains(&lat) || !(-180.0..=180.0).contains(&lon) {
            return Err(ProfileError::Gpx(alloc::format!(
                "point {index}: lat/lon out of range"
            )));
        }
        let self_closing = head.trim_end().ends_with('/');
        let body = if self_closing {
            ""
        } else {
            // A point's body ends at its `</tag>`, and that must come before the
            // next point opens. Searching the whole rest for it made a document of
            // unclosed points quadratic (200 kB of them: half a gigabyte scanned,
            // on the thread that serves the request), and let a point without
            // `<ele>` take the next point's elevation.
            let after = &rest[head_end..];
            let window = &after[..after.find(&open).unwrap_or(after.len())];
            let close = alloc::format!("</{tag}>");
            let end = window.find(&close).ok_or_else(|| {
                ProfileError::Gpx(alloc::format!(
                    "point {index}: no </{tag}> before the next point"
                ))
            })?;
            &window[..end]
        };
        let ele = body
            .find("<ele>")
            .and_then(|a| {
                body[a + 5..]
                    .find("</ele>")
                    .map(|b| &body[a + 5..a + 5 + b])
            })
            .ok_or_else(|| {
                ProfileError::Gpx(alloc::format!("point {index} has no <ele> elevation"))
            })?;
        let e: f64 = ele.trim().parse().map_err(|_| {
            ProfileError::Gpx(alloc::format!(
                "point {index}: elevation `{}` is not a number",
                ele.trim()
            ))
        })?;
        if !e.is_finite() {
            return Err(ProfileError::Gpx(alloc::format!(
                "point {index}: elevation must be finite"
            )));
        }
        let keep = match prev {
            None => true,
            Some((plat, plon)) => {
                let d = haversine_m(plat, plon, lat, lon);
                if d >= GPX_MIN_STEP_M {
                    dist += d;
                    true
                } else {
                    false
                }
            }
        };
        if keep {
            prev = Some((lat, lon));
            s.push(dist);
            z.push(e);
            if s.len() > MAX_POINTS {
                return Err(ProfileError::TooManyPoints {
                    got: s.len(),
                    max: MAX_POINTS,
                });
            }
        }
        index += 1;
    }
    if index == 0 {
        return Err(ProfileError::Gpx(
            "no <trkpt> or <rtept> points".to_string(),
        ));
    }
    Profile::new(s, z)
}

/// Parse either format: text whose first non-blank character is `<` is GPX, else CSV.
pub fn parse_profile(text: &str) -> Result<Profile, ProfileError> {
    if text.trim_start().starts_with('<') {
        parse_gpx(text)
    } else {
        parse_csv(text)
    }
}

/// The smooth validation route of this crate (the A* paper's altitude profile is not
/// published, DESIGN.md): a descent then climbs, `z(s) = 10·cos(2πs/1400 m) +
/// 3·sin(2πs/450 m + 0.5)`, grades up to about 8.7 %, sampled every metre over
/// `length_m`. Rides of 250 m to 3 km start at s = 0 on it, as the paper's rides of
/// 250 m to 1000 m start on its Fig. 1 profile.
pub fn validation_route(length_m: f64) -> Profile {
    let two_pi = 2.0 * core::f64::consts::PI;
    Profile::from_fn(length_m, 1.0, |s| {
        10.0 * math::cos(two_pi * s / 1400.0) + 3.0 * math::sin(two_pi * s / 450.0 + 0.5)
    })
    .expect("the validation route is valid by construction")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slope_and_z_follow_a_smooth_profile() {
        let f = |s: f64| 10.0 * math::sin(s / 100.0);
        let p = Profile::from_fn(1000.0, 1.0, f).unwrap();
        for &s in &[3.3, 250.0, 512.7, 999.0] {
            assert!((p.slope(s) - 0.1 * math::cos(s / 100.0)).abs() < 1e-4);
            assert!((p.z(s) - f(s)).abs() < 1e-3, "{s}: {} vs {}", p.z(s), f(s));
        }
        let (lo, hi) = p.slope_range(0.0, 1000.0);
        assert!(lo < -0.0999 && hi > 0.0999);
    }

    #[test]
    fn rejects_non_increasing_s_with_the_point_named() {
        let err = parse_csv("s_m,z_m\n0,0\n10,1\n10,2\n").unwrap_err();
        assert!(
            matches!(err, ProfileError::NotIncreasing { index: 2, .. }),
            "{err}"
        );
        assert!(err.to_string().contains("strictly increasing"));
    }

    #[test]
    fn rejects_columns_of_different_lengths() {
        let err = Profile::new(alloc::vec![0.0, 10.0, 20.0], alloc::vec![0.0, 1.0]).unwrap_err();
        assert_eq!(err, ProfileError::LengthMismatch { s_m: 3, z_m: 2 });
        assert!(
            err.to_string().contains("3 distances but 2 altitudes"),
            "{err}"
        );
        assert!(Profile::new(alloc::vec![0.0, 10.0], alloc::vec![0.0, 1.0]).is_ok());
    }

    #[test]
    fn rejects_nan() {
        let err = parse_csv("0,0\n10,NaN\n").unwrap_err();
        assert!(
            matches!(
                err,
                ProfileError::NotFinite {
                    index: 1,
                    field: "z_m"
                }
            ),
            "{err}"
        );
    }

    #[test]
    fn rejects_altitudes_no_road_has_with_the_point_named() {
        // A flat route a trillion metres up: no grade to refuse, but a unit error.
        let err = parse_csv("0,1e12\n10,1e12\n").unwrap_err();
        assert!(
            matches!(err, ProfileError::AltitudeOutOfRange { index: 0, .. }),
            "{err}"
        );
        assert!(err.to_string().contains("-500 to 9000 m"), "{err}");
        assert!(parse_csv("0,-430\n10,-430\n").is_ok(), "the Dead Sea shore");
        assert!(parse_csv("0,5100\n100,5110\n").is_ok(), "a high pass");
    }

    #[test]
    fn elevation_points_refuse_unknown_fields() {
        let e = serde_json::from_str::<ElevationPoint>(r#"{"s_m":0,"z":1,"z_m":1}"#).unwrap_err();
        assert!(e.to_string().contains("unknown field"), "{e}");
    }

    #[test]
    fn rejects_garbage_lines() {
        assert!(matches!(
            parse_csv("0,0\n10\n"),
            Err(ProfileError::Csv { line: 2, .. })
        ));
        assert!(matches!(
            parse_csv("a,b\n0,0\n"),
            Err(ProfileError::Csv { line: 1, .. })
        ));
    }

    #[test]
    fn gpx_track_becomes_a_haversine_profile() {
        // Three points 0.001° of latitude apart (≈ 111.2 m each) climbing 2 m each.
        let gpx = r#"<?xml version="1.0"?><gpx version="1.1"><trk><trkseg>
            <trkpt lat="45.000" lon="1.0"><ele>100</ele></trkpt>
            <trkpt lat='45.001' lon='1.0'><ele>102</ele><time>x</time></trkpt>
            <trkpt lon="1.0" lat="45.002"><ele>104.0</ele></trkpt>
        </trkseg></trk></gpx>"#;
        let p = parse_profile(gpx).unwrap();
        assert_eq!(p.len(), 3);
        let per_milli_degree = EARTH_RADIUS_M * math::deg_to_rad(0.001);
        assert!((p.length_m() - 2.0 * per_milli_degree).abs() < 1e-6);
        assert!((p.z(p.length_m()) - 104.0).abs() < 1e-9);
    }

    #[test]
    fn gpx_without_elevation_is_refused() {
        let gpx = r#"<gpx><trk><trkseg><trkpt lat="45" lon="1"></trkpt>
            <trkpt lat="45.001" lon="1"></trkpt></trkseg></trk></gpx>"#;
        let err = parse_gpx(gpx).unwrap_err();
        assert!(err.to_string().contains("no <ele>"), "{err}");
    }

    /// A point must close before the next one opens. An unclosed point used
    /// to take its body (and its elevation) from as far as the next
    /// `</trkpt>` anywhere in the text: a point without `<ele>` borrowed the
    /// next point's, and a document of unclosed points was read in time
    /// quadratic in its length (200 kB: half a gigabyte scanned) before it
    /// was refused for having too few distinct points.
    #[test]
    fn a_point_must_close_before_the_next_one_opens() {
        let borrowed = r#"<gpx><trk><trkseg><trkpt lat="45" lon="1">
            <trkpt lat="45.001" lon="1"><ele>5</ele></trkpt></trkseg></trk></gpx>"#;
        let err = parse_gpx(borrowed).unwrap_err().to_string();
        assert!(
            err.contains("point 0: no </trkpt> before the next point"),
            "{err}"
        );
        let mut unclosed = "<gpx>".to_string();
        for _ in 0..5_000 {
            unclosed.push_str(r#"<trkpt lat="0" lon="0"><ele>0</ele>"#);
        }
        unclosed.push_str("</trkpt></gpx>");
        let err = parse_gpx(&unclosed).unwrap_err().to_string();
        assert!(
            err.contains("point 0: no </trkpt>"),
            "refused at the first point: {err}"
        );
        // The last point may close at the very end.
        let last = r#"<gpx><trkpt lat="45" lon="1"><ele>1</ele></trkpt>
            <trkpt lat="45.001" lon="1"><ele>2</ele>  </trkpt></gpx>"#;
        assert_eq!(parse_gpx(last).unwrap().len(), 2);
    }

    #[test]
    fn oversized_input_is_refused() {
        let big = "<gpx>".to_string() + &" ".repeat(MAX_TEXT_BYTES);
        assert!(matches!(
            parse_profile(&big),
            Err(ProfileError::TooLarge { .. })
        ));
    }
}
