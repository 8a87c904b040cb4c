//! Small numeric helpers on top of [`libm`].
//!
//! All transcendental functions go through `libm`, with or without `std`, so
//! that a seeded simulation gives bit-identical results on every target.

/// Standard gravity, m/s².
pub const G_MPS2: f64 = 9.81;

/// Clamp `x` into `[lo, hi]`; a NaN input returns `lo` (the safe side for
/// limits such as currents and torques, whose lower bound is a stop).
#[inline]
pub fn clamp(x: f64, lo: f64, hi: f64) -> f64 {
    if x.is_nan() || x < lo {
        lo
    } else if x > hi {
        hi
    } else {
        x
    }
}

/// Sign of `x` as -1, 0 or +1 (0 for zero and NaN).
#[inline]
pub fn sign(x: f64) -> f64 {
    if x > 0.0 {
        1.0
    } else if x < 0.0 {
        -1.0
    } else {
        0.0
    }
}

/// One step of a first-order filter: `y` moves by `gain` of the way to `x`.
///
/// Once `y` is within 1e-30 of `x` it is set to `x`. A filter decaying towards
/// zero (the slope on a flat road, the speed at a red light) otherwise walks
/// down into subnormal numbers, and every operation on a subnormal costs about
/// a hundred cycles on x86: measured, that was 40 % of the trip generator's
/// time. 1e-30 is far below any physical resolution (and below the rounding of
/// any sum with a value above 1e-14), so the snap changes no result.
#[inline]
pub fn approach(y: f64, x: f64, gain: f64) -> f64 {
    let next = y + gain * (x - y);
    if abs(next - x) < 1e-30 { x } else { next }
}

/// `libm::sin`.
#[inline]
pub fn sin(x: f64) -> f64 {
    libm::sin(x)
}
/// `libm::cos`.
#[inline]
pub fn cos(x: f64) -> f64 {
    libm::cos(x)
}
/// `libm::sincos`: (sin x, cos x) with one argument reduction; the same bits as
/// [`sin`] and [`cos`] called apart.
#[inline]
pub fn sincos(x: f64) -> (f64, f64) {
    libm::sincos(x)
}

/// `libm::sqrt`.
#[inline]
pub fn sqrt(x: f64) -> f64 {
    libm::sqrt(x)
}
/// `libm::exp`.
#[inline]
pub fn exp(x: f64) -> f64 {
    libm::exp(x)
}
/// `libm::ln`.
#[inline]
pub fn ln(x: f64) -> f64 {
    libm::log(x)
}
/// `libm::atan`.
#[inline]
pub fn atan(x: f64) -> f64 {
    libm::atan(x)
}
/// `libm::erf`.
#[inline]
pub fn erf(x: f64) -> f64 {
    libm::erf(x)
}
/// `libm::fabs`.
#[inline]
pub fn abs(x: f64) -> f64 {
    libm::fabs(x)
}

/// Linear interpolation in a table `xs` (strictly increasing) → `ys`, clamped
/// at both ends. Used for nominal curves and lookup maps.
pub fn interp(xs: &[f64], ys: &[f64], x: f64) -> f64 {
    let n = xs.len().min(ys.len());
    if n == 0 {
        return 0.0;
    }
    if x.is_nan() || x <= xs[0] {
        return ys[0];
    }
    if x >= xs[n - 1] {
        return ys[n - 1];
    }
    let i = segment_index(&xs[..n], x);
    let t = (x - xs[i]) / (xs[i + 1] - xs[i]);
    ys[i] + t * (ys[i + 1] - ys[i])
}

/// Index `i` such that `xs[i] <= x < xs[i + 1]` for `x` inside the table
/// (binary search; `xs` strictly increasing with at least two entries).
pub fn segment_index(xs: &[f64], x: f64) -> usize {
    let (mut lo, mut hi) = (0usize, xs.len() - 1);
    while hi - lo > 1 {
        let mid = (lo + hi) / 2;
        if xs[mid] <= x {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    lo
}

/// Degrees to radians.
#[inline]
pub fn deg_to_rad(deg: f64) -> f64 {
    deg * core::f64::consts::PI / 180.0
}

/// km/h to m/s.
#[inline]
pub fn kmh_to_mps(kmh: f64) -> f64 {
    kmh / 3.6
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interp_clamps_and_interpolates() {
        let xs = [0.0, 1.0, 3.0];
        let ys = [0.0, 10.0, 30.0];
        assert_eq!(interp(&xs, &ys, -1.0), 0.0);
        assert_eq!(interp(&xs, &ys, 0.5), 5.0);
        assert_eq!(interp(&xs, &ys, 2.0), 20.0);
        assert_eq!(interp(&xs, &ys, 9.0), 30.0);
        assert_eq!(interp(&xs, &ys, f64::NAN), 0.0);
    }

    #[test]
    fn approach_reaches_its_target_exactly_and_never_goes_subnormal() {
        // The trip generator's 0.8 Hz filter at 100 Hz, decaying from a 5 % slope.
        let gain = 1.0 - exp(-0.01 * 2.0 * core::f64::consts::PI * 0.8);
        let mut y = 0.05;
        for _ in 0..200_000 {
            y = approach(y, 0.0, gain);
            assert!(y == 0.0 || y.is_normal(), "subnormal state {y:e}");
        }
        assert_eq!(y, 0.0);
        // Far from the target it is the plain filter step.
        assert_eq!(approach(1.0, 3.0, 0.25), 1.5);
        assert!(approach(f64::NAN, 1.0, 0.5).is_nan());
    }

    #[test]
    fn clamp_sends_nan_to_the_lower_bound() {
        assert_eq!(clamp(f64::NAN, -2.0, 3.0), -2.0);
        assert_eq!(clamp(5.0, -2.0, 3.0), 3.0);
    }
}
