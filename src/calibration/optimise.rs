//! Optimisers over the unbounded parameter space: Levenberg–Marquardt (Gauss–Newton with
//! Marquardt's damping) written as an argmin [`Solver`], whose finite-difference Jacobian
//! asks for all its points at once so that they run in parallel; and argmin's Nelder–Mead.
//! Both see the study only through [`Evaluate`], which memoises every trial in the store.

use crate::store::TrialRole;
use argmin::core::observers::{Observe, ObserverMode};
use argmin::core::{
    CostFunction, Error, Executor, IterState, Problem, Solver, State, TerminationReason,
    TerminationStatus, KV,
};
use argmin::solver::neldermead::NelderMead;
use nalgebra::{DMatrix, DVector};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

/// Why an evaluation could not be done.
#[derive(Debug, Clone, PartialEq)]
pub enum Halt {
    /// The trial budget is spent.
    Budget,
    /// Something outside the optimiser failed (the store).
    Fault(String),
}

impl std::fmt::Display for Halt {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Halt::Budget => write!(f, "trial budget spent"),
            Halt::Fault(e) => write!(f, "{e}"),
        }
    }
}

impl std::error::Error for Halt {}

/// One evaluated point: residuals, or why the simulation failed.
#[derive(Clone, Debug)]
pub struct Evaluated {
    /// Residuals, or the failure.
    pub residuals: Result<Vec<f64>, String>,
}

impl Evaluated {
    /// Sum of squared residuals; infinite for a failed trial (a bad point).
    pub fn cost(&self) -> f64 {
        match &self.residuals {
            Ok(r) => r.iter().map(|x| x * x).sum(),
            Err(_) => f64::INFINITY,
        }
    }
}

/// Runs trials at points of the unbounded space, in parallel where given together.
pub trait Evaluate {
    /// Evaluate `points` (each with a role such as `jacobian:2`) at `iteration`.
    fn evaluate(
        &self,
        points: &[(Vec<f64>, TrialRole)],
        iteration: u64,
    ) -> Result<Vec<Evaluated>, Halt>;
    /// Finite-difference step in `u` of parameter `k` at `u`.
    fn fd_step(&self, k: usize, u: f64) -> f64;
    /// New points the budget still allows.
    fn trials_left(&self) -> usize {
        usize::MAX
    }
}

/// Forward-difference Jacobian at `u` with residuals `r0`: all `p` points in one batch.
pub fn jacobian<E: Evaluate>(
    ev: &E,
    u: &[f64],
    r0: &[f64],
    iteration: u64,
) -> Result<DMatrix<f64>, Halt> {
    jacobian_and_cheapest(ev, u, r0, iteration).map(|(j, _)| j)
}

/// A difference point of a Jacobian, with its residuals and cost.
#[derive(Clone, Debug)]
struct DifferencePoint {
    u: DVector<f64>,
    residuals: DVector<f64>,
    cost: f64,
}

/// [`jacobian`], and the difference point of lowest cost among those that finished.
fn jacobian_and_cheapest<E: Evaluate>(
    ev: &E,
    u: &[f64],
    r0: &[f64],
    iteration: u64,
) -> Result<(DMatrix<f64>, Option<DifferencePoint>), Halt> {
    let p = u.len();
    let steps: Vec<f64> = (0..p).map(|k| ev.fd_step(k, u[k])).collect();
    let points: Vec<(Vec<f64>, TrialRole)> = (0..p)
        .map(|k| {
            let mut v = u.to_vec();
            v[k] += steps[k];
            (v, TrialRole::Jacobian(k + 1))
        })
        .collect();
    let out = ev.evaluate(&points, iteration)?;
    let mut j = DMatrix::zeros(r0.len(), p);
    let mut cheapest: Option<DifferencePoint> = None;
    for (k, e) in out.iter().enumerate() {
        // A failed difference point leaves its column zero: the parameter then looks
        // unidentifiable here, and the damping keeps the step small along it.
        if let Ok(r) = &e.residuals {
            if r.len() == r0.len() {
                for i in 0..r0.len() {
                    j[(i, k)] = (r[i] - r0[i]) / steps[k];
                }
                let cost = e.cost();
                if cheapest.as_ref().is_none_or(|c| cost < c.cost) {
                    cheapest = Some(DifferencePoint {
                        u: DVector::from_vec(points[k].0.clone()),
                        residuals: DVector::from_vec(r.clone()),
                        cost,
                    });
                }
            }
        }
    }
    Ok((j, cheapest))
}

/// The problem argmin sees: an evaluator, and the iteration that the points it is asked for
/// belong to (Nelder–Mead asks through [`CostFunction`], one point at a time).
pub struct TrialProblem<'a, E: Evaluate> {
    /// The evaluator.
    pub ev: &'a E,
    /// The solver's current iteration (an argmin observer keeps it for Nelder–Mead).
    pub iteration: Arc<AtomicU64>,
}

impl<'a, E: Evaluate> TrialProblem<'a, E> {
    /// A problem whose points start at iteration 1.
    pub fn new(ev: &'a E) -> Self {
        Self {
            ev,
            iteration: Arc::new(AtomicU64::new(1)),
        }
    }
}

/// Keeps [`TrialProblem::iteration`] at the iteration argmin runs next, so that every trial
/// is stored with the iteration that asked for it.
struct IterationCounter(Arc<AtomicU64>);

impl<I: State> Observe<I> for IterationCounter {
    fn observe_iter(&mut self, state: &I, _kv: &KV) -> Result<(), Error> {
        self.0.store(state.get_iter() + 1, Ordering::Relaxed);
        Ok(())
    }
}

type LmState = IterState<DVector<f64>, (), DMatrix<f64>, (), DVector<f64>, f64>;

/// Why an optimiser stopped.
#[derive(Clone, Debug, PartialEq)]
pub enum StopReason {
    /// The start point already met the target.
    TargetMetAtStart,
    /// √cost fell to `stop_at` or below (at `root_cost`, where the solver knows it).
    TargetMet {
        /// √cost reached, if known.
        root_cost: Option<f64>,
        /// The study's `stop_at`.
        stop_at: f64,
    },
    /// An accepted step lowered the cost by less than the stagnation fraction.
    Stagnated {
        /// The fraction by which the cost fell.
        gain: f64,
    },
    /// The study's trial budget was spent.
    BudgetExhausted,
    /// No damped step lowered the cost.
    LocalMinimum,
    /// The simplex's costs agree within the tolerance: a minimum, or a plateau.
    SimplexConverged {
        /// The tolerance on the standard deviation of the vertices' costs.
        tolerance: f64,
    },
    /// The solver's iteration limit.
    IterationLimit,
    /// Any other reason argmin gives (its own wording).
    Solver(String),
}

impl StopReason {
    fn from_argmin(reason: Option<&TerminationReason>, stop_at: f64) -> Self {
        match reason {
            Some(TerminationReason::TargetCostReached) => StopReason::TargetMet {
                root_cost: None,
                stop_at,
            },
            Some(TerminationReason::SolverConverged) => StopReason::SimplexConverged {
                tolerance: simplex_tolerance(stop_at),
            },
            Some(TerminationReason::MaxItersReached) => StopReason::IterationLimit,
            Some(t) => StopReason::Solver(t.text().to_string()),
            None => StopReason::Solver("stopped".into()),
        }
    }
}

/// Nelder–Mead stops when the standard deviation of its vertices' costs falls below this.
fn simplex_tolerance(stop_at: f64) -> f64 {
    1e-3 * stop_at * stop_at
}

impl std::fmt::Display for StopReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            StopReason::TargetMetAtStart => f.write_str("target met at the start"),
            StopReason::TargetMet {
                root_cost: Some(c),
                stop_at,
            } => write!(f, "target met (√cost {c:.3} ≤ {stop_at})"),
            StopReason::TargetMet {
                root_cost: None,
                stop_at,
            } => write!(f, "target met (√cost ≤ {stop_at})"),
            StopReason::Stagnated { gain } => {
                write!(f, "stagnated (cost fell by {gain:.2e} of itself)")
            }
            StopReason::BudgetExhausted => f.write_str("trial budget spent"),
            StopReason::LocalMinimum => f.write_str("no step lowers the cost (a local minimum)"),
            StopReason::SimplexConverged { tolerance } => write!(
                f,
                "the simplex's costs agree within {tolerance:.1e} (a minimum, or a plateau the \
                 targets do not resolve)"
            ),
            StopReason::IterationLimit => f.write_str("iteration limit reached"),
            StopReason::Solver(s) => f.write_str(s),
        }
    }
}

/// Levenberg–Marquardt: solve `(JᵀJ + λ (diag JᵀJ + ε)) δ = −Jᵀr`, accept `u + δ` when it
/// lowers the cost (λ ÷ 3, new Jacobian), else λ × 4 and solve again (at most 8 times).
/// When a difference point of the Jacobian costs less than the point itself and than the
/// step, the optimiser moves to it instead (λ × 4).
#[derive(Clone, Debug)]
pub struct LevenbergMarquardt {
    /// Damping λ.
    pub lambda: f64,
    /// Stop when √cost ≤ this.
    pub stop_at: f64,
    /// Stop when an accepted step lowers the cost by less than this fraction.
    pub stagnation: f64,
    /// Iterations run before this solver started (its trials are numbered after them).
    pub first_iteration: u64,
    /// Between fresh difference Jacobians, update the Jacobian by Broyden's rank-one formula
    /// after each accepted step instead of taking `p` difference trials there.
    pub broyden: bool,
    residuals: DVector<f64>,
    stop: Option<StopReason>,
    /// The cheapest difference point of the current Jacobian.
    cheapest: Option<DifferencePoint>,
    /// Whether the current Jacobian is a difference Jacobian taken at the current point
    /// (else a Broyden update of one).
    fresh: bool,
}

impl LevenbergMarquardt {
    /// A solver with initial damping 1e-3.
    pub fn new(stop_at: f64, stagnation: f64) -> Self {
        Self {
            lambda: 1e-3,
            stop_at,
            stagnation,
            first_iteration: 0,
            broyden: false,
            residuals: DVector::zeros(0),
            stop: None,
            cheapest: None,
            fresh: true,
        }
    }

    /// Stop with `reason` at the current point `u` (residuals `r`), whose Jacobian `j` the
    /// report's intervals take: a Broyden update is replaced by a difference Jacobian taken
    /// there, or by none where the budget cannot pay for it.
    fn stop_at_point<E: Evaluate>(
        &mut self,
        ev: &E,
        state: LmState,
        j: DMatrix<f64>,
        reason: StopReason,
        iteration: u64,
    ) -> Result<(LmState, Option<KV>), Error> {
        self.stop = Some(reason);
        if self.fresh {
            return Ok((state.jacobian(j), None));
        }
        let u = state.get_param().expect("param").clone();
        match jacobian_and_cheapest(ev, u.as_slice(), self.residuals.as_slice(), iteration) {
            Ok((j, _)) => {
                self.fresh = true;
                Ok((state.jacobian(j), None))
            }
            Err(Halt::Budget) => {
                self.stop = Some(StopReason::BudgetExhausted);
                Ok((state, None))
            }
            Err(h) => Err(to_argmin(h)),
        }
    }

    /// Move to `to` (cheaper than `cost`, the current point's) and take the Jacobian there,
    /// which the next step and, at the end, the report's intervals need.
    /// `update`: the Broyden update of the Jacobian for this move, which replaces the
    /// difference Jacobian unless the optimiser stops here.
    fn accept<E: Evaluate>(
        &mut self,
        ev: &E,
        state: LmState,
        to: DifferencePoint,
        cost: f64,
        iteration: u64,
        update: Option<DMatrix<f64>>,
    ) -> Result<(LmState, Option<KV>), Error> {
        let DifferencePoint {
            u,
            residuals,
            cost: new_cost,
        } = to;
        self.residuals = residuals.clone();
        let gain = (cost - new_cost) / cost;
        let mut state = state
            .param(u.clone())
            .cost(new_cost)
            .residuals(residuals.clone());
        if new_cost.sqrt() <= self.stop_at {
            self.stop = Some(StopReason::TargetMet {
                root_cost: Some(new_cost.sqrt()),
                stop_at: self.stop_at,
            });
        } else if gain < self.stagnation {
            self.stop = Some(StopReason::Stagnated { gain });
        }
        if let (Some(j), None) = (update, &self.stop) {
            self.cheapest = None;
            self.fresh = false;
            return Ok((state.jacobian(j), None));
        }
        match jacobian_and_cheapest(ev, u.as_slice(), residuals.as_slice(), iteration) {
            Ok((j, cheapest)) => {
                self.cheapest = cheapest;
                self.fresh = true;
                state = state.jacobian(j);
            }
            // The previous point's Jacobian is not this one's: leave none.
            Err(Halt::Budget) => {
                self.stop.get_or_insert(StopReason::BudgetExhausted);
            }
            Err(h) => return Err(to_argmin(h)),
        }
        Ok((state, None))
    }
}

fn to_argmin(h: Halt) -> Error {
    Error::new(h)
}

impl<E: Evaluate> Solver<TrialProblem<'_, E>, LmState> for LevenbergMarquardt {
    fn name(&self) -> &str {
        "Levenberg-Marquardt"
    }

    fn init(
        &mut self,
        problem: &mut Problem<TrialProblem<'_, E>>,
        state: LmState,
    ) -> Result<(LmState, Option<KV>), Error> {
        let ev = problem.problem.as_ref().expect("problem").ev;
        let u = state.get_param().expect("start").clone();
        let at = self.first_iteration;
        let start = ev
            .evaluate(&[(u.as_slice().to_vec(), TrialRole::Start)], at)
            .map_err(to_argmin)?;
        let r = match &start[0].residuals {
            Ok(r) => DVector::from_vec(r.clone()),
            Err(e) => {
                return Err(Error::msg(format!(
                    "the start point failed ({e}); give other start values or bounds"
                )))
            }
        };
        let cost = r.norm_squared();
        self.residuals = r.clone();
        let mut state = state.cost(cost).residuals(r.clone());
        if cost.sqrt() > self.stop_at {
            match jacobian_and_cheapest(ev, u.as_slice(), r.as_slice(), at) {
                Ok((j, cheapest)) => {
                    self.cheapest = cheapest;
                    state = state.jacobian(j);
                }
                Err(Halt::Budget) => self.stop = Some(StopReason::BudgetExhausted),
                Err(h) => return Err(to_argmin(h)),
            }
        } else {
            self.stop = Some(StopReason::TargetMetAtStart);
        }
        Ok((state, None))
    }

    fn next_iter(
        &mut self,
        problem: &mut Problem<TrialProblem<'_, E>>,
        mut state: LmState,
    ) -> Result<(LmState, Option<KV>), Error> {
        let ev = problem.problem.as_ref().expect("problem").ev;
        let iteration = self.first_iteration + state.get_iter() + 1;
        let u = state.get_param().expect("param").clone();
        let mut j = state.take_jacobian().expect("jacobian");
        let r = self.residuals.clone();
        let cost = state.get_cost();
        // A difference point of the last Jacobian that cost less than the point itself: on a
        // cost that the fracture makes rough, the linear model's step can miss what a
        // difference trial has already found.
        let mut cheaper = self.cheapest.take().filter(|d| d.cost < cost);
        let mut jtj = j.transpose() * &j;
        let mut g = j.transpose() * &r;
        let mut scale = jtj.diagonal().max().max(1e-300);
        let mut rejected = 0;
        loop {
            // A step is taken only while the budget also holds the Jacobian at the point it
            // may reach: the last accepted point keeps its own Jacobian for the report's
            // intervals, never the previous point's.
            if ev.trials_left() < 1 + u.len() {
                return self.stop_at_point(ev, state, j, StopReason::BudgetExhausted, iteration);
            }
            let mut a = jtj.clone();
            for k in 0..a.nrows() {
                a[(k, k)] += self.lambda * (jtj[(k, k)] + 1e-9 * scale);
            }
            let Some(delta) = a.cholesky().map(|c| c.solve(&(-&g))) else {
                self.lambda *= 4.0;
                continue;
            };
            let trial = &u + &delta;
            let out = match ev.evaluate(&[(trial.as_slice().to_vec(), TrialRole::Step)], iteration)
            {
                Ok(out) => out,
                Err(Halt::Budget) => {
                    return self.stop_at_point(
                        ev,
                        state,
                        j,
                        StopReason::BudgetExhausted,
                        iteration,
                    );
                }
                Err(h) => return Err(to_argmin(h)),
            };
            let new_cost = out[0].cost();
            let beaten = cheaper.as_ref().is_some_and(|d| d.cost < new_cost);
            if new_cost < cost && !beaten {
                let r_new = DVector::from_vec(out[0].residuals.clone().expect("finite cost"));
                self.lambda = (self.lambda / 3.0).max(1e-9);
                // Broyden's update: the Jacobian that maps this step onto the residuals'
                // change and leaves every direction normal to it as it was.
                let update = self.broyden.then(|| {
                    let dr = &r_new - &r;
                    &j + (dr - &j * &delta) * delta.transpose() / delta.norm_squared()
                });
                let moved = DifferencePoint {
                    u: trial,
                    residuals: r_new,
                    cost: new_cost,
                };
                return self.accept(ev, state, moved, cost, iteration, update);
            }
            if !self.fresh {
                // A step on an updated Jacobian failed: take a difference Jacobian here and
                // step again from it, at the same damping.
                if ev.trials_left() < 1 + 2 * u.len() {
                    return self.stop_at_point(
                        ev,
                        state,
                        j,
                        StopReason::BudgetExhausted,
                        iteration,
                    );
                }
                let (fresh, cheapest) =
                    jacobian_and_cheapest(ev, u.as_slice(), r.as_slice(), iteration)
                        .map_err(to_argmin)?;
                self.fresh = true;
                j = fresh;
                cheaper = cheapest.filter(|d| d.cost < cost);
                jtj = j.transpose() * &j;
                g = j.transpose() * &r;
                scale = jtj.diagonal().max().max(1e-300);
                continue;
            }
            self.lambda *= 4.0;
            // The step did worse than a difference point: move there instead (the damping
            // grows, since the linear model did not hold this far).
            if let Some(to) = cheaper {
                if ev.trials_left() < u.len() {
                    self.stop = Some(StopReason::BudgetExhausted);
                    return Ok((state.jacobian(j), None));
                }
                return self.accept(ev, state, to, cost, iteration, None);
            }
            rejected += 1;
            // Each rejected step is a whole trial: after a few, the damped steps are too
            // short to matter.
            if rejected >= 8 || self.lambda > 1e10 {
                self.stop = Some(StopReason::LocalMinimum);
                return Ok((state.jacobian(j), None));
            }
        }
    }

    fn terminate(&mut self, _state: &LmState) -> TerminationStatus {
        match &self.stop {
            Some(s) => TerminationStatus::Terminated(TerminationReason::SolverExit(s.to_string())),
            None => TerminationStatus::NotTerminated,
        }
    }
}

impl<E: Evaluate> CostFunction for TrialProblem<'_, E> {
    type Param = DVector<f64>;
    type Output = f64;

    fn cost(&self, u: &Self::Param) -> Result<f64, Error> {
        let out = self
            .ev
            .evaluate(
                &[(u.as_slice().to_vec(), TrialRole::Simplex)],
                self.iteration.load(Ordering::Relaxed),
            )
            .map_err(to_argmin)?;
        // A failed trial is a bad point, not an error; a large finite cost keeps the
        // simplex arithmetic finite.
        Ok(out[0].cost().min(1e300))
    }
}

/// How an optimisation ended.
#[derive(Clone, Debug)]
pub struct Outcome {
    /// Best point found (unbounded space).
    pub best: Vec<f64>,
    /// Its cost.
    pub cost: f64,
    /// Jacobian at the best point, when known.
    pub jacobian: Option<DMatrix<f64>>,
    /// Why it stopped.
    pub reason: StopReason,
}

/// Run Levenberg–Marquardt from `u0`; `broyden`: with Broyden updates of the Jacobian
/// between difference Jacobians (see [`LevenbergMarquardt::broyden`]).
pub fn levenberg_marquardt<E: Evaluate>(
    ev: &E,
    u0: Vec<f64>,
    stop_at: f64,
    stagnation: f64,
    max_iters: u64,
    broyden: bool,
) -> Result<Outcome, String> {
    levenberg_marquardt_after(ev, u0, stop_at, stagnation, max_iters, 0, broyden).map(|(o, _)| o)
}

/// Levenberg–Marquardt from `u0`, its trials numbered from iteration `first_iteration`;
/// also returns the last iteration it ran.
fn levenberg_marquardt_after<E: Evaluate>(
    ev: &E,
    u0: Vec<f64>,
    stop_at: f64,
    stagnation: f64,
    max_iters: u64,
    first_iteration: u64,
    broyden: bool,
) -> Result<(Outcome, u64), String> {
    let solver = LevenbergMarquardt {
        first_iteration,
        broyden,
        ..LevenbergMarquardt::new(stop_at, stagnation)
    };
    let res = Executor::new(TrialProblem::new(ev), solver)
        .configure(|s| s.param(DVector::from_vec(u0)).max_iters(max_iters))
        .timer(false)
        .run();
    match res {
        Ok(mut r) => {
            let reason = r.solver.stop.clone().unwrap_or_else(|| {
                StopReason::from_argmin(r.state.get_termination_reason(), stop_at)
            });
            let best = r.state.get_param().expect("param").as_slice().to_vec();
            let jac = r.state.take_jacobian();
            let last = first_iteration + r.state.get_iter();
            Ok((
                Outcome {
                    best,
                    cost: r.state.get_cost(),
                    jacobian: jac,
                    reason,
                },
                last,
            ))
        }
        Err(e) => match e.downcast_ref::<Halt>() {
            Some(Halt::Budget) => Err("trial budget spent before the start point was done".into()),
            _ => Err(e.to_string()),
        },
    }
}

/// Seed of the space-filling design: fixed, so that a resumed study asks for the same
/// points and finds them in the store.
const DESIGN_SEED: u64 = 0x5EED_DE51_6E00_0001;

/// A Latin hypercube of `n` points in `p` dimensions, in the unit cube's interior: each
/// coordinate takes each of the `n` strata once, at a jittered place inside the middle 80 %
/// of its stratum (so that no point sits on a bound, where the unbounded map is flat). Of
/// `CANDIDATES` random hypercubes, the one whose closest two points are farthest apart.
pub fn latin_hypercube(n: usize, p: usize, seed: u64) -> Vec<Vec<f64>> {
    const CANDIDATES: usize = 32;
    let mut rng = crate::util::Rng::new(seed);
    let mut best: (f64, Vec<Vec<f64>>) = (f64::NEG_INFINITY, Vec::new());
    for _ in 0..CANDIDATES {
        let mut points = vec![vec![0.0; p]; n];
        for k in 0..p {
            let mut strata: Vec<usize> = (0..n).collect();
            // Fisher–Yates.
            for i in (1..n).rev() {
                let j = (rng.next_u64() % (i as u64 + 1)) as usize;
                strata.swap(i, j);
            }
            for (point, stratum) in points.iter_mut().zip(strata) {
                point[k] = (stratum as f64 + 0.1 + 0.8 * rng.uniform()) / n as f64;
            }
        }
        let closest = (0..n)
            .flat_map(|i| (i + 1..n).map(move |j| (i, j)))
            .map(|(i, j)| {
                points[i]
                    .iter()
                    .zip(&points[j])
                    .map(|(a, b)| (a - b) * (a - b))
                    .sum::<f64>()
            })
            .fold(f64::INFINITY, f64::min);
        if closest > best.0 {
            best = (closest, points);
        }
    }
    best.1
}

/// The space-filling first stage, then Levenberg–Marquardt from its best points: the start
/// point and `design` Latin-hypercube points over the bounds (`u = logit(s)`) run as one
/// batch; a failed point is an infinitely bad one. LM starts from the best; when it stops
/// short of `stop_at` (a local minimum, stagnation) and trials are left, it starts again
/// from the next best point not yet started from, up to `starts` runs in all. The best of
/// all runs is returned. `broyden`: LM with Broyden updates of its Jacobian.
#[allow(clippy::too_many_arguments)]
pub fn design_then_lm<E: Evaluate>(
    ev: &E,
    u0: Vec<f64>,
    design: usize,
    starts: usize,
    stop_at: f64,
    stagnation: f64,
    max_iters: u64,
    broyden: bool,
) -> Result<Outcome, String> {
    let p = u0.len();
    let mut points = vec![(u0, TrialRole::Start)];
    for (k, s) in latin_hypercube(design, p, DESIGN_SEED)
        .into_iter()
        .enumerate()
    {
        let u = s.iter().map(|s| (s / (1.0 - s)).ln()).collect();
        points.push((u, TrialRole::Design(k + 1)));
    }
    let out = match ev.evaluate(&points, 0) {
        Ok(out) => out,
        Err(Halt::Budget) => return Err("the trial budget is smaller than the design".into()),
        Err(h) => return Err(h.to_string()),
    };
    let mut ranked: Vec<(f64, Vec<f64>)> = out
        .iter()
        .zip(points)
        .filter(|(e, _)| e.cost().is_finite())
        .map(|(e, (u, _))| (e.cost(), u))
        .collect();
    if ranked.is_empty() {
        return Err(format!(
            "every one of the {} first-stage points failed; narrow the bounds",
            out.len()
        ));
    }
    ranked.sort_by(|a, b| a.0.total_cmp(&b.0));
    if ranked[0].0.sqrt() <= stop_at {
        return Ok(Outcome {
            best: ranked[0].1.clone(),
            cost: ranked[0].0,
            jacobian: None,
            reason: StopReason::TargetMetAtStart,
        });
    }
    let mut best: Option<Outcome> = None;
    let mut iteration = 0;
    for (_, start) in ranked.into_iter().take(starts.max(1)) {
        let (run, last) = levenberg_marquardt_after(
            ev, start, stop_at, stagnation, max_iters, iteration, broyden,
        )?;
        iteration = last + 1;
        let done = matches!(
            run.reason,
            StopReason::TargetMet { .. } | StopReason::BudgetExhausted
        );
        // The best run's result stands (a budget spent in a later run is said by the
        // caller, which counts the trials).
        if best.as_ref().is_none_or(|b| run.cost < b.cost) {
            best = Some(run);
        }
        if done || iteration >= max_iters {
            break;
        }
    }
    Ok(best.expect("at least one run"))
}

/// Run Nelder–Mead from the simplex `u0`, `u0 + h_k e_k` (its vertices run in parallel
/// first). Returns the best vertex; the caller knows the cost from the store.
pub fn nelder_mead<E: Evaluate>(
    ev: &E,
    u0: Vec<f64>,
    size: f64,
    stop_at: f64,
    max_iters: u64,
) -> Result<(Vec<f64>, StopReason), String> {
    let p = u0.len();
    let mut vertices = vec![(u0.clone(), TrialRole::SimplexVertex(0))];
    for k in 0..p {
        let mut v = u0.clone();
        v[k] += ev.fd_step(k, u0[k]) * size;
        vertices.push((v, TrialRole::SimplexVertex(k + 1)));
    }
    ev.evaluate(&vertices, 0).map_err(|e| e.to_string())?;
    let simplex: Vec<DVector<f64>> = vertices
        .into_iter()
        .map(|(v, _)| DVector::from_vec(v))
        .collect();
    let solver = NelderMead::new(simplex)
        .with_sd_tolerance(simplex_tolerance(stop_at))
        .map_err(|e| e.to_string())?;
    let problem = TrialProblem::new(ev);
    let counter = IterationCounter(Arc::clone(&problem.iteration));
    let res = Executor::new(problem, solver)
        .configure(|s| s.max_iters(max_iters).target_cost(stop_at * stop_at))
        .add_observer(counter, ObserverMode::Always)
        .timer(false)
        .run();
    match res {
        Ok(r) => {
            let reason = StopReason::from_argmin(r.state.get_termination_reason(), stop_at);
            let best = r
                .state
                .get_best_param()
                .or(r.state.get_param())
                .expect("param")
                .as_slice()
                .to_vec();
            Ok((best, reason))
        }
        Err(e) => match e.downcast_ref::<Halt>() {
            Some(Halt::Budget) => Ok((Vec::new(), StopReason::BudgetExhausted)),
            _ => Err(e.to_string()),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Mutex;

    /// Residuals `u − (1, 2)`, a budget of distinct points, and a record of what was asked.
    struct Quadratic {
        budget: usize,
        asked: Mutex<Vec<(Vec<f64>, TrialRole, u64)>>,
    }

    impl Evaluate for Quadratic {
        fn evaluate(
            &self,
            points: &[(Vec<f64>, TrialRole)],
            iteration: u64,
        ) -> Result<Vec<Evaluated>, Halt> {
            let mut asked = self.asked.lock().unwrap();
            let mut out = Vec::new();
            for (u, role) in points {
                if !asked.iter().any(|(v, _, _)| v == u) {
                    if asked.len() == self.budget {
                        return Err(Halt::Budget);
                    }
                    asked.push((u.clone(), *role, iteration));
                }
                out.push(Evaluated {
                    residuals: Ok(vec![u[0] - 1.0, u[1] - 2.0]),
                });
            }
            Ok(out)
        }

        fn fd_step(&self, _k: usize, _u: f64) -> f64 {
            0.1
        }

        fn trials_left(&self) -> usize {
            self.budget - self.asked.lock().unwrap().len()
        }
    }

    /// Levenberg–Marquardt stops before a step whose Jacobian the budget could not pay for:
    /// the Jacobian it returns is always the final point's. Start and Jacobian take 3
    /// trials; a step and its Jacobian 3 more.
    #[test]
    fn levenberg_marquardt_returns_the_jacobian_of_its_final_point_or_none() {
        for budget in [4, 5, 6, 7] {
            let ev = Quadratic {
                budget,
                asked: Mutex::new(Vec::new()),
            };
            let out = levenberg_marquardt(&ev, vec![0.0, 0.0], 1e-12, 0.0, 100, false).unwrap();
            let asked = ev.asked.lock().unwrap();
            assert!(asked.len() <= budget);
            if out.jacobian.is_some() {
                // Both difference points of the final point were asked.
                for k in 0..2 {
                    let mut v = out.best.clone();
                    v[k] += 0.1;
                    assert!(
                        asked.iter().any(|(a, _, _)| *a == v),
                        "budget {budget}: the Jacobian is not the final point's {:?}",
                        out.best
                    );
                }
            }
            assert!(out.jacobian.is_some(), "budget {budget}");
            if budget < 6 {
                assert_eq!(out.best, vec![0.0, 0.0], "budget {budget}: no step taken");
            } else {
                assert_ne!(out.best, vec![0.0, 0.0], "budget {budget}: a step taken");
            }
        }
    }

    /// A difference point cheaper than its base and than the step is moved to: from
    /// (0.9, 2) the first difference point, (1.0, 2), is the minimum itself, and the damped
    /// step stops just short of it.
    #[test]
    fn levenberg_marquardt_moves_to_a_difference_point_that_cost_less() {
        let ev = Quadratic {
            budget: 100,
            asked: Mutex::new(Vec::new()),
        };
        let out = levenberg_marquardt(&ev, vec![0.9, 2.0], 1e-12, 0.0, 100, false).unwrap();
        let asked = ev.asked.lock().unwrap();
        let difference_point = vec![0.9 + 0.1, 2.0];
        assert_eq!(out.best, difference_point);
        assert!(
            matches!(out.reason, StopReason::TargetMet { .. }),
            "{}",
            out.reason
        );
        let steps: Vec<_> = asked.iter().filter(|a| a.1 == TrialRole::Step).collect();
        assert_eq!(steps.len(), 1, "{asked:?}");
        assert!(
            steps[0].0[0] < 1.0,
            "the damped step falls short: {:?}",
            steps[0].0
        );
        // The Jacobian returned is the new point's: its difference points were asked.
        assert!(out.jacobian.is_some());
        assert!(asked.iter().any(|a| a.0 == vec![1.1, 2.0]));
    }

    /// Rosenbrock's residuals `(10 (u₁ − u₀²), 1 − u₀)`, every point asked recorded.
    struct Rosenbrock {
        asked: Mutex<Vec<(Vec<f64>, TrialRole)>>,
    }

    impl Evaluate for Rosenbrock {
        fn evaluate(
            &self,
            points: &[(Vec<f64>, TrialRole)],
            _iteration: u64,
        ) -> Result<Vec<Evaluated>, Halt> {
            let mut asked = self.asked.lock().unwrap();
            Ok(points
                .iter()
                .map(|(u, role)| {
                    if !asked.iter().any(|(v, _)| v == u) {
                        asked.push((u.clone(), *role));
                    }
                    Evaluated {
                        residuals: Ok(vec![10.0 * (u[1] - u[0] * u[0]), 1.0 - u[0]]),
                    }
                })
                .collect())
        }

        fn fd_step(&self, _k: usize, _u: f64) -> f64 {
            1e-6
        }
    }

    /// Broyden updates reach Rosenbrock's minimum from the classic start (−1.2, 1) in fewer
    /// trials than a difference Jacobian at every point, and the Jacobian they return is
    /// still a difference Jacobian taken at the final point (both its difference points
    /// were asked), within the difference error of the analytic one there.
    #[test]
    fn broyden_updates_need_fewer_trials_and_end_on_a_difference_jacobian() {
        let run = |broyden: bool| {
            let ev = Rosenbrock {
                asked: Mutex::new(Vec::new()),
            };
            let u0 = vec![-1.2, 1.0];
            let out = levenberg_marquardt(&ev, u0, 1e-8, 0.0, 500, broyden).unwrap();
            let asked = ev.asked.into_inner().unwrap();
            (out, asked)
        };
        let (difference, asked_difference) = run(false);
        let (broyden, asked_broyden) = run(true);
        for out in [&difference, &broyden] {
            assert!(
                matches!(out.reason, StopReason::TargetMet { .. }),
                "{}",
                out.reason
            );
            assert!((out.best[0] - 1.0).abs() < 1e-6 && (out.best[1] - 1.0).abs() < 1e-6);
        }
        assert!(
            asked_broyden.len() < asked_difference.len(),
            "Broyden asked {} trials, the difference Jacobians {}",
            asked_broyden.len(),
            asked_difference.len()
        );
        eprintln!(
            "Rosenbrock: {} trials with Broyden updates, {} with difference Jacobians",
            asked_broyden.len(),
            asked_difference.len()
        );
        let j = broyden.jacobian.expect("a Jacobian at the end");
        for k in 0..2 {
            let mut v = broyden.best.clone();
            v[k] += 1e-6;
            assert!(asked_broyden.iter().any(|(a, _)| *a == v), "column {k}");
        }
        let x = broyden.best[0];
        let analytic = DMatrix::from_row_slice(2, 2, &[-20.0 * x, 10.0, -1.0, 0.0]);
        assert!((j - analytic).abs().max() < 1e-4);
    }

    #[test]
    fn nelder_mead_numbers_its_iterations_and_says_when_the_budget_ran_out() {
        let ev = Quadratic {
            budget: 200,
            asked: Mutex::new(Vec::new()),
        };
        let (best, reason) = nelder_mead(&ev, vec![0.0, 0.0], 3.0, 1e-2, 1000).unwrap();
        assert!(
            (best[0] - 1.0).abs() < 0.02 && (best[1] - 2.0).abs() < 0.02,
            "{best:?}"
        );
        assert!(matches!(reason, StopReason::TargetMet { .. }), "{reason}");
        let asked = ev.asked.lock().unwrap();
        assert_eq!(asked[0].1, TrialRole::SimplexVertex(0));
        assert!(
            asked[..3].iter().all(|a| a.2 == 0),
            "the first simplex is iteration 0"
        );
        let last = asked.last().unwrap();
        assert_eq!(last.1, TrialRole::Simplex);
        assert!(last.2 > 5, "later points carry their iteration: {}", last.2);
        assert!(
            asked.windows(2).all(|w| w[0].2 <= w[1].2),
            "iterations never go back"
        );
        // With a budget too small for the target, the budget is what stops it.
        let short = Quadratic {
            budget: 12,
            asked: Mutex::new(Vec::new()),
        };
        let (_, reason) = nelder_mead(&short, vec![0.0, 0.0], 3.0, 1e-6, 1000).unwrap();
        assert_eq!(reason, StopReason::BudgetExhausted, "{reason}");
        assert_eq!(reason.to_string(), "trial budget spent");
    }

    /// Residuals of a bumpy valley over `x, y ∈ (−5, 5)` (`x = 10 sigmoid(u₀) − 5`): the
    /// global minimum, cost 0, at (3, 1); local minima near every integer `x` with cost about
    /// `(x − 3)²`; and every point with `x < −4.5` fails.
    struct Bumpy {
        budget: usize,
        asked: Mutex<Vec<(Vec<f64>, TrialRole, u64)>>,
    }

    fn to_box(u: &[f64]) -> (f64, f64) {
        let s = |u: f64| 1.0 / (1.0 + (-u).exp());
        (10.0 * s(u[0]) - 5.0, 10.0 * s(u[1]) - 5.0)
    }

    impl Evaluate for Bumpy {
        fn evaluate(
            &self,
            points: &[(Vec<f64>, TrialRole)],
            iteration: u64,
        ) -> Result<Vec<Evaluated>, Halt> {
            let mut asked = self.asked.lock().unwrap();
            let fresh = points
                .iter()
                .filter(|(u, _)| !asked.iter().any(|(v, _, _)| v == u))
                .count();
            if asked.len() + fresh > self.budget {
                return Err(Halt::Budget);
            }
            let mut out = Vec::new();
            for (u, role) in points {
                if !asked.iter().any(|(v, _, _)| v == u) {
                    asked.push((u.clone(), *role, iteration));
                }
                let (x, y) = to_box(u);
                out.push(Evaluated {
                    residuals: if x < -4.5 {
                        Err("diverged".into())
                    } else {
                        Ok(vec![
                            x - 3.0,
                            3.0 * (std::f64::consts::PI * (x - 3.0)).sin(),
                            y - 1.0,
                        ])
                    },
                });
            }
            Ok(out)
        }

        fn fd_step(&self, _k: usize, u: f64) -> f64 {
            if u > 0.0 {
                -0.03
            } else {
                0.03
            }
        }
    }

    #[test]
    fn the_design_stage_finds_the_valley_that_levenberg_marquardt_alone_misses() {
        // Start at x = −4 (s = 0.1), y = 0 (s = 0.5), in the basin of the local minimum
        // near x = −4, whose cost is about 48.
        let u0 = vec![(0.1f64 / 0.9).ln(), 0.0];
        let bumpy = |budget| Bumpy {
            budget,
            asked: Mutex::new(Vec::new()),
        };
        let alone = bumpy(60);
        let lm = levenberg_marquardt(&alone, u0.clone(), 1e-2, 1e-6, 60, false).unwrap();
        assert!(lm.cost > 30.0, "LM alone left the basin: cost {}", lm.cost);
        println!("LM alone: cost {}", lm.cost);

        let ev = bumpy(60);
        let out = design_then_lm(&ev, u0.clone(), 8, 1, 1e-2, 1e-6, 60, false).unwrap();
        let (x, y) = to_box(&out.best);
        assert!(
            (x - 3.0).abs() < 2e-3 && (y - 1.0).abs() < 2e-3,
            "({x}, {y}), {}",
            out.reason
        );
        assert!(
            matches!(out.reason, StopReason::TargetMet { .. }),
            "{}",
            out.reason
        );
        let asked = ev.asked.lock().unwrap();
        // The start and the 8 design points come first, as iteration 0; some of them fail
        // (x < −4.5) and the search goes on.
        assert_eq!(asked[0].1, TrialRole::Start);
        assert!((1..=8).all(|k| asked[k].1 == TrialRole::Design(k) && asked[k].2 == 0));
        assert!(asked.len() <= 60);
        assert!(
            asked.windows(2).all(|w| w[0].2 <= w[1].2),
            "iterations never go back"
        );
        // Every design point lies inside the bounds, one per stratum of each coordinate.
        let design = latin_hypercube(8, 2, DESIGN_SEED);
        let failed = design.iter().filter(|s| 10.0 * s[0] - 5.0 < -4.5).count();
        assert_eq!(failed, 1, "{design:?}");
        for k in 0..2 {
            let mut strata: Vec<usize> = design.iter().map(|p| (p[k] * 8.0) as usize).collect();
            strata.sort();
            assert_eq!(strata, (0..8).collect::<Vec<_>>());
        }
        // A budget smaller than the design says so.
        let small = design_then_lm(&bumpy(5), u0.clone(), 8, 1, 1e-2, 1e-6, 60, false);
        assert!(small.unwrap_err().contains("smaller than the design"));
        // With 2 design points the best lies in the local basin near x = 2: one run ends
        // there; three runs also try the other points in turn and end no worse.
        let one = bumpy(200);
        let single = design_then_lm(&one, u0.clone(), 2, 1, 1e-9, 1e-6, 200, false).unwrap();
        let more = bumpy(200);
        let triple = design_then_lm(&more, u0.clone(), 2, 3, 1e-9, 1e-6, 200, false).unwrap();
        let runs = |ev: &Bumpy| {
            let asked = ev.asked.lock().unwrap();
            asked
                .iter()
                .filter(|a| a.1 == TrialRole::Jacobian(1))
                .count()
        };
        assert!((to_box(&single.best).0 - 2.0).abs() < 0.05, "{single:?}");
        assert!(
            runs(&more) > runs(&one),
            "{} vs {}",
            runs(&more),
            runs(&one)
        );
        assert!(
            triple.cost <= single.cost,
            "{} vs {}",
            triple.cost,
            single.cost
        );
        println!(
            "one start: x = {:.3}, cost {:.3}; three: x = {:.3}, cost {:.3}",
            to_box(&single.best).0,
            single.cost,
            to_box(&triple.best).0,
            triple.cost
        );
        // A budget that ends inside Levenberg–Marquardt ends it with that reason.
        let short = design_then_lm(&bumpy(14), u0.clone(), 8, 1, 1e-2, 1e-6, 60, false).unwrap();
        assert_eq!(
            short.reason,
            StopReason::BudgetExhausted,
            "{}",
            short.reason
        );
    }

    #[test]
    fn a_converged_simplex_says_so_in_words() {
        let r = StopReason::from_argmin(Some(&TerminationReason::SolverConverged), 0.1);
        assert!(
            r.to_string()
                .starts_with("the simplex's costs agree within 1.0e-5"),
            "{r}"
        );
        let r = StopReason::from_argmin(Some(&TerminationReason::MaxItersReached), 0.25);
        assert_eq!(r.to_string(), "iteration limit reached");
    }
}
