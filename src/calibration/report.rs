//! The calibration report: calibrated parameters with 95 % confidence intervals from the
//! Jacobian at the best point, their correlations, the Jacobian's singular values and the
//! parameters the targets cannot identify, target against simulated for every quantity, and
//! plots of the cost over the trials and of target against calibrated curves.

use super::objective::Objective;
use super::orchestrator::{Seen, StoredResiduals};
use super::param::Param;
use super::space::Space;
use crate::experiment::properties::{
    peak_index, yield_tangent_ratio, ModulusFit, INITIAL_WINDOW, MODULUS_WINDOW,
    YIELD_TANGENT_WINDOW,
};
use crate::output::{write_panels, Axis, Plot, Series, Unit};
use crate::store::Store;
use nalgebra::DMatrix;
use serde::Serialize;
use std::fmt::Write as _;
use std::path::Path;

/// One calibrated parameter.
#[derive(Clone, Debug, Serialize)]
pub struct ParameterResult {
    /// Key.
    pub name: String,
    /// Calibrated value (SI).
    pub value: f64,
    /// Start value.
    pub start: f64,
    /// Standard deviation (linearised; tolerances taken as one standard deviation).
    pub std: Option<f64>,
    /// 95 % confidence interval, inside the bounds (computed in the optimiser's bounded
    /// space); none unless the parameter is identified.
    pub ci95: Option<[f64; 2]>,
    /// Whether the targets determine it.
    pub identified: bool,
    /// What the report can say of it.
    pub status: ParameterStatus,
}

/// A trial of lower cost than the reported best one.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct LowerCostTrial {
    /// Store id (`demcal show ID`).
    pub trial: i64,
    /// Its sum of squared residuals.
    pub cost: f64,
}

/// What the report can say of a calibrated parameter.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum ParameterStatus {
    /// The targets determine it; it has an interval.
    Identified,
    /// The targets determine it only loosely: its 95 % interval reaches beyond a factor
    /// [`IDENTIFIED_FACTOR`] of its value on one side. The interval is given.
    Weak,
    /// The targets do not determine it (a weak direction of the Jacobian); no interval.
    NotIdentified,
    /// It ended at a bound of the study: the fit wants it beyond, and no interval is given.
    AtBound,
    /// No Jacobian at the best point, so nothing can be said.
    NotAssessed,
    /// Its difference trial at the best point failed: its Jacobian column is zero for want
    /// of a measurement, not because the targets miss it.
    DifferenceFailed,
}

/// The share of a parameter's range (on its scale) beyond which its 95 % interval marks it
/// not identified.
const WIDE_INTERVAL: f64 = 0.5;

/// What "identified" means in numbers: the 95 % interval lies within this factor of the
/// calibrated value on both sides (`x / 1.5 ≤ lo` and `hi ≤ 1.5 x`). A wider one is weak.
pub const IDENTIFIED_FACTOR: f64 = 1.5;

/// A direction of relative parameter change along which the residuals change by less than
/// this share of the Jacobian's largest singular value (or less than a thousandth of a
/// tolerance per 100 % change) is one the targets do not see.
const WEAK_SINGULAR_VALUE: f64 = 1e-3;

/// A parameter takes part in a weak direction when its component there (a unit vector of
/// relative changes) is at least this: its interval is then unbounded in the linear model.
/// Above round-off, so that an exactly rank-deficient Jacobian names only the parameters in
/// its null direction.
pub const WEAK_COMPONENT: f64 = 0.01;

impl ParameterStatus {
    fn text(self) -> &'static str {
        match self {
            ParameterStatus::Identified => "identified",
            ParameterStatus::Weak => "weakly identified",
            ParameterStatus::NotIdentified => "not identified",
            ParameterStatus::AtBound => "at bound",
            ParameterStatus::NotAssessed | ParameterStatus::DifferenceFailed => "not assessed",
        }
    }
}

/// A parameter whose position between its bounds is this close to 0 or 1 is at its bound.
const AT_BOUND: f64 = 1e-4;

/// Target against simulated for one residual.
#[derive(Clone, Debug, Serialize)]
pub struct QuantityResult {
    /// Residual name.
    pub name: String,
    /// Target value.
    pub target: f64,
    /// Simulated value at the best trial.
    pub simulated: f64,
    /// Residual (in tolerances).
    pub residual: f64,
}

/// The report.
#[derive(Clone, Debug, Serialize)]
pub struct Report {
    /// Study name.
    pub study: String,
    /// Target material.
    pub material: String,
    /// Optimiser.
    pub method: String,
    /// Why the optimiser stopped.
    pub stop_reason: String,
    /// Target quantities the model cannot reach, left out of the fit.
    pub unreachable: Vec<super::target::Unreachable>,
    /// What the target took from each measured specimen (one line each).
    pub specimens_taken: Vec<String>,
    /// Specimens whose properties lie far from the others'.
    pub specimen_warnings: Vec<String>,
    /// Trials asked for by this run (stored ones included).
    pub trials: usize,
    /// Of them, taken from the store.
    pub reused: usize,
    /// Of them, failed.
    pub failed: usize,
    /// Store id of the best trial (`demcal show ID`).
    pub best_trial: i64,
    /// Its number within the study (as in the progress lines).
    pub best_sequence: i64,
    /// Sum of squared residuals at the best trial.
    pub cost: f64,
    /// The lowest-cost finished trial when it is not the best one (the optimiser's point):
    /// a point it measured, as a difference step or a rejected step, and did not move to.
    /// `demcal history STUDY --best` lists that one.
    pub lower_cost_trial: Option<LowerCostTrial>,
    /// Parameters.
    pub parameters: Vec<ParameterResult>,
    /// Correlation matrix of the parameters (rows in parameter order).
    pub correlation: Option<Vec<Vec<f64>>>,
    /// Singular values of the Jacobian of the residuals with respect to the relative
    /// parameter changes, largest first.
    pub singular_values: Option<Vec<f64>>,
    /// Directions of relative parameter change that the targets do not see (weakest
    /// first): along each, the parameters with a component in it have no finite interval.
    pub weak_directions: Vec<WeakDirection>,
    /// Parameters the targets cannot identify.
    pub unidentified: Vec<String>,
    /// Every quantity outside its tolerance at the best trial, judged by the tolerance (not
    /// by the weighted residual), and whether the fit could have reached it.
    pub missed: Vec<MissedQuantity>,
    /// Pairs of parameters whose estimates correlate by at least `STRONG_CORRELATION`: the
    /// targets fix a combination of the two far better than either.
    pub correlated: Vec<CorrelatedPair>,
    /// Target against simulated.
    pub quantities: Vec<QuantityResult>,
    /// Cost of every trial in order of request (`null` for failed ones).
    pub cost_history: Vec<Option<f64>>,
    /// Whether every quantity is within its tolerance (`missed` is empty).
    pub within_tolerance: bool,
    /// The best trial's curves (name, columns, rows), for the plots.
    #[serde(skip)]
    pub curves: Vec<(String, Vec<String>, Vec<Vec<f64>>)>,
    /// Target Young's modulus, Pa, for the stress–strain plot.
    #[serde(skip)]
    pub target_modulus: Option<f64>,
    /// The target's measured specimen curves (file, strain–stress points), for the plot.
    #[serde(skip)]
    pub specimen_curves: Vec<(String, Vec<(f64, f64)>)>,
    /// The best trial's tensile test: largest relative difference of its force sensors at
    /// Rm (quasi-static below 2 %; above, the trial is flagged here and in its metrics).
    pub sensor_disagreement: Option<f64>,
    /// The best trial's tensile test was quasi-static (sensors within 2 % at Rm).
    pub quasi_static: Option<bool>,
    /// Share of the target's band strains at which the best trial's curve lies inside the
    /// specimens' band widened by its tolerance.
    pub band_share: Option<f64>,
    /// The best trial's ratio of plastic lateral to plastic axial strain from 2 % strain to Ag
    /// (0.5 at constant volume).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub plastic_lateral_ratio: Option<f64>,
    /// How sharp the best trial's yield is, against the specimens' ([`YieldSharpness`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub yield_sharpness: Option<YieldSharpness>,
    /// The best trial's tensile test: E and ν in E's window against their values below the
    /// first yield.
    pub elastic_range: Option<ElasticRange>,
    /// The best trial's rock tests: how the cylinder and the disc failed, and the ratio of
    /// their strengths against the target's (one line each).
    pub rock: Vec<String>,
}

/// How the best trial's cylinder and disc failed, and UCS/BTS against the target's.
fn rock_failures(
    m: &super::objective::TrialMetrics,
    target: &super::target::Target,
) -> Vec<String> {
    let mut lines = Vec::new();
    if let Some(c) = &m.compression {
        if let Some(f) = &c.failure {
            let broken = c.broken_share.map_or(String::new(), |s| {
                format!(" ({:.0} % of its bonds broken)", 100.0 * s)
            });
            lines.push(format!("compression: the cylinder {f}{broken}"));
        }
    }
    if let Some(b) = &m.brazilian {
        if let Some(f) = &b.failure {
            let band = b.split_share.map_or(String::new(), |s| {
                format!(
                    " ({:.0} % of the broken bonds within D/10 of the loaded diameter)",
                    100.0 * s
                )
            });
            lines.push(format!("brazilian: the disc {f}{band}"));
        }
    }
    let ucs = m.compression.as_ref().and_then(|c| c.strength_pa);
    let bts = m.brazilian.as_ref().and_then(|b| b.tensile_strength_pa);
    if let (Some(ucs), Some(bts)) = (ucs, bts) {
        let wanted = target
            .compression
            .as_ref()
            .and_then(|c| c.strength_pa.as_ref())
            .zip(target.brazilian.as_ref().map(|b| &b.tensile_strength_pa));
        let line = match wanted {
            Some((u, b)) => {
                let (ratio, goal) = (ucs / bts, u.value / b.value);
                // The ratio's own tolerance: the two strengths' tolerances added.
                let reached = (ratio / goal - 1.0).abs() <= u.tolerance + b.tolerance;
                format!(
                    "UCS/BTS = {ratio:.1} against the target's {goal:.1}{}",
                    if reached {
                        ""
                    } else {
                        ": not reached; docs/model.md (\"The search radius against the rock tests' ratio\") says how far the radius and the shear ratio take it and what the next lever is"
                    }
                )
            }
            None => format!("UCS/BTS = {:.1}", ucs / bts),
        };
        lines.push(line);
    }
    lines
}

/// The tangent around 0.8 of the yield strength over E ([`yield_tangent_ratio`]) of the best
/// trial's tensile curve and of the target's specimens.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct YieldSharpness {
    /// The best trial's ratio.
    pub simulated: f64,
    /// Each specimen's, in the target's order (None: too few samples in the window).
    pub specimens: Vec<Option<f64>>,
}

impl YieldSharpness {
    /// Ratio from which the report calls the yield sharp: a metal's curve is nearly
    /// straight at 0.8 of its yield strength (the 1045 specimens' about 0.95).
    pub const SHARP: f64 = 0.85;

    /// The report's line.
    pub fn line(&self) -> String {
        let (lo, hi) = YIELD_TANGENT_WINDOW;
        let measured: Vec<f64> = self.specimens.iter().flatten().copied().collect();
        let specimens = match (
            measured.iter().copied().reduce(f64::min),
            measured.iter().copied().reduce(f64::max),
        ) {
            (Some(a), Some(b)) => format!(" (the specimens' {a:.2}–{b:.2} E)"),
            _ => String::new(),
        };
        format!(
            "yield: tangent over {:.0}–{:.0} % of ReL/Rp0.2 {:.2} E{specimens}: {}",
            100.0 * lo,
            100.0 * hi,
            self.simulated,
            if self.simulated >= Self::SHARP {
                format!("sharp (≥ {:.2} E)", Self::SHARP)
            } else {
                format!("gradual (below {:.2} E)", Self::SHARP)
            }
        )
    }
}

/// E and ν of a tensile curve in E's window below yield (10–40 % of ReL or Rp0.2) against
/// its initial modulus and ν (2–15 % of Rm). A bar whose bonds yield one orientation after
/// another bends gradually: its tangent falls below the initial slope before Rp0.2, and the
/// window reaches into the bend.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct ElasticRange {
    /// Young's modulus in E's window, Pa.
    pub modulus_pa: f64,
    /// Poisson's ratio in E's window.
    pub poisson_ratio: f64,
    /// Initial modulus, Pa.
    pub initial_modulus_pa: f64,
    /// Initial Poisson's ratio.
    pub initial_poisson_ratio: f64,
    /// How E was taken (None: a trial stored before E was taken below yield).
    pub fit: Option<ModulusFit>,
}

impl ElasticRange {
    /// Relative difference of the initial modulus from E, or fall of the tangent across E's
    /// window, beyond which the report says that the curve is not straight up to yield.
    pub const BEND: f64 = 0.03;

    /// The initial modulus over E, less one.
    pub fn excess(&self) -> f64 {
        self.initial_modulus_pa / self.modulus_pa - 1.0
    }

    /// Whether the curve bends below yield: the initial modulus off E, or the tangent over
    /// the window's upper half off that over its lower half, by more than [`Self::BEND`].
    pub fn bends(&self) -> bool {
        self.excess().abs() > Self::BEND
            || self
                .fit
                .as_ref()
                .is_some_and(|f| f.curvature.abs() > Self::BEND)
    }

    /// How E's window was set, for the report.
    fn window(&self) -> String {
        match &self.fit {
            Some(f) => format!(
                "regression over {:.0}–{:.0} % of {} = {:.1} MPa, R² {:.5}, upper half's slope \
                 {:+.1} % of the lower half's",
                100.0 * MODULUS_WINDOW.0,
                100.0 * MODULUS_WINDOW.1,
                f.reference.symbol(),
                1e-6 * f.reference_pa,
                f.r_squared,
                100.0 * f.curvature,
            ),
            None => "regression over 10–50 % of Rm: a trial stored before E was taken below \
                     yield"
                .to_string(),
        }
    }

    /// The report's line.
    pub fn line(&self) -> String {
        format!(
            "tensile test: E {:.4e} Pa, ν {:.3} ({}) against the initial modulus {:.4e} Pa, \
             ν {:.3} ({:.0}–{:.0} % of Rm): {}",
            self.modulus_pa,
            self.poisson_ratio,
            self.window(),
            self.initial_modulus_pa,
            self.initial_poisson_ratio,
            100.0 * INITIAL_WINDOW.0,
            100.0 * INITIAL_WINDOW.1,
            if self.bends() {
                format!(
                    "the curve is not straight up to yield (initial modulus {:+.1} % of E): \
                     its bonds yield gradually (docs/model.md, elastic–plastic bonds)",
                    100.0 * self.excess()
                )
            } else {
                "straight up to yield".to_string()
            }
        )
    }
}

/// For each parameter, whether a trial that differs from the best one in that coordinate
/// alone failed: the Jacobian's difference point for it, whose column then holds zeros.
fn failed_differences(seen: &[Seen], best: usize) -> Vec<bool> {
    let u = &seen[best].u;
    (0..u.len())
        .map(|k| {
            seen.iter().any(|s| {
                s.result.residuals.is_err()
                    && s.u.len() == u.len()
                    && s.u[k] != u[k]
                    && (0..u.len()).all(|i| i == k || s.u[i] == u[i])
            })
        })
        .collect()
}

/// Index of the lowest-cost finished trial when its cost is below the reported best's.
fn lower_cost(seen: &[Seen], reported: usize) -> Option<usize> {
    best(seen).filter(|&l| seen[l].result.cost() < seen[reported].result.cost())
}

/// Index of the lowest-cost finished trial (the earliest on ties).
pub fn best(seen: &[Seen]) -> Option<usize> {
    let mut best: Option<usize> = None;
    for (i, s) in seen.iter().enumerate() {
        if s.result.residuals.is_ok()
            && best.is_none_or(|b| s.result.cost() < seen[b].result.cost())
        {
            best = Some(i);
        }
    }
    best
}

/// A combination of relative parameter changes that the targets do not see.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct WeakDirection {
    /// Its singular value: the residuals' change, in tolerances, per unit relative change
    /// along it.
    pub singular_value: f64,
    /// (parameter, component) of the unit direction in relative changes `d ln x`, for the
    /// parameters with a component of at least [`WEAK_COMPONENT`].
    pub components: Vec<(String, f64)>,
}

impl WeakDirection {
    /// `+0.71 d ln bond.micro_modulus_pa −0.70 d ln bond.search_radius`.
    pub fn text(&self) -> String {
        self.components
            .iter()
            .map(|(name, c)| format!("{c:+.2} d ln {name}"))
            .collect::<Vec<_>>()
            .join(" ")
    }
}

/// A quantity outside its tolerance at the best trial.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct MissedQuantity {
    /// Residual name.
    pub name: String,
    /// How far off, in tolerances (unweighted: a residual of weight 0.5 that is 0.8 off in
    /// the fit is 1.6 tolerances off here).
    pub tolerances_off: f64,
    /// Whether the fit could have moved it.
    pub reach: Reach,
}

/// Whether the parameters that the fit may still move can change a quantity.
#[derive(Clone, Debug, Serialize, PartialEq)]
#[serde(rename_all = "kebab-case", tag = "kind", content = "parameters")]
pub enum Reach {
    /// Parameters inside their bounds move it: the fit traded it against the others.
    Free,
    /// No parameter inside its bounds moves it, and these are at a bound (where the
    /// Jacobian cannot tell whether they would): unreachable unless the bounds are widened.
    OnlyAtBound(Vec<String>),
    /// No parameter moves it at the best point (a flat cost along it): unreachable by this
    /// study.
    Flat,
    /// No Jacobian at the best point: not known.
    Unknown,
}

impl MissedQuantity {
    /// The report's line.
    pub fn line(&self) -> String {
        let why = match &self.reach {
            Reach::Free => "not reached: the fit traded it against the other quantities".into(),
            Reach::OnlyAtBound(names) => format!(
                "unreachable by this study: no parameter inside its bounds moves it, and {} \
                 at a bound (widen it)",
                names.join(", ")
            ),
            Reach::Flat => {
                "unreachable by this study: no varied parameter moves it (flat cost)".into()
            }
            Reach::Unknown => "no Jacobian at the best point to say why".into(),
        };
        format!(
            "outside its tolerance: {} ({:.2} tolerances off; {why})",
            self.name, self.tolerances_off
        )
    }
}

/// What the Jacobian at the best point says.
struct Assessment {
    correlation: Option<Vec<Vec<f64>>>,
    singular_values: Vec<f64>,
    weak_directions: Vec<WeakDirection>,
    unidentified: Vec<String>,
    /// For each residual (the Jacobian's rows), which parameters move it.
    reach: Vec<Reach>,
}

/// Assess identifiability from the Jacobian `j` (residuals in tolerances against the
/// optimiser's `u`) at the best trial `b`, and set each parameter's status and interval.
fn assess(
    j: &DMatrix<f64>,
    space: &Space,
    b: &Seen,
    parameters: &mut [ParameterResult],
    difference_failed: &[bool],
    at_bound: &[bool],
) -> Assessment {
    let p = parameters.len();
    // Jacobian with respect to relative changes of the physical parameters:
    // ∂r/∂(ln x) = ∂r/∂u · x / (dx/du).
    let mut jr = j.clone();
    for k in 0..p {
        let dxdu = space.derivative(k, b.u[k]);
        let factor = if dxdu != 0.0 { b.x[k] / dxdu } else { 0.0 };
        for i in 0..jr.nrows() {
            jr[(i, k)] *= factor;
        }
    }
    // With fewer residuals than parameters the thin SVD would give only as many singular
    // values as residuals and hide the null directions: pad with zero rows, so that every
    // one of the p directions has its singular value (zero for the null ones).
    let padded = if jr.nrows() < p {
        jr.clone().resize_vertically(p, 0.0)
    } else {
        jr.clone()
    };
    let svd = padded.svd(false, true);
    let mut sv: Vec<f64> = svd.singular_values.iter().copied().collect();
    sv.sort_by(|a, b| b.total_cmp(a));
    let largest = sv.first().copied().unwrap_or(0.0);
    let floor = (WEAK_SINGULAR_VALUE * largest).max(WEAK_SINGULAR_VALUE);
    let mut unidentified: Vec<String> = Vec::new();
    let mark = |k: usize, unidentified: &mut Vec<String>| {
        if !difference_failed[k] && !unidentified.contains(&parameters[k].name) {
            unidentified.push(parameters[k].name.clone());
        }
    };
    let mut weak_directions = Vec::new();
    if let Some(v_t) = &svd.v_t {
        for (row, s) in svd.singular_values.iter().enumerate() {
            if *s >= floor {
                continue;
            }
            let mut components = Vec::new();
            for k in 0..p {
                let c = v_t[(row, k)];
                // A parameter at a bound has a zero column (the logit is flat there): it is
                // reported at its bound, not as a direction the targets miss.
                if c.abs() >= WEAK_COMPONENT && !at_bound[k] {
                    mark(k, &mut unidentified);
                    components.push((parameters[k].name.clone(), c));
                }
            }
            // The sign of a singular vector is arbitrary: make the largest component positive.
            if let Some(big) =
                components
                    .iter()
                    .map(|c| c.1)
                    .reduce(|a, c| if c.abs() > a.abs() { c } else { a })
            {
                if big < 0.0 {
                    components.iter_mut().for_each(|c| c.1 = -c.1);
                }
            }
            if !components.is_empty() {
                weak_directions.push(WeakDirection {
                    singular_value: *s,
                    components,
                });
            }
        }
    }
    weak_directions.sort_by(|a, b| a.singular_value.total_cmp(&b.singular_value));
    for (k, bound) in at_bound.iter().enumerate() {
        if jr.column(k).norm() < floor && !bound {
            mark(k, &mut unidentified);
        }
    }
    let reach = reach_of(&jr, floor, &names(parameters), difference_failed, at_bound);
    // Covariance in the optimiser's bounded space u: (JᵀJ)⁺ with the residuals in units of
    // their tolerance. Intervals u ± 1.96 σ_u mapped back stay inside the bounds; the
    // standard deviation is the linearised σ_u · dx/du. The pseudo-inverse gives a null
    // direction no variance at all, so a parameter in one has no interval (unidentified).
    let jtj = j.transpose() * j;
    let largest_u = jtj.diagonal().max().max(1e-300);
    let mut correlation = None;
    if let Ok(cov) = jtj.clone().pseudo_inverse(1e-12 * largest_u) {
        let std: Vec<f64> = (0..p).map(|k| cov[(k, k)].max(0.0).sqrt()).collect();
        // An interval over more than half of the study's range (on the parameter's scale)
        // says the targets barely constrain it, however the Jacobian's rank looks.
        let position = |u: f64| 1.0 / (1.0 + (-u).exp());
        for k in 0..p {
            let spread = position(b.u[k] + 1.96 * std[k]) - position(b.u[k] - 1.96 * std[k]);
            if spread > WIDE_INTERVAL && !at_bound[k] {
                mark(k, &mut unidentified);
            }
        }
        for (k, par) in parameters.iter_mut().enumerate() {
            let ends = [
                space.physical(k, b.u[k] - 1.96 * std[k]),
                space.physical(k, b.u[k] + 1.96 * std[k]),
            ];
            let (lo, hi) = (ends[0].min(ends[1]), ends[0].max(ends[1]));
            let x = par.value;
            let tight = x > 0.0 && lo >= x / IDENTIFIED_FACTOR && hi <= x * IDENTIFIED_FACTOR;
            par.status = if difference_failed[k] {
                ParameterStatus::DifferenceFailed
            } else if at_bound[k] {
                ParameterStatus::AtBound
            } else if unidentified.contains(&par.name) {
                ParameterStatus::NotIdentified
            } else if tight {
                ParameterStatus::Identified
            } else {
                ParameterStatus::Weak
            };
            par.identified = par.status == ParameterStatus::Identified;
            if matches!(
                par.status,
                ParameterStatus::Identified | ParameterStatus::Weak
            ) {
                par.std = Some(std[k] * space.derivative(k, b.u[k]).abs());
                par.ci95 = Some([lo, hi]);
            }
        }
        correlation = Some(correlation_of(&cov, &std));
    }
    Assessment {
        correlation,
        singular_values: sv,
        weak_directions,
        unidentified,
        reach,
    }
}

/// The names of the parameters, in order.
fn names(parameters: &[ParameterResult]) -> Vec<String> {
    parameters.iter().map(|p| p.name.clone()).collect()
}

/// For each residual (a row of the relative Jacobian `jr`): is it moved by a parameter
/// inside its bounds, only by ones at a bound, or by none? Columns below `floor` move
/// nothing.
fn reach_of(
    jr: &DMatrix<f64>,
    floor: f64,
    names: &[String],
    difference_failed: &[bool],
    at_bound: &[bool],
) -> Vec<Reach> {
    // For each residual: is it moved by a parameter inside its bounds, only by ones at a
    // bound, or by none?
    (0..jr.nrows())
        .map(|i| {
            // At a bound the logit is flat, so the Jacobian's column there is zero whether or
            // not the parameter moves the quantity: such parameters are named as the only
            // ones that could.
            let moves = |k: usize| jr[(i, k)].abs() >= floor && !difference_failed[k];
            if (0..names.len()).any(|k| moves(k) && !at_bound[k]) {
                Reach::Free
            } else if at_bound.iter().any(|b| *b) {
                Reach::OnlyAtBound(
                    (0..names.len())
                        .filter(|&k| at_bound[k])
                        .map(|k| names[k].clone())
                        .collect(),
                )
            } else {
                Reach::Flat
            }
        })
        .collect()
}

/// The correlation matrix of a covariance with these standard deviations (NaN where one
/// of the pair has none).
fn correlation_of(cov: &DMatrix<f64>, std: &[f64]) -> Vec<Vec<f64>> {
    let p = std.len();
    (0..p)
        .map(|a| {
            (0..p)
                .map(|c| {
                    let d = std[a] * std[c];
                    if d > 0.0 {
                        cov[(a, c)] / d
                    } else {
                        f64::NAN
                    }
                })
                .collect()
        })
        .collect()
}

/// The quantities outside their tolerance, by the tolerance: the stored residual over its
/// weight. `reach` gives, row by row of the Jacobian, whether the fit could move each.
fn missed_quantities(
    objective: &Objective,
    quantities: &[QuantityResult],
    reach: Option<&[Reach]>,
) -> Vec<MissedQuantity> {
    quantities
        .iter()
        .enumerate()
        .filter_map(|(i, q)| {
            let weight = objective.residual_weight(&q.name);
            // A band point past the bar's fracture is stored as 0 (A is its residual) and
            // a weight-0 quantity is reported, not fitted: neither is judged here.
            let off = if weight > 0.0 {
                q.residual / weight
            } else {
                0.0
            };
            // NaN (a missing simulated value) counts as missed.
            (off.abs() > 1.0 || off.is_nan()).then(|| MissedQuantity {
                name: q.name.clone(),
                tolerances_off: off.abs(),
                reach: reach
                    .filter(|r| r.len() == quantities.len())
                    .map_or(Reach::Unknown, |r| r[i].clone()),
            })
        })
        .collect()
}

/// The best trial's stored residuals, quantity by quantity.
fn quantity_results(stored: &StoredResiduals) -> Vec<QuantityResult> {
    stored
        .names
        .iter()
        .enumerate()
        .map(|(i, n)| QuantityResult {
            name: n.clone(),
            target: stored.target.get(i).copied().unwrap_or(f64::NAN),
            simulated: stored.simulated.get(i).copied().unwrap_or(f64::NAN),
            residual: stored.values[i],
        })
        .collect()
}

/// The parameters at the best trial `b`, with their starts; not assessed yet.
fn parameter_results(objective: &Objective, space: &Space, b: &Seen) -> Vec<ParameterResult> {
    let start = objective.start();
    (0..space.len())
        .map(|k| ParameterResult {
            name: space.parameters[k].name.key().to_string(),
            value: b.x[k],
            start: start[k],
            std: None,
            ci95: None,
            identified: false,
            status: ParameterStatus::NotAssessed,
        })
        .collect()
}

/// Build the report from what the run saw and the best trial's stored data.
#[allow(clippy::too_many_arguments)]
pub async fn build(
    store: &Store,
    study: &str,
    objective: &Objective,
    space: &Space,
    seen: &[Seen],
    best: usize,
    jacobian: Option<&DMatrix<f64>>,
    reason: &str,
) -> Result<Report, String> {
    let b = &seen[best];
    let trial = store
        .trial(b.trial_id)
        .await
        .map_err(|e| e.to_string())?
        .ok_or("the best trial is not in the store")?;
    let stored = trial
        .residuals_json
        .as_deref()
        .and_then(StoredResiduals::parse)
        .unwrap_or_default();
    let quantities = quantity_results(&stored);
    let p = space.len();
    let mut parameters = parameter_results(objective, space, b);
    let difference_failed = failed_differences(seen, best);
    let at_bound: Vec<bool> = (0..p)
        .map(|k| {
            let s = 1.0 / (1.0 + (-b.u[k]).exp());
            !(AT_BOUND..=1.0 - AT_BOUND).contains(&s)
        })
        .collect();
    let assessment =
        jacobian.map(|j| assess(j, space, b, &mut parameters, &difference_failed, &at_bound));
    let missed = missed_quantities(
        objective,
        &quantities,
        assessment.as_ref().map(|a| &a.reach[..]),
    );
    let (correlation, singular_values, weak_directions, unidentified) = match assessment {
        Some(a) => (
            a.correlation,
            Some(a.singular_values),
            a.weak_directions,
            a.unidentified,
        ),
        None => (None, None, Vec::new(), Vec::new()),
    };
    let curves = store
        .curves(b.trial_id)
        .await
        .map_err(|e| e.to_string())?
        .into_iter()
        .filter_map(|c| {
            Some((
                c.name,
                serde_json::from_str(&c.columns).ok()?,
                serde_json::from_str(&c.rows_json).ok()?,
            ))
        })
        .collect();
    let trial_metrics = trial
        .metrics_json
        .as_deref()
        .and_then(|m| serde_json::from_str::<super::objective::TrialMetrics>(m).ok());
    let rock = trial_metrics
        .as_ref()
        .map_or_else(Vec::new, |m| rock_failures(m, &objective.target));
    let tensile_metrics = trial_metrics.and_then(|m| m.tensile);
    let measured = objective
        .target
        .tensile
        .as_ref()
        .and_then(|t| t.specimens.as_ref());
    let specimen_curves = measured
        .map(|c| {
            c.specimens
                .iter()
                .map(|s| {
                    let points = s.strain.iter().copied().zip(s.stress.iter().copied());
                    (s.file.clone(), points.collect())
                })
                .collect()
        })
        .unwrap_or_default();
    let correlated = correlation.as_deref().map_or_else(Vec::new, |c| {
        let names: Vec<String> = parameters.iter().map(|p| p.name.clone()).collect();
        correlated_pairs(&names, c)
    });
    Ok(Report {
        rock,
        specimen_curves,
        sensor_disagreement: tensile_metrics.as_ref().and_then(|m| m.sensor_disagreement),
        quasi_static: tensile_metrics.as_ref().and_then(|m| m.quasi_static),
        band_share: tensile_metrics.as_ref().and_then(|m| m.band_share),
        plastic_lateral_ratio: tensile_metrics
            .as_ref()
            .and_then(|m| m.plastic_lateral_ratio),
        yield_sharpness: tensile_metrics
            .as_ref()
            .and_then(|m| m.yield_tangent_ratio)
            .map(|simulated| YieldSharpness {
                simulated,
                specimens: measured.map_or_else(Vec::new, |c| {
                    c.specimens
                        .iter()
                        .map(|s| {
                            let p = &s.properties;
                            yield_tangent_ratio(
                                &s.strain,
                                &s.stress,
                                peak_index(&s.stress),
                                p.lower_yield_pa?,
                                p.youngs_modulus_pa,
                            )
                        })
                        .collect()
                }),
            }),
        elastic_range: tensile_metrics.as_ref().and_then(|m| {
            Some(ElasticRange {
                modulus_pa: m.youngs_modulus_pa?,
                poisson_ratio: m.poisson_ratio?,
                initial_modulus_pa: m.initial_modulus_pa?,
                initial_poisson_ratio: m.initial_poisson_ratio?,
                fit: m.modulus_fit.clone(),
            })
        }),
        unreachable: objective.unreachable.clone(),
        specimens_taken: measured.map_or_else(Vec::new, |c| c.taken()),
        specimen_warnings: measured.map_or_else(Vec::new, |c| c.outliers()),
        curves,
        target_modulus: objective
            .target
            .tensile
            .as_ref()
            .and_then(|t| t.youngs_modulus_pa.as_ref())
            .map(|q| q.value),
        study: study.to_string(),
        material: objective.target.material.clone(),
        method: objective.study.optimiser.method.name().to_string(),
        stop_reason: reason.to_string(),
        trials: seen.len(),
        reused: seen.iter().filter(|s| s.reused).count(),
        failed: seen.iter().filter(|s| s.result.residuals.is_err()).count(),
        best_trial: b.trial_id,
        best_sequence: trial.sequence,
        cost: b.result.cost(),
        lower_cost_trial: lower_cost(seen, best).map(|l| LowerCostTrial {
            trial: seen[l].trial_id,
            cost: seen[l].result.cost(),
        }),
        within_tolerance: missed.is_empty(),
        parameters,
        correlated,
        correlation,
        singular_values,
        weak_directions,
        unidentified,
        missed,
        quantities,
        cost_history: seen
            .iter()
            .map(|s| s.result.residuals.is_ok().then(|| s.result.cost()))
            .collect(),
    })
}

/// Two parameters whose estimates correlate strongly.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct CorrelatedPair {
    /// The first parameter (in study order).
    pub first: String,
    /// The second.
    pub second: String,
    /// Their correlation coefficient.
    pub correlation: f64,
}

/// |ρ| from which two estimates are reported as traded against each other: at 0.95 the
/// interval of one given the other is under a third of its own.
pub const STRONG_CORRELATION: f64 = 0.95;

/// The pairs of `names` whose entry in `correlation` is at least `STRONG_CORRELATION` in
/// size, strongest first.
pub fn correlated_pairs(names: &[String], correlation: &[Vec<f64>]) -> Vec<CorrelatedPair> {
    let mut pairs: Vec<CorrelatedPair> = (0..names.len())
        .flat_map(|a| (a + 1..names.len()).map(move |b| (a, b)))
        .filter_map(|(a, b)| {
            let r = *correlation.get(a)?.get(b)?;
            (r.abs() >= STRONG_CORRELATION).then(|| CorrelatedPair {
                first: names[a].clone(),
                second: names[b].clone(),
                correlation: r,
            })
        })
        .collect();
    pairs.sort_by(|x, y| y.correlation.abs().total_cmp(&x.correlation.abs()));
    pairs
}

impl Report {
    /// The report as a text table.
    pub fn table(&self) -> String {
        let mut t = String::new();
        let _ = writeln!(
            t,
            "study {} ({}): {}; {} trials ({} from the store, {} failed); best trial {} (id {}) with cost {:.4e}",
            self.study,
            self.material,
            self.stop_reason,
            self.trials,
            self.reused,
            self.failed,
            self.best_sequence,
            self.best_trial,
            self.cost
        );
        if let Some(l) = &self.lower_cost_trial {
            let _ = writeln!(
                t,
                "trial id {} cost less ({:.4e}): the optimiser measured it, as a difference step \
                 or a rejected step, and did not move there; `demcal history {} --best` lists \
                 it, `demcal show {}` gives it in full",
                l.trial, l.cost, self.study, l.trial
            );
        }
        for u in &self.unreachable {
            let _ = writeln!(
                t,
                "unreachable, not fitted: {} = {} ({})",
                u.name, u.target, u.reason
            );
        }
        for line in self.specimens_taken.iter().chain(&self.specimen_warnings) {
            let _ = writeln!(t, "{line}");
        }
        let _ = writeln!(
            t,
            "\n{:<26} {:>13} {:>13} {:>29}",
            "parameter", "start", "calibrated", "95 % interval"
        );
        for p in &self.parameters {
            let ci = match p.ci95 {
                Some([a, b]) => format!("[{a:.4e}, {b:.4e}]"),
                None => p.status.text().into(),
            };
            let _ = writeln!(
                t,
                "{:<26} {:>13.5e} {:>13.5e} {:>29}",
                p.name, p.start, p.value, ci
            );
        }
        let _ = writeln!(
            t,
            "\n{:<30} {:>13} {:>13} {:>9}",
            "quantity", "target", "simulated", "residual"
        );
        for q in &self.quantities {
            let _ = writeln!(
                t,
                "{:<30} {:>13.5e} {:>13.5e} {:>9.3}",
                q.name, q.target, q.simulated, q.residual
            );
        }
        if let Some(sv) = &self.singular_values {
            let s: Vec<String> = sv.iter().map(|v| format!("{v:.3e}")).collect();
            let _ = writeln!(t, "\nJacobian singular values: {}", s.join(", "));
        }
        if let Some(c) = &self.correlation {
            if c.len() > 1 {
                let _ = writeln!(t, "correlation matrix:");
                for row in c {
                    let r: Vec<String> = row.iter().map(|v| format!("{v:>7.3}")).collect();
                    let _ = writeln!(t, "  {}", r.join(" "));
                }
            }
        }
        self.write_identification(&mut t);
        if let (Some(q), Some(d)) = (self.quasi_static, self.sensor_disagreement) {
            let _ = writeln!(
                t,
                "tensile test: force sensors differ by {:.2} % at Rm: {}",
                100.0 * d,
                if q {
                    "quasi-static"
                } else {
                    "NOT quasi-static (over 2 %): flagged; slow the clamp or raise the mass scale's \
                     margin"
                }
            );
        }
        if let Some(r) = &self.elastic_range {
            let _ = writeln!(t, "{}", r.line());
        }
        if let Some(y) = &self.yield_sharpness {
            let _ = writeln!(t, "{}", y.line());
        }
        if let Some(ratio) = self.plastic_lateral_ratio {
            let _ = writeln!(
                t,
                "plastic flow: lateral over axial plastic (log) strain {ratio:.3} from 2 % strain to Ag \
                 (0.5 at constant volume)"
            );
        }
        for line in &self.rock {
            let _ = writeln!(t, "{line}");
        }
        if let Some(b) = self.band_share {
            let _ = writeln!(
                t,
                "tensile curve inside the specimens' band (widened by its tolerance) at {:.0} % of its strains",
                100.0 * b
            );
        }
        if self.within_tolerance {
            let _ = writeln!(t, "every quantity is within its tolerance");
        }
        for m in &self.missed {
            let _ = writeln!(t, "{}", m.line());
        }
        t
    }

    /// The footer's identification lines: what the table says, parameter by parameter,
    /// the directions the targets do not see and the strongly correlated pairs.
    fn write_identification(&self, t: &mut String) {
        // The footer says what the table says, parameter by parameter.
        let with = |status: ParameterStatus| -> Vec<&str> {
            self.parameters
                .iter()
                .filter(|p| p.status == status)
                .map(|p| p.name.as_str())
                .collect()
        };
        if self.parameters.iter().all(|p| p.identified) {
            let _ = writeln!(
                *t,
                "every parameter is identified by the targets (95 % interval within a factor \
                 {IDENTIFIED_FACTOR} of its value)"
            );
        }
        for d in &self.weak_directions {
            let _ = writeln!(
                *t,
                "the targets do not see {} (singular value {:.2e}): no finite interval for the \
                 parameters in it",
                d.text(),
                d.singular_value
            );
        }
        for pair in &self.correlated {
            let _ = writeln!(
                *t,
                "{} and {} correlate {:+.3}: the targets fix a combination of the two far \
                 better than either",
                pair.first, pair.second, pair.correlation
            );
        }
        let weak = format!(
            "weakly identified (95 % interval beyond a factor {IDENTIFIED_FACTOR} of the value)"
        );
        for (status, says) in [
            (ParameterStatus::Weak, weak.as_str()),
            (
                ParameterStatus::NotIdentified,
                "not identified by these targets (no finite interval)",
            ),
            (
                ParameterStatus::AtBound,
                "at a bound of the study (the fit wants it beyond; widen the bound or check the \
                 target)",
            ),
            (
                ParameterStatus::NotAssessed,
                "not assessed (no Jacobian at the best point)",
            ),
            (
                ParameterStatus::DifferenceFailed,
                "not assessed (its difference trial at the best point failed)",
            ),
        ] {
            let names = with(status);
            if !names.is_empty() {
                let _ = writeln!(*t, "{says}: {}", names.join(", "));
            }
        }
    }

    /// Write `report.json`, `report.txt` and the plots into `dir`.
    pub fn write(&self, dir: &Path, seen: &[Seen]) -> Result<(), String> {
        let io = |e: std::io::Error| format!("{}: {e}", dir.display());
        std::fs::write(
            dir.join("report.json"),
            serde_json::to_string_pretty(self).expect("serialises"),
        )
        .map_err(io)?;
        std::fs::write(dir.join("report.txt"), self.table()).map_err(io)?;
        self.plot_cost_and_parameters(dir, seen).map_err(io)?;
        self.plot_residuals(dir, seen).map_err(io)?;
        self.plot_curves(dir).map_err(io)?;
        self.plot_rebound(dir).map_err(io)
    }

    /// The cost over the trials, and one panel per parameter: the value each trial ran at,
    /// with the calibrated value.
    fn plot_cost_and_parameters(&self, dir: &Path, seen: &[Seen]) -> std::io::Result<()> {
        let trial_axis = || Axis::count("trial (in order of request)");
        let cost: Vec<(f64, f64)> = seen
            .iter()
            .enumerate()
            .filter_map(|(i, s)| {
                let c = s.result.cost();
                c.is_finite().then(|| ((i + 1) as f64, c.max(1e-300)))
            })
            .collect();
        Plot::new(
            "Cost over the trials",
            trial_axis(),
            Axis::log("cost Σ r² (residuals in tolerances)", Unit::Number),
        )
        .with(Series::points("finished trial", cost))
        .write_svg(&dir.join("cost.svg"))?;
        // One panel per parameter: the value each trial ran at, with the calibrated value.
        let panels: Vec<Plot> = self
            .parameters
            .iter()
            .enumerate()
            .map(|(k, p)| {
                let unit = match Param::from_key(&p.name).map(Param::unit) {
                    Some("Pa") => Unit::Modulus,
                    Some("s") => Unit::Second,
                    _ => Unit::Number,
                };
                let tried: Vec<(f64, f64)> = seen
                    .iter()
                    .enumerate()
                    .map(|(i, s)| ((i + 1) as f64, s.x[k]))
                    .collect();
                let label = p.name.clone();
                let last = seen.len().max(1) as f64;
                Plot::new(
                    format!("Parameter trace: {}", p.name),
                    trial_axis(),
                    Axis::new(label, unit),
                )
                .with(Series::points("trial", tried))
                .with(Series::line(
                    "calibrated",
                    vec![(1.0, p.value), (last, p.value)],
                ))
            })
            .collect();
        write_panels(&dir.join("parameters.svg"), &panels)
    }

    /// The best trial's residual at every target point, with the ±1 tolerance band.
    fn plot_residuals(&self, dir: &Path, seen: &[Seen]) -> std::io::Result<()> {
        // The best trial's residual at every target point, with the ±1 tolerance band.
        let n = self.quantities.len() as f64;
        let residuals: Vec<(f64, f64)> = self
            .quantities
            .iter()
            .enumerate()
            .map(|(i, q)| ((i + 1) as f64, q.residual))
            .collect();
        let mut plot = Plot::new(
            "Residual per target point (best trial)",
            Axis::count("target point (see report.txt for names)"),
            Axis::new("residual, tolerances", Unit::Number),
        )
        .legend_lower_right()
        .with(Series::points("calibrated", residuals));
        if let Some(Ok(start)) = seen.first().map(|s| &s.result.residuals) {
            let start: Vec<(f64, f64)> = start
                .iter()
                .enumerate()
                .map(|(i, r)| ((i + 1) as f64, *r))
                .collect();
            plot = plot.with(Series::points("start", start));
        }
        plot.with(Series::line(
            "+1 tolerance",
            vec![(0.5, 1.0), (n + 0.5, 1.0)],
        ))
        .with(Series::line(
            "−1 tolerance",
            vec![(0.5, -1.0), (n + 0.5, -1.0)],
        ))
        .write_svg(&dir.join("residuals.svg"))
    }

    /// The best trial's curve of each test, over the measured specimens where there are.
    /// The target value of the quantity named `name`, if the fit had it.
    fn target_of(&self, name: &str) -> Option<f64> {
        self.quantities
            .iter()
            .find(|q| q.name == name)
            .map(|q| q.target)
    }

    fn plot_curves(&self, dir: &Path) -> std::io::Result<()> {
        let column = |cols: &[String], name: &str| cols.iter().position(|c| c == name);
        for (name, cols, rows) in &self.curves {
            let series = |x: usize, y: usize| -> Vec<(f64, f64)> {
                rows.iter().map(|r| (r[x], r[y])).collect()
            };
            if let (Some(x), Some(y)) = (column(cols, "strain"), column(cols, "stress_pa")) {
                let calibrated = series(x, y);
                let title = if self.specimen_curves.is_empty() {
                    "Tensile test: calibrated curve and target modulus"
                } else {
                    "Tensile test: calibrated curve over the measured specimens"
                };
                // The whole curve, and the elastic range and yield (0–1 % strain) where E and
                // ReL are judged, as a second panel.
                let panel = |title: &str, up_to: f64| {
                    let clip = |points: &[(f64, f64)]| -> Vec<(f64, f64)> {
                        points.iter().copied().filter(|p| p.0 <= up_to).collect()
                    };
                    let mut plot = Plot::new(
                        title,
                        Axis::new("strain (extensometer)", Unit::Strain),
                        Axis::new("engineering stress", Unit::Pascal),
                    );
                    for (file, points) in &self.specimen_curves {
                        let label = Path::new(file)
                            .file_stem()
                            .map_or(file.clone(), |s| s.to_string_lossy().into_owned());
                        plot = plot.with(Series::line(format!("measured {label}"), clip(points)));
                    }
                    let ours = clip(&calibrated);
                    let peak = ours.iter().map(|p| p.1).fold(0.0, f64::max);
                    plot = plot.with(Series::emphasis("calibrated", ours));
                    // The target's modulus as the line σ = E ε up to the calibrated peak.
                    if let Some(e) = self.target_modulus {
                        plot = plot.with(Series::reference(
                            format!("target E = {:.1} GPa", e * 1e-9),
                            vec![
                                (0.0, 0.0),
                                ((peak / e).min(up_to), e * (peak / e).min(up_to)),
                            ],
                        ));
                    }
                    plot
                };
                write_panels(
                    &dir.join(format!("{name}.svg")),
                    &[
                        panel(title, f64::INFINITY),
                        panel("Elastic range and yield (0–1 % strain)", 0.01),
                    ],
                )?;
            } else if let (Some(x), Some(y)) = (column(cols, "time_s"), column(cols, "height_m")) {
                Plot::new(
                    "Drop test: calibrated height of the lowest point",
                    Axis::new("time", Unit::Second),
                    Axis::new("height", Unit::Metre),
                )
                .with(Series::line("calibrated", series(x, y)))
                .write_svg(&dir.join(format!("{name}.svg")))?;
            } else if let (Some(axial), Some(lateral), Some(platen), Some(y)) = (
                column(cols, "axial_strain"),
                column(cols, "lateral_strain"),
                column(cols, "platen_strain"),
                column(cols, "stress_pa"),
            ) {
                // The layers and the core measure strain until the cylinder breaks apart;
                // past the peak only the platens' approach means anything.
                let peak = (0..rows.len())
                    .max_by(|&a, &b| rows[a][y].total_cmp(&rows[b][y]))
                    .map_or(0, |k| k + 1);
                let to_peak = |x: usize| -> Vec<(f64, f64)> {
                    rows[..peak].iter().map(|r| (r[x], r[y])).collect()
                };
                let mut plot = Plot::new(
                    "Uniaxial compression: calibrated curve against the target",
                    Axis::new("strain", Unit::Strain),
                    Axis::new("axial stress", Unit::Pascal),
                )
                .with(Series::line(
                    "calibrated, axial (layers), to the peak",
                    to_peak(axial),
                ))
                .with(Series::line(
                    "calibrated, lateral (core), to the peak",
                    to_peak(lateral),
                ))
                .with(Series::line(
                    "calibrated, platens' approach",
                    series(platen, y),
                ));
                // The target as the line σ = E ε up to its UCS.
                let (e, ucs) = (
                    self.target_of("compression.youngs_modulus_pa"),
                    self.target_of("compression.strength_pa"),
                );
                if let (Some(e), Some(ucs)) = (e, ucs) {
                    plot = plot.with(Series::line(
                        format!(
                            "target: E = {:.1} GPa up to UCS = {:.0} MPa",
                            e * 1e-9,
                            ucs * 1e-6
                        ),
                        vec![(0.0, 0.0), (ucs / e, ucs)],
                    ));
                }
                plot.write_svg(&dir.join(format!("{name}.svg")))?;
            } else if let (Some(x), Some(y)) = (
                column(cols, "platen_strain"),
                column(cols, "splitting_stress_pa"),
            ) {
                let calibrated = series(x, y);
                let end = calibrated.last().map_or(0.0, |p| p.0);
                let mut plot = Plot::new(
                    "Brazilian test: calibrated curve against the target",
                    Axis::new("platen strain (approach over diameter)", Unit::Strain),
                    Axis::new("splitting stress 2P/(π D t)", Unit::Pascal),
                )
                .with(Series::line("calibrated", calibrated));
                if let Some(bts) = self.target_of("brazilian.tensile_strength_pa") {
                    plot = plot.with(Series::line(
                        format!("target σ_t = {:.1} MPa", bts * 1e-6),
                        vec![(0.0, bts), (end, bts)],
                    ));
                }
                plot.write_svg(&dir.join(format!("{name}.svg")))?;
            } else if let (Some(x), Some(y)) = (
                column(cols, "shear_strain"),
                column(cols, "shear_stress_pa"),
            ) {
                Plot::new(
                    "Shear test: calibrated curve",
                    Axis::new("shear strain (layers)", Unit::Strain),
                    Axis::new("shear stress", Unit::Pascal),
                )
                .with(Series::line("calibrated", series(x, y)))
                .write_svg(&dir.join(format!("{name}.svg")))?;
            }
        }
        Ok(())
    }

    /// The rebound target and the calibrated values, against impact speed, time or bounce.
    fn plot_rebound(&self, dir: &Path) -> std::io::Result<()> {
        let rebound: Vec<&QuantityResult> = self
            .quantities
            .iter()
            .filter(|q| q.name.starts_with("rebound."))
            .collect();
        if !rebound.is_empty() {
            let apexes = rebound.iter().any(|q| q.name.starts_with("rebound.apex"));
            let heights = rebound
                .iter()
                .any(|q| q.name.starts_with("rebound.height@"));
            // Restitution residuals are named by impact speed, height-curve residuals by
            // time, apex residuals by bounce.
            let x_of = |i: usize, n: &str| -> f64 {
                n.split('@')
                    .nth(1)
                    .and_then(|s| s.trim_end_matches("m/s").trim_end_matches('s').parse().ok())
                    .unwrap_or((i + 1) as f64)
            };
            let pick = |f: fn(&QuantityResult) -> f64| -> Vec<(f64, f64)> {
                rebound
                    .iter()
                    .enumerate()
                    .map(|(i, q)| (x_of(i, &q.name), f(q)))
                    .collect()
            };
            let (x, y) = if apexes {
                (Axis::count("bounce"), Axis::new("apex height", Unit::Metre))
            } else if heights {
                (
                    Axis::new("time since release", Unit::Second),
                    Axis::new("height of the lowest point", Unit::Metre),
                )
            } else {
                (
                    Axis::new("impact speed", Unit::MetrePerSecond),
                    Axis::new("coefficient of restitution", Unit::Number),
                )
            };
            Plot::new("Rebound: target and calibrated", x, y)
                .with(Series::points("target", pick(|q| q.target)))
                .with(Series::points("calibrated", pick(|q| q.simulated)))
                .write_svg(&dir.join("rebound.svg"))?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_report_calls_a_yield_sharp_from_the_threshold_and_gives_the_specimens_range() {
        let line = |simulated: f64| {
            YieldSharpness {
                simulated,
                specimens: vec![Some(0.97), None, Some(0.93)],
            }
            .line()
        };
        let sharp = line(0.88);
        assert!(
            sharp.contains("0.88 E (the specimens' 0.93–0.97 E): sharp"),
            "{sharp}"
        );
        let gradual = line(0.84);
        assert!(gradual.contains(": gradual (below 0.85 E)"), "{gradual}");
        let alone = YieldSharpness {
            simulated: 0.9,
            specimens: vec![None],
        }
        .line();
        assert!(alone.ends_with("0.90 E: sharp (≥ 0.85 E)"), "{alone}");
    }

    #[test]
    fn the_report_says_when_a_tensile_curve_bends_below_yield() {
        use crate::experiment::properties::ModulusReference;
        // The steel calibration's best trial before E was taken below yield: a chord of
        // 204.5 GPa over 10–50 % of Rm on a bar whose initial modulus is 239.0 GPa.
        let old = ElasticRange {
            modulus_pa: 204.5e9,
            poisson_ratio: 0.314,
            initial_modulus_pa: 239.0e9,
            initial_poisson_ratio: 0.340,
            fit: None,
        };
        assert!(old.bends());
        assert!((old.excess() - (239.0 / 204.5 - 1.0)).abs() < 1e-12);
        let line = old.line();
        assert!(line.contains("initial modulus +16.9 % of E"), "{line}");
        assert!(
            line.contains("stored before E was taken below yield"),
            "{line}"
        );
        // Taken below yield, straight: initial modulus and the window's halves agree.
        let fit = ModulusFit {
            modulus_pa: 206e9,
            reference: ModulusReference::Rp02,
            reference_pa: 380e6,
            samples: (3, 40),
            r_squared: 0.99999,
            curvature: -0.01,
        };
        let straight = ElasticRange {
            modulus_pa: 206e9,
            initial_modulus_pa: 207e9,
            fit: Some(fit.clone()),
            ..old.clone()
        };
        assert!(!straight.bends());
        let line = straight.line();
        assert!(line.ends_with("straight up to yield"), "{line}");
        assert!(line.contains("10–40 % of Rp0.2 = 380.0 MPa"), "{line}");
        // A tangent that falls by 4 % across the window bends even with the initial
        // modulus close to E.
        let bent = ElasticRange {
            fit: Some(ModulusFit {
                curvature: -0.04,
                ..fit
            }),
            ..straight
        };
        assert!(bent.bends());
    }

    #[test]
    fn a_failed_difference_trial_marks_only_its_own_parameter() {
        use crate::calibration::optimise::Evaluated;
        let trial = |u: [f64; 3], ok: bool| Seen {
            u: u.to_vec(),
            x: u.to_vec(),
            result: Evaluated {
                residuals: if ok {
                    Ok(vec![0.5])
                } else {
                    Err("no break".into())
                },
            },
            trial_id: 0,
            reused: false,
        };
        let seen = vec![
            trial([0.0, 0.0, 0.0], false),
            trial([0.1, 0.2, 0.3], true),
            trial([0.1, 0.25, 0.3], false),
            trial([0.15, 0.2, 0.35], false),
            trial([0.1, 0.2, 0.33], true),
        ];
        // Best: the second. The third differs from it in the second coordinate only and
        // failed; the fourth differs in two; the fifth finished.
        assert_eq!(best(&seen), Some(1));
        assert_eq!(failed_differences(&seen, 1), vec![false, true, false]);
    }

    /// Three log-scaled parameters at the middle of their bounds, their report rows and the
    /// best trial there.
    fn three_parameters() -> (Space, Seen, Vec<ParameterResult>) {
        use super::super::param::{Param, Scale};
        use super::super::study::Parameter;
        use crate::calibration::optimise::Evaluated;
        let space = Space::new(vec![
            Parameter::bounded(Param::BondMicroModulus, 1e10, 1e12, Scale::Log),
            Parameter::bounded(Param::BondMaxStrain, 1e-4, 1e-2, Scale::Log),
            Parameter::bounded(Param::BondSearchRadius, 1.05, 1.6, Scale::Log),
        ]);
        let u = vec![0.0; 3];
        let x = space.to_physical(&u);
        let parameters = (0..3)
            .map(|k| ParameterResult {
                name: space.parameters[k].name.key().to_string(),
                value: x[k],
                start: x[k],
                std: None,
                ci95: None,
                identified: false,
                status: ParameterStatus::NotAssessed,
            })
            .collect();
        let best = Seen {
            u,
            x,
            result: Evaluated {
                residuals: Ok(vec![0.0, 0.0]),
            },
            trial_id: 0,
            reused: false,
        };
        (space, best, parameters)
    }

    #[test]
    fn fewer_quantities_than_parameters_leave_a_named_direction_without_intervals() {
        // Two quantities (E and Rm) and three parameters: E moves with the modulus and the
        // radius, Rm with the strain and the radius. A 2 × 3 Jacobian has a null direction,
        // which the thin SVD hid (2 singular values, "every parameter is identified").
        let (space, best, mut parameters) = three_parameters();
        let j = DMatrix::from_row_slice(2, 3, &[40.0, 0.0, 30.0, 0.0, 40.0, 30.0]);
        let a = assess(&j, &space, &best, &mut parameters, &[false; 3], &[false; 3]);
        assert_eq!(a.singular_values.len(), 3, "{:?}", a.singular_values);
        assert!(a.singular_values[2] < 1e-9 * a.singular_values[0]);
        assert_eq!(a.weak_directions.len(), 1);
        let names: Vec<&str> = a.weak_directions[0]
            .components
            .iter()
            .map(|(n, _)| n.as_str())
            .collect();
        assert_eq!(names.len(), 3, "all three take part: {names:?}");
        for p in &parameters {
            assert_eq!(p.status, ParameterStatus::NotIdentified, "{}", p.name);
            assert!(p.ci95.is_none(), "{}: no finite interval", p.name);
        }
        // With a third quantity on the radius alone every direction is seen.
        let (space, best, mut parameters) = three_parameters();
        let j = DMatrix::from_row_slice(3, 3, &[40.0, 0.0, 30.0, 0.0, 40.0, 30.0, 0.0, 0.0, 50.0]);
        let a = assess(&j, &space, &best, &mut parameters, &[false; 3], &[false; 3]);
        assert!(a.weak_directions.is_empty());
        assert!(parameters.iter().all(|p| p.identified), "{parameters:?}");
    }

    #[test]
    fn a_parameter_whose_interval_spans_more_than_a_factor_one_and_a_half_is_weak() {
        // The first column is small: the modulus's 95 % interval (σ_u = 0.2 over two decades
        // of bounds) reaches beyond 1.5 × its value, though it spans only a fifth of the
        // range, like the shipped steel study's volumetric ratio (a factor 3), which was
        // called identified.
        let (space, best, mut parameters) = three_parameters();
        let j = DMatrix::from_row_slice(3, 3, &[5.0, 0.0, 0.0, 0.0, 40.0, 0.0, 0.0, 0.0, 40.0]);
        let a = assess(&j, &space, &best, &mut parameters, &[false; 3], &[false; 3]);
        assert!(a.weak_directions.is_empty());
        assert_eq!(parameters[1].status, ParameterStatus::Identified);
        assert_eq!(parameters[0].status, ParameterStatus::Weak);
        let [lo, hi] = parameters[0]
            .ci95
            .expect("a weak parameter keeps its interval");
        let x = parameters[0].value;
        assert!(
            hi > IDENTIFIED_FACTOR * x && lo < x / IDENTIFIED_FACTOR,
            "{lo} {x} {hi}"
        );
        assert!(!parameters[0].identified);
    }

    #[test]
    fn a_lower_cost_trial_than_the_reported_one_is_named() {
        use crate::calibration::optimise::Evaluated;
        let trial = |cost: Option<f64>| Seen {
            u: vec![0.0],
            x: vec![0.0],
            result: Evaluated {
                residuals: cost
                    .map(|c| vec![c.sqrt()])
                    .ok_or_else(|| "failed".to_string()),
            },
            trial_id: 0,
            reused: false,
        };
        let seen = vec![
            trial(Some(4.0)),
            trial(None),
            trial(Some(1.0)),
            trial(Some(2.0)),
        ];
        // The optimiser ended at the fourth; the third cost less.
        assert_eq!(lower_cost(&seen, 3), Some(2));
        assert_eq!(lower_cost(&seen, 2), None);
    }

    #[test]
    fn strongly_correlated_pairs_are_named_strongest_first() {
        let names: Vec<String> = ["a", "b", "c"].map(String::from).to_vec();
        let c = vec![
            vec![1.0, -0.993, 0.909],
            vec![-0.993, 1.0, 0.96],
            vec![0.909, 0.96, 1.0],
        ];
        let pairs = correlated_pairs(&names, &c);
        let named: Vec<(&str, &str, f64)> = pairs
            .iter()
            .map(|p| (p.first.as_str(), p.second.as_str(), p.correlation))
            .collect();
        assert_eq!(named, vec![("a", "b", -0.993), ("b", "c", 0.96)]);
        // NaN (a parameter without a standard deviation) is never strong.
        let nan = vec![vec![1.0, f64::NAN], vec![f64::NAN, 1.0]];
        assert!(correlated_pairs(&names[..2], &nan).is_empty());
    }

    #[test]
    fn the_report_says_how_the_rock_specimens_failed_and_whether_the_ratio_is_reached() {
        use crate::experiment::brazilian::fit::BrazilianMetrics;
        use crate::experiment::compression::fit::CompressionMetrics;
        let target = super::super::target::Target::parse(
            r#"{"material":"granite","source":"s","density_kg_per_m3":2650,
                "compression":{"strength_pa":{"value":200e6,"tolerance":0.1}},
                "brazilian":{"tensile_strength_pa":{"value":9.3e6,"tolerance":0.1}}}"#,
            Path::new("granite.json"),
        )
        .unwrap();
        let metrics = |ucs: f64, bts: f64| super::super::objective::TrialMetrics {
            compression: Some(CompressionMetrics {
                strength_pa: Some(ucs),
                failure: Some("failed by axial splitting".into()),
                broken_share: Some(0.31),
                ..Default::default()
            }),
            brazilian: Some(BrazilianMetrics {
                tensile_strength_pa: Some(bts),
                failure: Some("split along its loaded diameter".into()),
                split_share: Some(0.55),
                ..Default::default()
            }),
            ..Default::default()
        };
        // 200/9.3 = 21.5: a ratio of 12 misses it by far more than the two tolerances.
        let lines = rock_failures(&metrics(120e6, 10e6), &target);
        assert_eq!(
            lines[0],
            "compression: the cylinder failed by axial splitting (31 % of its bonds broken)"
        );
        assert!(lines[1].starts_with("brazilian: the disc split along its loaded diameter (55 %"));
        assert!(
            lines[2].starts_with("UCS/BTS = 12.0 against the target's 21.5: not reached"),
            "{}",
            lines[2]
        );
        // Within the strengths' tolerances added (20 %) it is reached, and says no more.
        let lines = rock_failures(&metrics(190e6, 9.5e6), &target);
        assert_eq!(lines[2], "UCS/BTS = 20.0 against the target's 21.5");
    }
}
