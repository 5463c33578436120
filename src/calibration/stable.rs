//! Overflow-safe building blocks of the metrics: every finite (μ, σ, y) triple gives a finite metric whenever the
//! exact value fits in an f64, and an [`Error`] naming the metric and the row otherwise (never NaN or ±∞, which
//! serde_json would write as `null`). Takes per-row values; gives means, normalised residuals and range checks.
//!
//! - The normalised residual (μ − y)/σ is computed as 2·((μ/2 − y/2)/σ) when μ − y overflows (μ and y of
//!   opposite sign near ±f64::MAX); it may still be ±∞ when the true ratio is beyond f64, which only ever meets a
//!   comparison (the calibration counts) or the explicit tail branches below.
//! - Means: Σx/n, and Σ(x/n) when the sum overflows although the mean does not.
//! - Metrics homogeneous of degree 1 in (μ, σ, y) (CRPS, check and interval scores, sharpness) are recomputed
//!   with every input scaled by [`DOWN`] = 2⁻¹⁶ (exact in binary) when the direct value overflows, then scaled
//!   back: 2¹⁶ is far more headroom than the largest intermediate needs (the interval score's 2/(1 − 0.99)·(l − y)
//!   is below 10³·max|input|).

use crate::{Error, Result};

/// The scale of the fallback pass of degree-1 metrics (a power of two, so scaling normal numbers is exact).
pub const DOWN: f64 = 1.0 / 65536.0;

/// (μ − y)/σ without the intermediate overflow of μ − y (see the module docs). σ > 0 and finite inputs assumed.
pub fn residual_over_std(pred: f64, std: f64, truth: f64) -> f64 {
    let r = pred - truth;
    if r.is_finite() {
        r / std
    } else {
        2.0 * ((0.5 * pred - 0.5 * truth) / std)
    }
}

/// The mean of f(0), …, f(n − 1): Σ/n, or Σ(f(i)/n) when Σ overflows. n ≥ 1.
pub fn mean_by(n: usize, f: impl Fn(usize) -> f64) -> f64 {
    let nf = n as f64;
    let s: f64 = (0..n).map(&f).sum();
    if s.is_finite() {
        return s / nf;
    }
    (0..n).map(|i| f(i) / nf).sum()
}

/// A metric homogeneous of degree 1 in its inputs, given as `f(scale)` = the metric of the inputs times `scale`:
/// f(1), or f(2⁻¹⁶)·2¹⁶ when f(1) is not finite (which is ±∞ again only when the true value is beyond f64).
pub fn rescaled(f: impl Fn(f64) -> f64) -> f64 {
    let v = f(1.0);
    if v.is_finite() {
        return v;
    }
    f(DOWN) / DOWN
}

/// `value` when finite; else an error saying `metric` of these finite inputs is beyond the f64 range, naming the
/// row with the largest term (`term(i)`, compared by magnitude, ∞ counting as largest) through `row`.
pub fn representable(
    metric: &str,
    value: f64,
    n: usize,
    term: impl Fn(usize) -> f64,
    row: &dyn Fn(usize) -> String,
) -> Result<f64> {
    if value.is_finite() {
        return Ok(value);
    }
    let worst = (0..n).map(|i| (i, term(i).abs())).fold((0, f64::NEG_INFINITY), |b, (i, t)| {
        if t.is_nan() || t > b.1 {
            (i, if t.is_nan() { f64::INFINITY } else { t })
        } else {
            b
        }
    });
    Err(Error::invalid(
        metric,
        format!(
            "the value is beyond the f64 range (|x| > {:e}) although every input is finite; the largest \
             contribution comes from {}",
            f64::MAX,
            row(worst.0)
        ),
    ))
}

/// The default row name of the library functions: `row i (y_pred = …, y_std = …, y_true = …)`.
pub fn default_row_name<'a>(y_pred: &'a [f64], y_std: &'a [f64], y_true: &'a [f64]) -> impl Fn(usize) -> String + 'a {
    move |i| format!("row {i} (y_pred = {:e}, y_std = {:e}, y_true = {:e})", y_pred[i], y_std[i], y_true[i])
}

/// √(Σx²/n) without overflow or underflow of x²: direct when Σx² is a finite normal number, else scaled by max|x|.
pub fn root_mean_square(xs: &[f64]) -> f64 {
    let n = xs.len() as f64;
    let ss: f64 = xs.iter().map(|x| x * x).sum();
    if ss.is_finite() && ss >= f64::MIN_POSITIVE {
        return (ss / n).sqrt();
    }
    let m = xs.iter().fold(0.0f64, |a, x| a.max(x.abs()));
    if m == 0.0 || !m.is_finite() {
        return m;
    }
    (xs.iter().map(|x| (x / m) * (x / m)).sum::<f64>() / n).sqrt() * m
}
