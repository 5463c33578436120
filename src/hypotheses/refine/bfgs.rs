//! BFGS with an Armijo line search, as a request/feed state machine so many minimisations can share one batched
//! evaluation per step (scipy's defaults).

// `!(x > 0.0)` is deliberate throughout: it also rejects NaN, which `x <= 0.0` would let through.
#![allow(clippy::neg_cmp_op_on_partial_ord, clippy::nonminimal_bool)]

use nalgebra::{SMatrix, SVector};

/// What BFGS did.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct BfgsReport {
    /// Iterations.
    pub iterations: usize,
    /// Objective evaluations.
    pub evaluations: usize,
    /// Initial and final objective.
    pub f_start: f64,
    /// Final objective.
    pub f_end: f64,
    /// Converged (‖∇‖∞ < gtol, or the relative decrease fell below 1e-10).
    pub converged: bool,
}

/// BFGS settings (scipy's defaults: gtol 1e-5 on ‖∇‖∞, 200·n iterations).
#[derive(Clone, Copy, Debug)]
pub struct BfgsSettings {
    /// Converged when ‖∇‖∞ (optimiser units) falls below this.
    pub gtol: f64,
    /// Iteration cap.
    pub max_iter: usize,
    /// Stalled (and converged) when an accepted step lowers f by at most `ftol_rel`·max(|f|, 1) (1e-10).
    pub ftol_rel: f64,
}

impl Default for BfgsSettings {
    fn default() -> Self {
        BfgsSettings { gtol: 1e-5, max_iter: 200, ftol_rel: 1e-10 }
    }
}

enum Phase {
    /// Needs f(x0).
    Start,
    /// Armijo backtracking along `p`: trying x + step·p (try `tries` of 40).
    Search {
        p: SVector<f64, 6>,
        step: f64,
        slope: f64,
        tries: usize,
    },
    Done,
}

/// One BFGS minimisation as a state machine that asks for one evaluation at a time ([`BfgsState::request`]) and
/// takes its result ([`BfgsState::feed`]), so many independent minimisations can share one batched GPU evaluation
/// per step. Inverse-Hessian update, Armijo backtracking; `scale` maps optimiser units to θ (θ = scale ⊙ x) to
/// balance rad and mm.
pub struct BfgsState {
    x: SVector<f64, 6>,
    fx: f64,
    g: SVector<f64, 6>,
    h: SMatrix<f64, 6, 6>,
    scale: SVector<f64, 6>,
    settings: BfgsSettings,
    phase: Phase,
    report: BfgsReport,
}

impl BfgsState {
    /// Starts at θ0 = `theta0`.
    pub fn new(theta0: SVector<f64, 6>, scale: SVector<f64, 6>, settings: BfgsSettings) -> Self {
        BfgsState {
            x: theta0.component_div(&scale),
            fx: f64::NAN,
            g: SVector::zeros(),
            h: SMatrix::identity(),
            scale,
            settings,
            phase: Phase::Start,
            report: BfgsReport { iterations: 0, evaluations: 0, f_start: f64::NAN, f_end: f64::NAN, converged: false },
        }
    }

    /// The θ to evaluate next, or None when finished.
    pub fn request(&self) -> Option<SVector<f64, 6>> {
        match &self.phase {
            Phase::Start => Some(self.x.component_mul(&self.scale)),
            Phase::Search { p, step, .. } => Some((self.x + p * *step).component_mul(&self.scale)),
            Phase::Done => None,
        }
    }

    /// Takes f and ∂f/∂θ at the requested θ.
    pub fn feed(&mut self, f: f64, grad_theta: SVector<f64, 6>) {
        let g_new = grad_theta.component_mul(&self.scale);
        self.report.evaluations += 1;
        match std::mem::replace(&mut self.phase, Phase::Done) {
            Phase::Done => {}
            Phase::Start => {
                (self.fx, self.g) = (f, g_new);
                self.report.f_start = f;
                self.report.f_end = f;
                if !f.is_finite() {
                    return;
                }
                self.start_iteration();
            }
            Phase::Search { p, step, slope, tries } => {
                if !(f.is_finite() && f <= self.fx + 1e-4 * step * slope) {
                    if tries + 1 < 40 {
                        self.phase = Phase::Search { p, step: step * 0.5, slope, tries: tries + 1 };
                    }
                    return;
                }
                let xn = self.x + p * step;
                // Relative decrease below ftol_rel: the piecewise-bilinear objective has stalled (scipy's gtol is
                // rarely met on it; SurfEmb's runs end on maxiter or a failed line search).
                let stalled = self.fx - f <= self.settings.ftol_rel * self.fx.abs().max(1.0);
                let s = xn - self.x;
                let y = g_new - self.g;
                let sy = s.dot(&y);
                if sy > 1e-12 {
                    let rho = 1.0 / sy;
                    let i = SMatrix::<f64, 6, 6>::identity();
                    self.h = (i - s * y.transpose() * rho) * self.h * (i - y * s.transpose() * rho)
                        + s * s.transpose() * rho;
                }
                (self.x, self.fx, self.g) = (xn, f, g_new);
                self.report.f_end = f;
                self.report.iterations += 1;
                if stalled {
                    self.report.converged = true;
                    return;
                }
                self.start_iteration();
            }
        }
    }

    fn start_iteration(&mut self) {
        if self.report.iterations >= self.settings.max_iter {
            return;
        }
        if self.g.amax() < self.settings.gtol {
            self.report.converged = true;
            return;
        }
        let mut p = -(self.h * self.g);
        if p.dot(&self.g) >= 0.0 {
            self.h = SMatrix::identity();
            p = -self.g;
        }
        self.phase = Phase::Search { slope: p.dot(&self.g), p, step: 1.0, tries: 0 };
    }

    /// True when finished.
    pub fn done(&self) -> bool {
        matches!(self.phase, Phase::Done)
    }

    /// The best θ so far and the report.
    pub fn result(&self) -> (SVector<f64, 6>, BfgsReport) {
        (self.x.component_mul(&self.scale), self.report)
    }
}

/// Minimises `f` from θ0 with BFGS (see [`BfgsState`]).
pub fn bfgs(
    f: impl Fn(&SVector<f64, 6>) -> (f64, SVector<f64, 6>),
    theta0: SVector<f64, 6>,
    scale: SVector<f64, 6>,
    settings: BfgsSettings,
) -> (SVector<f64, 6>, BfgsReport) {
    let mut st = BfgsState::new(theta0, scale, settings);
    while let Some(theta) = st.request() {
        let (v, g) = f(&theta);
        st.feed(v, g);
    }
    st.result()
}
