//! One-dimensional minimisation in a bracket: Brent's method (R. P. Brent,
//! *Algorithms for Minimization without Derivatives*, 1973, ch. 5, the
//! procedure `localmin`).
//!
//! Why Brent and not golden section: inside a small bracket a smooth function
//! is close to a parabola, and a parabola through three points lands on its
//! minimum in a few steps, where golden section only shrinks the bracket by
//! 0.618 per evaluation. Brent takes the parabolic step when it stays inside
//! the bracket and shrinks it enough, and a golden step otherwise, so it is
//! never much worse than golden section (on a kink or a flat stretch) and
//! usually needs a third of the evaluations. Each evaluation depends on the
//! one before, so on π_2's Hamiltonian (one `exp`, one `sqrt` and two
//! divisions on the critical path) the count of evaluations is the cost.
//!
//! No allocation, a bounded number of evaluations, no panic: a NaN value
//! compares as worse than any number and the search goes on in the rest of
//! the bracket.

/// (3 − √5)/2, the golden-section fraction.
const GOLDEN: f64 = 0.381_966_011_250_105_1;

/// Relative part of the tolerance: about √ε, below which the parabola of
/// three nearly equal values is rounding noise.
const REL_TOL: f64 = 1.5e-8;

/// The minimum found by [`brent`]: its abscissa, its value and how many times
/// the function was called.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Minimum {
    /// Where.
    pub x: f64,
    /// f(x).
    pub value: f64,
    /// Function evaluations made (the one at the start point is the caller's).
    pub evaluations: usize,
}

/// Minimise `f` over `[a, b]` from a start point `x0` inside it whose value
/// `f0` the caller already knows (a scan's best point), until the bracket
/// around the best point is `2·(REL_TOL·|x| + abs_tol)` wide or `max_evals`
/// evaluations are spent. The result is never worse than `(x0, f0)` and
/// always inside `[a, b]`.
pub fn brent(
    mut f: impl FnMut(f64) -> f64,
    (mut a, mut b): (f64, f64),
    (x0, f0): (f64, f64),
    abs_tol: f64,
    max_evals: usize,
) -> Minimum {
    if b < a {
        core::mem::swap(&mut a, &mut b);
    }
    let mut best = Minimum {
        x: crate::math::clamp(x0, a, b),
        value: f0,
        evaluations: 0,
    };
    // A NaN start value is worse than anything the search finds.
    let mut fx = if f0.is_nan() { f64::INFINITY } else { f0 };
    let (mut x, mut w, mut v) = (best.x, best.x, best.x);
    let (mut fw, mut fv) = (fx, fx);
    // d: the step just taken; e: the one before it (Brent's bookkeeping
    // that makes a parabolic step prove itself against the last two).
    let (mut d, mut e) = (0.0f64, 0.0f64);
    while best.evaluations < max_evals {
        let m = 0.5 * (a + b);
        let tol1 = REL_TOL * x.abs() + abs_tol;
        let tol2 = 2.0 * tol1;
        if (x - m).abs() <= tol2 - 0.5 * (b - a) {
            break;
        }
        let mut golden = true;
        if e.abs() > tol1 {
            // The parabola through (x, fx), (w, fw), (v, fv): its vertex is
            // at x + p/q.
            let r = (x - w) * (fx - fv);
            let mut q = (x - v) * (fx - fw);
            let mut p = (x - v) * q - (x - w) * r;
            q = 2.0 * (q - r);
            if q > 0.0 {
                p = -p;
            } else {
                q = -q;
            }
            let e_before = e;
            e = d;
            // Accepted only inside the bracket and shorter than half the
            // step before last (else it is not converging).
            if p.abs() < (0.5 * q * e_before).abs() && p > q * (a - x) && p < q * (b - x) {
                d = p / q;
                let u = x + d;
                if u - a < tol2 || b - u < tol2 {
                    d = tol1.copysign(m - x);
                }
                golden = false;
            }
        }
        if golden {
            e = if x >= m { a - x } else { b - x };
            d = GOLDEN * e;
        }
        let u = if d.abs() >= tol1 {
            x + d
        } else {
            x + tol1.copysign(d)
        };
        let fu_raw = f(u);
        best.evaluations += 1;
        let fu = if fu_raw.is_nan() {
            f64::INFINITY
        } else {
            fu_raw
        };
        if fu <= fx {
            if u >= x {
                a = x;
            } else {
                b = x;
            }
            (v, fv) = (w, fw);
            (w, fw) = (x, fx);
            (x, fx) = (u, fu);
            if fu_raw <= best.value || best.value.is_nan() {
                best.x = u;
                best.value = fu_raw;
            }
        } else {
            if u < x {
                a = u;
            } else {
                b = u;
            }
            if fu <= fw || w == x {
                (v, fv) = (w, fw);
                (w, fw) = (u, fu);
            } else if fu <= fv || v == x || v == w {
                (v, fv) = (u, fu);
            }
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_parabola_takes_a_few_evaluations() {
        let f = |x: f64| (x - 1.234_567).powi(2) + 3.0;
        let m = brent(f, (0.0, 4.0), (0.5, f(0.5)), 1e-9, 100);
        assert!((m.x - 1.234_567).abs() < 1e-7, "{m:?}");
        assert!(m.evaluations <= 8, "{m:?}");
    }

    #[test]
    fn it_needs_fewer_evaluations_than_golden_section_on_a_smooth_function() {
        // A sigmoid-like smooth function, as π_2's Hamiltonian is.
        let f =
            |x: f64| 1.0 / (1.0 + libm::exp(-0.3 * (x - 10.0))) + 0.2 * (x - 4.0).powi(2) / 100.0;
        let m = brent(f, (0.0, 20.0), (10.0, f(10.0)), 1e-6, 100);
        // Golden section needs ln(1e-6/20)/ln(0.618) ≈ 35 evaluations.
        assert!(m.evaluations < 20, "{m:?}");
        for k in 0..=20_000 {
            let x = 20.0 * k as f64 / 20_000.0;
            assert!(m.value <= f(x) + 1e-12, "{x}: {m:?}");
        }
    }

    #[test]
    fn a_kink_and_the_bracket_ends_are_found() {
        let kink = |x: f64| (x - 0.3).abs();
        let m = brent(kink, (0.0, 1.0), (0.9, kink(0.9)), 1e-9, 200);
        assert!((m.x - 0.3).abs() < 1e-6, "{m:?}");
        // The minimum at an end of the bracket, from the other end.
        let slope = |x: f64| 2.0 * x;
        let m = brent(slope, (-1.0, 1.0), (1.0, 2.0), 1e-9, 200);
        assert!((m.x + 1.0).abs() < 1e-6, "{m:?}");
        assert!(m.x >= -1.0);
    }

    #[test]
    fn never_worse_than_the_start_and_never_outside() {
        // A function NaN on half the bracket, and one that is NaN everywhere.
        let half = |x: f64| if x < 0.5 { f64::NAN } else { x };
        let m = brent(half, (0.0, 1.0), (0.8, 0.8), 1e-9, 50);
        assert!(m.value <= 0.8 && (0.0..=1.0).contains(&m.x), "{m:?}");
        let m = brent(|_| f64::NAN, (0.0, 1.0), (0.25, 7.0), 1e-9, 50);
        assert_eq!((m.x, m.value), (0.25, 7.0));
        assert!(m.evaluations <= 50);
        // A reversed bracket is the same bracket; a degenerate one costs nothing.
        let m = brent(|x| x * x, (1.0, -1.0), (0.5, 0.25), 1e-9, 50);
        assert!(m.x.abs() < 1e-6, "{m:?}");
        let m = brent(|x| x * x, (2.0, 2.0), (2.0, 4.0), 1e-9, 50);
        assert_eq!((m.x, m.evaluations), (2.0, 0));
    }
}
