//! Powell's dogleg with two schedules.
//!
//! **g2o** (`optimization_algorithm_dogleg.cpp`): Δ₀ = `initial_radius` (1e4), steepest-descent
//! step `h_sd = α·b` with α = ‖b‖²/(bᵀHb), b = −g, one GN solve per iteration (damped with λ
//! from 1e-7 — ÷5 after a success, ×10 after a failure, giving up above 1e3 — only once a solve
//! has failed in this solve), up to `max_trials` tries per iteration, gain ratio
//! ρ = (χ²_old − χ²_new)/L with L = 2bᵀh − hᵀHh (|L| floored at 1e-12), accept on ρ > 0,
//! Δ ← max(Δ, 3‖h‖) when ρ > 0.75 and Δ ← Δ/2 when ρ < 0.25 after every try. The full H is used
//! for α and L (the correct dogleg). g2o's Schur solver uses only H_pp there; with a Schur
//! linear solver, `SolverOptions::g2o_pose_only_dogleg_model` reproduces that for faithfulness.
//!
//! **Ceres** ([`CeresDogleg`]): elliptical trust region ‖D̂δ̃‖ ≤ Δ on the Jacobi-scaled problem
//! with `D̂ = sqrt(clamp(diag(J̃ᵀJ̃), 1e-6, 1e32))`, GN point regularised by μ_gn·D̂² (μ_gn from
//! 1e-8, ×10 on failure up to 1, ÷5 after a success), cached GN and Cauchy points reused on
//! rejection (Δ ← Δ/2, no new solve). With `subspace = true` it is Ceres' subspace dogleg
//! (see [`super::subspace_dogleg`]).

use super::subspace_dogleg::Subspace;
use super::trust_region::{CeresStrategy, StepOutcome};
use super::Engine;
use crate::solver::options::LinearSolverKind;
use crate::solver::report::Termination;

const G2O_INITIAL_LAMBDA: f64 = 1e-7;
const G2O_LAMBDA_FACTOR: f64 = 10.0;
const G2O_MIN_LAMBDA: f64 = 1e-12;
const G2O_MAX_LAMBDA: f64 = 1e3;

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn norm(a: &[f64]) -> f64 {
    dot(a, a).sqrt()
}

/// The point where the segment a → b leaves the ball of radius Δ (‖a‖ ≤ Δ < ‖b‖), in
/// cancellation-safe form: returns β with ‖a + β(b − a)‖ = Δ.
pub(crate) fn dogleg_beta(a: &[f64], b: &[f64], radius: f64) -> f64 {
    let mut c = 0.0;
    let mut diff_squared = 0.0;
    for (ai, bi) in a.iter().zip(b) {
        let d = bi - ai;
        c += ai * d;
        diff_squared += d * d;
    }
    let a_squared = dot(a, a);
    let disc = (c * c + diff_squared * (radius * radius - a_squared))
        .max(0.0)
        .sqrt();
    if diff_squared == 0.0 {
        return 0.0;
    }
    if c <= 0.0 {
        (disc - c) / diff_squared
    } else {
        (radius * radius - a_squared) / (disc + c)
    }
}

/// Runs g2o's dogleg.
pub(crate) fn run_g2o(engine: &mut Engine<'_, '_, '_, '_>) -> Termination {
    let options = engine.options;
    let n = engine.dimension();
    let mut delta = options.initial_radius;
    let mut lambda = G2O_INITIAL_LAMBDA;
    let mut was_positive_definite = true;
    let mut b = vec![0.0; n];
    let mut h_sd = vec![0.0; n];
    let mut h_gn = vec![0.0; n];
    // g2o's Schur quirk, only where g2o has it: a Schur solver with eliminated blocks.
    let pose_only_model = options.g2o_pose_only_dogleg_model
        && matches!(
            options.linear_solver,
            LinearSolverKind::DenseSchur | LinearSolverKind::SparseSchur
        );
    loop {
        if let Some(t) = engine.interrupted() {
            return t;
        }
        if engine.iterations() >= options.max_iterations {
            return Termination::MaxIterations;
        }
        engine.begin_iteration();
        if engine.linearize().is_none() {
            return Termination::Diverged;
        }
        let gradient_max_norm = engine.gradient_max_norm();
        if gradient_max_norm <= options.gradient_tolerance {
            return Termination::GradientTolerance;
        }
        for (bi, g) in b.iter_mut().zip(&engine.lin.gradient) {
            *bi = -g;
        }
        let b_squared = dot(&b, &b);
        let bhb = if pose_only_model {
            engine.lin.hessian.quadratic_form_without_marginalizable(&b)
        } else {
            engine.lin.hessian.quadratic_form(&b, &mut engine.work)
        };
        let alpha = b_squared / bhb;
        for (h, bi) in h_sd.iter_mut().zip(&b) {
            *h = alpha * bi;
        }
        // GN step, damped only once a solve has failed.
        loop {
            let damped = !was_positive_definite;
            if damped {
                engine.damping.iter_mut().for_each(|d| *d = lambda);
            }
            let ok = engine.solve_into(damped, &b, &mut h_gn).is_ok();
            was_positive_definite = was_positive_definite && ok;
            if !was_positive_definite {
                if ok {
                    lambda = G2O_MIN_LAMBDA.max(lambda / (0.5 * G2O_LAMBDA_FACTOR));
                } else {
                    lambda *= G2O_LAMBDA_FACTOR;
                    if lambda > G2O_MAX_LAMBDA {
                        engine.end_iteration(0.0, gradient_max_norm, 0.0, delta, f64::NAN, false);
                        return Termination::LinearSolverFailure;
                    }
                }
            }
            if ok {
                break;
            }
        }
        let initial_cost = engine.cost;
        let current_chi = 2.0 * engine.cost;
        let gn_norm = norm(&h_gn);
        let sd_norm = norm(&h_sd);
        let mut tries = 0usize;
        let mut good_step = false;
        let mut rho = f64::NAN;
        let mut step_norm = 0.0;
        let mut delta_used = delta;
        let mut parameters_converged = false;
        while !good_step && tries < options.max_trials {
            if let Some(t) = engine.interrupted() {
                engine.end_iteration(0.0, gradient_max_norm, step_norm, delta, rho, false);
                return t;
            }
            tries += 1;
            delta_used = delta;
            if gn_norm < delta {
                engine.step.copy_from_slice(&h_gn);
            } else if sd_norm > delta {
                let scale = delta / sd_norm;
                for (s, h) in engine.step.iter_mut().zip(&h_sd) {
                    *s = scale * h;
                }
            } else {
                let beta = dogleg_beta(&h_sd, &h_gn, delta);
                for ((s, a), g) in engine.step.iter_mut().zip(&h_sd).zip(&h_gn) {
                    *s = a + beta * (g - a);
                }
            }
            step_norm = engine.step_norm();
            let hh = if pose_only_model {
                engine
                    .lin
                    .hessian
                    .quadratic_form_without_marginalizable(&engine.step)
            } else {
                engine.step_quadratic_form()
            };
            let mut linear_gain = 2.0 * dot(&b, &engine.step) - hh;
            if linear_gain.abs() < 1e-12 {
                linear_gain = 1e-12;
            }
            let trial = engine.evaluate_trial();
            let new_chi = trial.map_or(f64::INFINITY, |e| 2.0 * e.cost);
            rho = (current_chi - new_chi) / linear_gain;
            if rho > 0.0 {
                if let Some(e) = trial {
                    parameters_converged = engine.parameter_tolerance_reached();
                    engine.accept_trial(e);
                    good_step = true;
                }
            } else {
                engine.rejected_steps += 1;
            }
            if rho > 0.75 {
                delta = delta.max(3.0 * step_norm);
            } else if rho < 0.25 {
                delta *= 0.5;
            }
        }
        engine.end_iteration(
            initial_cost - engine.cost,
            gradient_max_norm,
            step_norm,
            delta_used,
            rho,
            good_step,
        );
        if !good_step || tries >= options.max_trials {
            return Termination::NoProgress;
        }
        if (initial_cost - engine.cost).abs() <= options.function_tolerance * initial_cost {
            return Termination::FunctionTolerance;
        }
        if parameters_converged {
            return Termination::ParameterTolerance;
        }
    }
}

const MU_MIN: f64 = 1e-8;
const MU_MAX: f64 = 1.0;
const MU_INCREASE: f64 = 10.0;

/// Ceres' dogleg strategy (traditional or subspace). All vectors of the trust-region geometry
/// live in z = w ⊙ δ with `w_j = D̂_j / s_j` (the scaled-and-regularised variables of Ceres,
/// expressed against the unscaled step δ).
#[derive(Debug)]
pub(crate) struct CeresDogleg {
    radius: f64,
    max_radius: f64,
    mu: f64,
    reuse: bool,
    subspace: bool,
    min_diagonal: f64,
    max_diagonal: f64,
    w: Vec<f64>,
    gradient_z: Vec<f64>,
    gauss_newton_z: Vec<f64>,
    alpha: f64,
    /// z of the last step (for the radius update).
    last_step_z_norm: f64,
    work: Vec<f64>,
    rhs: Vec<f64>,
    delta_gn: Vec<f64>,
    subspace_model: Option<Subspace>,
    /// Number of Gauss-Newton solves (for tests: rejections reuse the cached points).
    pub gauss_newton_solves: usize,
}

impl CeresDogleg {
    pub fn new(engine: &Engine<'_, '_, '_, '_>, subspace: bool) -> Self {
        let n = engine.dimension();
        Self {
            radius: engine.options.initial_radius,
            max_radius: engine.options.max_radius,
            mu: MU_MIN,
            reuse: false,
            subspace,
            min_diagonal: engine.options.min_lm_diagonal,
            max_diagonal: engine.options.max_lm_diagonal,
            w: vec![1.0; n],
            gradient_z: vec![0.0; n],
            gauss_newton_z: vec![0.0; n],
            alpha: 0.0,
            last_step_z_norm: 0.0,
            work: vec![0.0; n],
            rhs: vec![0.0; n],
            delta_gn: vec![0.0; n],
            subspace_model: None,
            gauss_newton_solves: 0,
        }
    }

    /// Recomputes the gradient, Cauchy and GN points at the current linearisation.
    fn compute_points(&mut self, engine: &mut Engine<'_, '_, '_, '_>, scaling: &[f64]) -> bool {
        engine.lin.hessian.diagonal(&mut self.work);
        for (j, &s) in scaling.iter().enumerate() {
            let d = (self.work[j] * s * s)
                .clamp(self.min_diagonal, self.max_diagonal)
                .sqrt();
            self.w[j] = d / s;
            self.gradient_z[j] = engine.lin.gradient[j] / self.w[j];
        }
        // Cauchy: α = ‖g_z‖² / (g_zᵀ W⁻¹ H W⁻¹ g_z)
        for j in 0..self.w.len() {
            self.rhs[j] = self.gradient_z[j] / self.w[j];
        }
        let ghg = engine.lin.hessian.quadratic_form(&self.rhs, &mut self.work);
        self.alpha = dot(&self.gradient_z, &self.gradient_z) / ghg;
        // GN: (H + μ W²) δ = −g
        for (r, g) in self.rhs.iter_mut().zip(&engine.lin.gradient) {
            *r = -g;
        }
        loop {
            if self.mu >= MU_MAX {
                return false;
            }
            for (d, w) in engine.damping.iter_mut().zip(&self.w) {
                *d = self.mu * w * w;
            }
            self.gauss_newton_solves += 1;
            if engine
                .solve_into(true, &self.rhs, &mut self.delta_gn)
                .is_ok()
            {
                break;
            }
            self.mu *= MU_INCREASE;
        }
        for j in 0..self.w.len() {
            self.gauss_newton_z[j] = self.w[j] * self.delta_gn[j];
        }
        self.subspace_model = if self.subspace {
            Subspace::build(engine, &self.w, &self.gradient_z, &self.gauss_newton_z)
        } else {
            None
        };
        true
    }

    /// Traditional dogleg step in z into `out`.
    fn traditional_step(&self, out: &mut [f64]) {
        let gn_norm = norm(&self.gauss_newton_z);
        let g_norm = norm(&self.gradient_z);
        if gn_norm <= self.radius {
            out.copy_from_slice(&self.gauss_newton_z);
        } else if self.alpha * g_norm >= self.radius || !self.alpha.is_finite() {
            let scale = -self.radius / g_norm;
            for (o, g) in out.iter_mut().zip(&self.gradient_z) {
                *o = scale * g;
            }
        } else {
            // a = −α g, b = z_GN
            for (o, g) in out.iter_mut().zip(&self.gradient_z) {
                *o = -self.alpha * g;
            }
            let beta = dogleg_beta(out, &self.gauss_newton_z, self.radius);
            for (o, b) in out.iter_mut().zip(&self.gauss_newton_z) {
                *o += beta * (b - *o);
            }
        }
    }
}

impl CeresStrategy for CeresDogleg {
    fn compute_step(
        &mut self,
        engine: &mut Engine<'_, '_, '_, '_>,
        scaling: &[f64],
    ) -> StepOutcome {
        if !self.reuse {
            if !self.compute_points(engine, scaling) {
                return StepOutcome::Failed;
            }
            self.reuse = true;
        }
        let mut z = std::mem::take(&mut self.work);
        let gn_norm = norm(&self.gauss_newton_z);
        let used_subspace = match (&self.subspace_model, self.subspace) {
            (Some(model), true) if gn_norm > self.radius => {
                model.step(self.radius, &self.gradient_z, &mut z)
            }
            _ => false,
        };
        if !used_subspace {
            self.traditional_step(&mut z);
        }
        self.last_step_z_norm = norm(&z);
        for ((s, zi), w) in engine.step.iter_mut().zip(&z).zip(&self.w) {
            *s = zi / w;
        }
        self.work = z;
        StepOutcome::Computed
    }

    fn step_accepted(&mut self, rho: f64, _step_norm: f64) {
        if rho < 0.25 {
            self.radius *= 0.5;
        } else if rho > 0.75 {
            self.radius = self.radius.max(3.0 * self.last_step_z_norm);
        }
        self.radius = self.radius.min(self.max_radius);
        self.mu = MU_MIN.max(2.0 * self.mu / MU_INCREASE);
        self.reuse = false;
    }

    fn step_rejected(&mut self) {
        self.radius *= 0.5;
        self.reuse = true;
    }

    fn step_invalid(&mut self) {
        self.mu *= MU_INCREASE;
        self.reuse = false;
    }

    fn radius(&self) -> f64 {
        self.radius
    }
}
