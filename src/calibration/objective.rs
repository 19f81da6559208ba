//! The objective: one trial runs every experiment of the study at one parameter vector and
//! compares what it measures with the target, giving one residual per target quantity and
//! per point of a target curve: `r = w (sim − target) / scale`, with the target's tolerance
//! as the scale. Results stay typed here; the orchestrator turns them into JSON for the
//! store.

use super::specimens::SpecimenCurves;
use super::study::Study;
use super::target::{ObliqueQuantity, ObliqueTarget, Rebound, ReboundTarget, Target};
use crate::run::{
    evaluate, prepare, Curve, Evaluation, Experiment, ExperimentKind, Prepared, Property, RunError,
    DROP_GRAVITY,
};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;

/// The prepared experiments of a study and the target they are compared with.
#[derive(Debug)]
pub struct Objective {
    /// The study.
    pub study: Study,
    /// The target.
    pub target: Target,
    /// The target quantities the model cannot reach, found once: reported, not fitted.
    pub unreachable: Vec<super::target::Unreachable>,
    prepared: BTreeMap<ExperimentKind, Prepared>,
}

/// One residual: a target quantity, or one point of a target curve.
#[derive(Clone, Debug, PartialEq)]
pub struct Residual {
    /// Name, e.g. `tensile.youngs_modulus_pa` or `rebound.e@0.443m/s`.
    pub name: String,
    /// `w (sim − target) / scale` (dimensionless, in tolerances).
    pub value: f64,
    /// Target value of the quantity.
    pub target: f64,
    /// Simulated value of the quantity.
    pub simulated: f64,
}

/// What a tensile test measured in one trial (means over replicas).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TensileMetrics {
    /// Young's modulus from the extensometer, Pa.
    pub youngs_modulus_pa: Option<f64>,
    /// Its standard deviation over replicas, Pa.
    pub youngs_modulus_pa_std: Option<f64>,
    /// Young's modulus from the clamp path, Pa.
    pub youngs_modulus_clamp_pa: Option<f64>,
    /// Poisson's ratio.
    pub poisson_ratio: Option<f64>,
    /// Initial modulus (below the first yield), Pa.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub initial_modulus_pa: Option<f64>,
    /// Poisson's ratio below the first yield.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub initial_poisson_ratio: Option<f64>,
    /// Tensile strength, Pa.
    pub tensile_strength_pa: Option<f64>,
    /// Extensometer strain at the peak.
    pub strain_at_peak: Option<f64>,
    /// Strain at break.
    pub strain_at_break: Option<f64>,
    /// 0.2 % offset yield strength, Pa.
    pub rp02_pa: Option<f64>,
    /// Upper yield strength ReH, Pa.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub upper_yield_pa: Option<f64>,
    /// Lower yield strength ReL (Rp0.2 without a yield point), Pa.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lower_yield_pa: Option<f64>,
    /// Plastic extension at maximum force Ag.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub uniform_elongation: Option<f64>,
    /// Reduction of area Z.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reduction_of_area: Option<f64>,
    /// Share of the target's band strains at which the first replica's curve lies inside
    /// the specimens' band widened by its tolerance (None: the target has no specimens).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub band_share: Option<f64>,
    /// Largest relative difference of the force sensors at the peak.
    pub sensor_disagreement: Option<f64>,
    /// Whether the first replica's sensors agreed within 2 %.
    pub quasi_static: Option<bool>,
    /// Spheres, bonds, steps.
    #[serde(flatten)]
    pub sizes: SizeMetrics,
}

/// What a drop test measured in one trial.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DropMetrics {
    /// Restitution of each bounce.
    pub restitution: Vec<f64>,
    /// Impact speed of each bounce, m/s.
    pub impact_speeds_m_per_s: Vec<f64>,
    /// Apex height after each bounce, m.
    pub apex_heights_m: Vec<f64>,
    /// Drop height, m.
    pub drop_height_m: Option<f64>,
    /// Spheres, bonds, steps.
    #[serde(flatten)]
    pub sizes: SizeMetrics,
}

/// What a shear test measured in one trial (means over replicas).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ShearMetrics {
    /// Shear modulus from the layer strain, Pa.
    pub shear_modulus_pa: Option<f64>,
    /// Its standard deviation over replicas, Pa.
    pub shear_modulus_pa_std: Option<f64>,
    /// Shear modulus from the clamp path, Pa.
    pub shear_modulus_clamp_pa: Option<f64>,
    /// Peak shear stress, Pa.
    pub shear_strength_pa: Option<f64>,
    /// Layer strain at the peak.
    pub strain_at_peak: Option<f64>,
    /// Spheres, bonds, steps.
    #[serde(flatten)]
    pub sizes: SizeMetrics,
}

/// The size of a trial's run of one experiment.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SizeMetrics {
    /// Spheres of the first replica.
    pub particles: Option<usize>,
    /// Bonds of the first replica.
    pub bonds: Option<usize>,
    /// Steps of all replicas.
    pub steps: Option<u64>,
}

/// Everything one trial measured, per experiment; its JSON is the trial's stored metrics.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TrialMetrics {
    /// The tensile test, when the study ran one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tensile: Option<TensileMetrics>,
    /// The drop test, when the study ran one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub drop: Option<DropMetrics>,
    /// The shear test, when the study ran one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shear: Option<ShearMetrics>,
    /// The oblique impacts, when the study ran them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub oblique: Option<ObliqueMetrics>,
}

/// What the oblique impacts measured in one trial, angle by angle (means over replicas).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ObliqueMetrics {
    /// Impact angles from the normal, degrees.
    pub angles_deg: Vec<f64>,
    /// Normal restitution at each angle.
    pub normal_restitution: Vec<f64>,
    /// Tangential restitution at each angle.
    pub tangential_restitution: Vec<f64>,
    /// Rebound angle at each angle, degrees.
    pub rebound_angle_deg: Vec<f64>,
    /// Spin at each angle, rad/s.
    pub spin_rad_per_s: Vec<f64>,
    /// Spheres, bonds, steps.
    #[serde(flatten)]
    pub sizes: SizeMetrics,
}

impl ObliqueMetrics {
    /// The simulated series of a target quantity.
    pub fn series(&self, q: ObliqueQuantity) -> &[f64] {
        match q {
            ObliqueQuantity::TangentialRestitution => &self.tangential_restitution,
            ObliqueQuantity::ReboundAngle => &self.rebound_angle_deg,
            ObliqueQuantity::Spin => &self.spin_rad_per_s,
        }
    }
}

fn oblique_metrics(eval: &Evaluation) -> ObliqueMetrics {
    ObliqueMetrics {
        angles_deg: eval.oblique_series(|o| &o.angles_deg),
        normal_restitution: eval.oblique_series(|o| &o.normal_restitution),
        tangential_restitution: eval.oblique_series(|o| &o.tangential_restitution),
        rebound_angle_deg: eval.oblique_series(|o| &o.rebound_angle_deg),
        spin_rad_per_s: eval.oblique_series(|o| &o.spin_rad_per_s),
        sizes: size_metrics(eval),
    }
}

/// One residual per fitted point of every oblique-impact curve: the simulated value at the
/// point's angle (the experiment runs at every target angle) against the measured one.
pub fn oblique_residuals(
    target: &ObliqueTarget,
    m: &ObliqueMetrics,
    out: &mut Vec<Residual>,
) -> Result<(), String> {
    for (q, curve) in target.curves() {
        if curve.weight == 0.0 {
            continue;
        }
        for &[angle, value] in curve.points.iter().filter(|p| p[0] >= curve.fit_from_deg) {
            let sim = m
                .angles_deg
                .iter()
                .position(|a| *a == angle)
                .and_then(|k| m.series(q).get(k).copied())
                .filter(|v| v.is_finite())
                .ok_or_else(|| format!("oblique: no {} at {angle}°", q.key()))?;
            let scale = if curve.relative {
                curve.tolerance * value.abs()
            } else {
                curve.tolerance
            };
            out.push(Residual {
                name: format!("oblique.{}@{angle}°", q.key()),
                value: curve.weight * (sim - value) / scale,
                target: value,
                simulated: sim,
            });
        }
    }
    Ok(())
}

/// Engineering stress of a tensile curve (columns `strain` and `stress_pa`) at extensometer
/// strain `e`: linear between samples at its first crossing; None when the bar broke before
/// reaching it (NaN without those columns).
fn curve_stress_at(curve: &Curve, e: f64) -> Option<f64> {
    let col = |name: &str| curve.columns.iter().position(|c| c == name);
    let (Some(x), Some(y)) = (col("strain"), col("stress_pa")) else {
        return Some(f64::NAN);
    };
    crate::experiment::properties::at_first_crossing(curve.rows.iter().map(|r| (r[x], r[y])), e)
}

/// One residual per band strain of the measured specimens: the simulated stress there
/// against the specimens' mean, over the band's half width plus the tolerance (so 1 at the
/// widened band's edge). Returns the share of the strains inside the widened band.
///
/// A strain the bar did not reach before it broke counts as outside the band, and its
/// residual is 0: where the bar breaks is the elongation's residual (A) to fit. Otherwise
/// such a point would add a constant `mean / allowance` that no small change of the
/// parameters moves (17 tolerances on the steel target's last strain), and a jump of that
/// size where the fracture crosses it.
pub fn band_residuals(curves: &SpecimenCurves, curve: &Curve, out: &mut Vec<Residual>) -> f64 {
    let band = curves.band();
    let mut inside = 0usize;
    for (&e, &(mean, half)) in curves.strains.iter().zip(&band) {
        let reached = curve_stress_at(curve, e);
        let sim = reached.unwrap_or(0.0);
        let allowance = half + curves.tolerance * mean.abs();
        let off = (sim - mean) / allowance;
        inside += (reached.is_some() && off.abs() <= 1.0) as usize;
        if curves.weight > 0.0 {
            out.push(Residual {
                name: format!("tensile.stress_pa@{e}"),
                value: if reached.is_some() {
                    curves.weight * off
                } else {
                    0.0
                },
                target: mean,
                simulated: sim,
            });
        }
    }
    inside as f64 / curves.strains.len() as f64
}

/// What one trial measured and how far it is from the target.
#[derive(Clone, Debug)]
pub struct TrialResult {
    /// Measured quantities per experiment.
    pub metrics: TrialMetrics,
    /// Residuals, in order.
    pub residuals: Vec<Residual>,
    /// Sum of squared residuals.
    pub cost: f64,
    /// The first replica's curve of each experiment.
    pub curves: Vec<(ExperimentKind, Curve)>,
}

impl TrialResult {
    /// The residual values, in order.
    pub fn values(&self) -> Vec<f64> {
        self.residuals.iter().map(|r| r.value).collect()
    }
}

/// Linear interpolation of `y(x)` through points sorted by `x`; constant beyond the ends.
fn interpolate(points: &[(f64, f64)], x: f64) -> f64 {
    match points {
        [] => f64::NAN,
        [only] => only.1,
        _ => {
            if x <= points[0].0 {
                return points[0].1;
            }
            for w in points.windows(2) {
                if x <= w[1].0 {
                    let t = (x - w[0].0) / (w[1].0 - w[0].0);
                    return w[0].1 + t * (w[1].1 - w[0].1);
                }
            }
            points[points.len() - 1].1
        }
    }
}

impl Objective {
    /// The weight the target gives the residual named `name` (as the residual functions
    /// name them), so that a residual can be read back in tolerances: its value over this.
    pub fn residual_weight(&self, name: &str) -> f64 {
        let t = &self.target;
        if name.starts_with("tensile.stress_pa@") {
            let curves = t.tensile.as_ref().and_then(|x| x.specimens.as_ref());
            return curves.map_or(1.0, |c| c.weight);
        }
        if name.starts_with("rebound.") {
            return t.rebound.as_ref().map_or(1.0, |r| r.weight);
        }
        if let Some(rest) = name.strip_prefix("oblique.") {
            let key = rest.split('@').next().unwrap_or(rest);
            return t.oblique.as_ref().map_or(1.0, |o| {
                o.curves()
                    .into_iter()
                    .find(|(q, _)| q.key() == key)
                    .map_or(1.0, |(_, c)| c.weight)
            });
        }
        t.quantities()
            .iter()
            .find(|(p, _)| format!("{}.{}", p.experiment(), p.key()) == name)
            .map_or(1.0, |(_, q)| q.weight)
    }

    /// Pack and cut the specimens of every experiment (once for the whole study). The drop
    /// height and bounce count follow the target's rebound data.
    pub fn prepare(
        study: Study,
        target: Target,
        study_path: &Path,
        pool: &rayon::ThreadPool,
    ) -> Result<Self, RunError> {
        let many_body = study
            .parameters
            .iter()
            .any(|p| p.name == super::param::Param::BondVolumetricRatio)
            || study
                .experiments
                .get(&ExperimentKind::Tensile)
                .is_some_and(|c| c.bond.volumetric_ratio > 0.0);
        let mut prepared = BTreeMap::new();
        for (kind, cfg) in &study.experiments {
            let mut cfg = cfg.clone();
            if let (Experiment::Drop(d), Some(rebound)) = (&mut cfg.experiment, &target.rebound) {
                match rebound.form() {
                    Rebound::Curve(points) => {
                        // One drop per point, from the height that gives its impact speed:
                        // successive bounces of one drop span only a few per cent in speed.
                        d.heights_mm = points
                            .iter()
                            .map(|p| drop_height_mm(p.impact_speed_m_per_s))
                            .collect();
                        d.height_mm = 0.0;
                        d.bounces = 1;
                    }
                    Rebound::Apexes(h0, apexes) => {
                        d.heights_mm.clear();
                        d.height_mm = h0 * 1e3;
                        d.bounces = apexes.len();
                    }
                    Rebound::HeightCurve(h0, samples) => {
                        d.heights_mm.clear();
                        d.height_mm = h0 * 1e3;
                        // As many bounces as fit: the drop runs a little past the last
                        // sample, so that every sample lies inside the simulated curve.
                        d.bounces = crate::run::file::MAX_BOUNCES;
                        let last = samples[samples.len() - 1][0];
                        d.until_s = Some(1.02 * last + 1e-3);
                    }
                    Rebound::Constant(_) => {}
                }
            }
            // The impacts run at the target's speed and at every angle it has data for.
            if let (Experiment::Oblique(o), Some(t)) = (&mut cfg.experiment, &target.oblique) {
                o.speed_m_per_s = t.speed_m_per_s;
                o.angles_deg = t.angles();
            }
            prepared.insert(*kind, prepare(cfg, study_path, pool)?);
        }
        Ok(Self {
            study,
            unreachable: target.unreachable(many_body),
            target,
            prepared,
        })
    }

    /// Parameter keys, in order.
    pub fn names(&self) -> Vec<String> {
        self.study
            .parameters
            .iter()
            .map(|p| p.name.key().to_string())
            .collect()
    }

    /// The start vector: given starts, else analytic estimates from the target (the thesis,
    /// Aidi 2009, §5.1: the micro-modulus is E itself for k = E A / l; the contact damping
    /// ratio from the restitution of a linear spring-dashpot carrying the whole body on one
    /// sphere's damping), else the value in the first experiment the parameter is set in.
    pub fn start(&self) -> Vec<f64> {
        use super::param::Param;
        let tensile = self.target.tensile.as_ref();
        self.study
            .parameters
            .iter()
            .map(|p| {
                let estimate = match p.name {
                    Param::BondMicroModulus => tensile
                        .and_then(|t| t.youngs_modulus_pa.as_ref())
                        .map(|q| q.value),
                    Param::ContactDampingRatio => self.target_restitution().map(|e| {
                        let l = e.ln();
                        let body = -l / (std::f64::consts::PI.powi(2) + l * l).sqrt();
                        // The floor damps through the sphere that touches it: γ = 2ζ√(k m),
                        // while the body bounces with its whole mass M, so the body's damping
                        // ratio is ζ √(m / M) ≈ ζ / √N for N equal spheres.
                        let spheres = self
                            .prepared
                            .get(&ExperimentKind::Drop)
                            .map_or(1, |d| d.bodies[0].len());
                        body * (spheres as f64).sqrt()
                    }),
                    Param::BondMaxStrain => tensile.and_then(|t| {
                        Some(
                            t.tensile_strength_pa.as_ref()?.value
                                / t.youngs_modulus_pa.as_ref()?.value,
                        )
                    }),
                    _ => None,
                };
                let in_file = || {
                    self.study
                        .experiments
                        .iter()
                        .find(|(kind, _)| p.applies_to(**kind))
                        .and_then(|(_, cfg)| p.name.read(cfg))
                };
                let v = p
                    .start
                    .or(estimate.filter(|v| v.is_finite()))
                    .or_else(in_file)
                    .unwrap_or(0.5 * (p.min + p.max));
                strictly_inside(v, p)
            })
            .collect()
    }

    /// A representative target restitution (the mean of the given values).
    fn target_restitution(&self) -> Option<f64> {
        let r = self.target.rebound.as_ref()?;
        Some(match r.form() {
            Rebound::Constant(e) => e,
            Rebound::Curve(points) => {
                points.iter().map(|p| p.restitution).sum::<f64>() / points.len() as f64
            }
            Rebound::Apexes(h0, apexes) => {
                (apexes[apexes.len() - 1] / h0).powf(0.5 / apexes.len() as f64)
            }
            // The first rebound's apex: the highest sample after the curve first rises.
            Rebound::HeightCurve(h0, samples) => {
                (super::target::first_rebound_apex(samples)? / h0).sqrt()
            }
        })
        // The damping estimate needs 0 < e < 1; a target that gives no such mean gives no
        // estimate, and the start comes from the study instead.
        .filter(|e| *e > 0.0 && *e < 1.0)
    }

    /// The prepared experiment with the trial's parameters set where they apply.
    fn with_params(&self, prep: &Prepared, x: &[f64]) -> Prepared {
        let mut p = prep.clone();
        for (param, v) in self.study.parameters.iter().zip(x) {
            if param.applies_to(p.cfg.kind()) {
                param.name.apply(&mut p.cfg, *v);
            }
        }
        p
    }

    /// Run one trial at physical parameters `x` on `pool` from async code: the simulation
    /// runs on the pool, not on the runtime, and a panic in it is a failed trial.
    pub async fn run_on(
        self: &Arc<Self>,
        x: &[f64],
        pool: &Arc<rayon::ThreadPool>,
    ) -> Result<TrialResult, String> {
        let (tx, rx) = tokio::sync::oneshot::channel();
        let (objective, on, x) = (Arc::clone(self), Arc::clone(pool), x.to_vec());
        pool.spawn(move || {
            let r =
                std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| objective.run(&x, &on)));
            let _ = tx.send(r);
        });
        match rx.await.map_err(|e| e.to_string())? {
            Ok(r) => r,
            Err(panic) => Err(format!(
                "the simulation panicked: {}",
                super::panic_text(panic.as_ref())
            )),
        }
    }

    /// Run one trial at physical parameters `x` on `pool`.
    pub fn run(&self, x: &[f64], pool: &Arc<rayon::ThreadPool>) -> Result<TrialResult, String> {
        let mut metrics = TrialMetrics::default();
        let mut residuals = Vec::new();
        let mut curves = Vec::new();
        for (kind, prep) in &self.prepared {
            let eval = evaluate(&self.with_params(prep, x), pool, None);
            if let Some(e) = eval.failure {
                return Err(format!("{kind}: {e}"));
            }
            self.scalar_residuals(*kind, &eval, &mut residuals)?;
            match kind {
                ExperimentKind::Tensile => {
                    let mut m = tensile_metrics(&eval);
                    let specimens = self
                        .target
                        .tensile
                        .as_ref()
                        .and_then(|t| t.specimens.as_ref());
                    if let (Some(curves), Some(r)) = (specimens, eval.replicas.first()) {
                        m.band_share = Some(band_residuals(curves, &r.curve, &mut residuals));
                    }
                    metrics.tensile = Some(m);
                }
                ExperimentKind::Shear => metrics.shear = Some(shear_metrics(&eval)),
                ExperimentKind::Oblique => {
                    let m = oblique_metrics(&eval);
                    if let Some(o) = &self.target.oblique {
                        oblique_residuals(o, &m, &mut residuals)?;
                    }
                    metrics.oblique = Some(m);
                }
                ExperimentKind::Drop => {
                    let m = drop_metrics(&eval);
                    if let Some(rebound) = &self.target.rebound {
                        let wanted = match &prep.cfg.experiment {
                            Experiment::Drop(d) => d.bounces,
                            _ => 1,
                        };
                        let curve = eval.replicas.first().map(|r| &r.curve);
                        rebound_residuals(rebound, &m, wanted, curve, &mut residuals)?;
                    }
                    metrics.drop = Some(m);
                }
            }
            if let Some(r) = eval.replicas.first() {
                curves.push((*kind, r.curve.clone()));
            }
        }
        if residuals.iter().any(|r| !r.value.is_finite()) {
            return Err("a residual is not finite".into());
        }
        let cost = residuals.iter().map(|r| r.value * r.value).sum();
        Ok(TrialResult {
            metrics,
            residuals,
            cost,
            curves,
        })
    }

    /// One residual per fitted scalar target quantity that experiments of `kind` measure,
    /// relative to the target value.
    fn scalar_residuals(
        &self,
        kind: ExperimentKind,
        eval: &Evaluation,
        out: &mut Vec<Residual>,
    ) -> Result<(), String> {
        for (property, q) in self.target.quantities() {
            let name = format!("{kind}.{}", property.key());
            if property.experiment() != kind
                || q.weight == 0.0
                || self.unreachable.iter().any(|u| u.name == name)
            {
                continue;
            }
            let Some(sim) = eval.property(property).0 else {
                return Err(format!(
                    "{kind}: the test gave no {} ({})",
                    property.key(),
                    missing_hint(kind, property, eval)
                ));
            };
            out.push(Residual {
                name,
                value: q.weight * (sim - q.value) / (q.tolerance * q.value.abs()),
                target: q.value,
                simulated: sim,
            });
        }
        Ok(())
    }
}

/// The drop height of the lowest point, mm, at which a body falling from rest meets the
/// floor at `speed` m/s.
fn drop_height_mm(speed: f64) -> f64 {
    speed * speed / (2.0 * DROP_GRAVITY) * 1e3
}

/// `v` moved strictly inside the bounds of `p`, by a thousandth of the range measured on the
/// parameter's own scale (for a log-scaled one, a thousandth of the decades).
fn strictly_inside(v: f64, p: &super::study::Parameter) -> f64 {
    use super::param::Scale;
    match p.scale.unwrap_or(p.name.default_scale()) {
        Scale::Log => {
            let (lo, hi) = (p.min.ln(), p.max.ln());
            let margin = 1e-3 * (hi - lo);
            v.clamp((lo + margin).exp(), (hi - margin).exp())
        }
        Scale::Linear => {
            let margin = 1e-3 * (p.max - p.min);
            v.clamp(p.min + margin, p.max - margin)
        }
    }
}

/// Why a test gave no value for a target quantity, or what to do about it. A tensile bar
/// that broke outside the extensometer's marks has no A or Z, and the hint says where.
fn missing_hint(kind: ExperimentKind, property: Property, eval: &Evaluation) -> String {
    let outside_gauge = || {
        eval.replicas.iter().find_map(|r| match &r.measured {
            crate::run::Measured::Tensile(t) if t.properties.fracture_in_gauge == Some(false) => {
                t.properties.fracture_position_m
            }
            _ => None,
        })
    };
    if matches!(
        property,
        Property::StrainAtBreak | Property::ReductionOfArea
    ) {
        if let Some(z) = outside_gauge() {
            return format!(
                "the bar broke outside the extensometer's marks, {:.1} mm from its centre, so \
                 it has no A or Z",
                z.abs() * 1e3
            );
        }
    }
    match kind {
        ExperimentKind::Tensile => "did the bar break? raise tensile.max_strain",
        ExperimentKind::Shear => "did the block reach a peak? raise shear.max_strain",
        ExperimentKind::Drop => "did the body bounce?",
        ExperimentKind::Oblique => "did the sphere rebound?",
    }
    .to_string()
}

fn size_metrics(eval: &Evaluation) -> SizeMetrics {
    let s = eval.sizes();
    SizeMetrics {
        particles: s.particles,
        bonds: s.bonds,
        steps: Some(s.steps),
    }
}

fn tensile_metrics(eval: &Evaluation) -> TensileMetrics {
    let mean = |p| eval.property(p).0;
    let quasi_static = eval.replicas.first().and_then(|r| match &r.measured {
        crate::run::Measured::Tensile(t) => Some(t.properties.quasi_static),
        _ => None,
    });
    TensileMetrics {
        youngs_modulus_pa: mean(Property::YoungsModulus),
        youngs_modulus_pa_std: eval.property(Property::YoungsModulus).1,
        youngs_modulus_clamp_pa: mean(Property::YoungsModulusClamp),
        poisson_ratio: mean(Property::PoissonRatio),
        initial_modulus_pa: mean(Property::InitialModulus),
        initial_poisson_ratio: mean(Property::InitialPoissonRatio),
        tensile_strength_pa: mean(Property::TensileStrength),
        strain_at_peak: mean(Property::StrainAtPeak),
        strain_at_break: mean(Property::StrainAtBreak),
        rp02_pa: mean(Property::Rp02),
        upper_yield_pa: mean(Property::UpperYield),
        lower_yield_pa: mean(Property::LowerYield),
        uniform_elongation: mean(Property::UniformElongation),
        reduction_of_area: mean(Property::ReductionOfArea),
        band_share: None,
        sensor_disagreement: mean(Property::SensorDisagreement),
        quasi_static,
        sizes: size_metrics(eval),
    }
}

fn shear_metrics(eval: &Evaluation) -> ShearMetrics {
    let mean = |p| eval.property(p).0;
    ShearMetrics {
        shear_modulus_pa: mean(Property::ShearModulus),
        shear_modulus_pa_std: eval.property(Property::ShearModulus).1,
        shear_modulus_clamp_pa: mean(Property::ShearModulusClamp),
        shear_strength_pa: mean(Property::ShearStrength),
        strain_at_peak: mean(Property::ShearStrainAtPeak),
        sizes: size_metrics(eval),
    }
}

fn drop_metrics(eval: &Evaluation) -> DropMetrics {
    let drop_height_m = {
        let heights: Vec<Option<f64>> = eval
            .drops()
            .iter()
            .map(|d| Some(d.drop_height_m).filter(|h| h.is_finite()))
            .collect();
        crate::run::measured::over_replicas(&heights).0
    };
    DropMetrics {
        restitution: eval.drop_series(|d| &d.restitution),
        impact_speeds_m_per_s: eval.drop_series(|d| &d.impact_speeds_m_per_s),
        apex_heights_m: eval.drop_series(|d| &d.apex_heights_m),
        drop_height_m,
        sizes: size_metrics(eval),
    }
}

/// The rebound residuals of a drop test that recorded `wanted` bounces and the height
/// `curve` (time s, height m), in the target's form.
fn rebound_residuals(
    rb: &ReboundTarget,
    m: &DropMetrics,
    wanted: usize,
    curve: Option<&crate::run::Curve>,
    out: &mut Vec<Residual>,
) -> Result<(), String> {
    let (e, v, apex) = (&m.restitution, &m.impact_speeds_m_per_s, &m.apex_heights_m);
    // A height curve is read at its sample times, whatever the bounces.
    let by_time = matches!(rb.form(), Rebound::HeightCurve(..));
    if !by_time && e.len() < wanted {
        return Err(format!(
            "drop: {} of {wanted} bounces recorded (the body came to rest?)",
            e.len()
        ));
    }
    let w = rb.weight;
    match rb.form() {
        Rebound::Constant(target) => {
            for (i, ei) in e.iter().enumerate() {
                out.push(Residual {
                    name: format!("rebound.e[{}]@{:.3}m/s", i + 1, v[i]),
                    value: w * (ei - target) / rb.tolerance,
                    target,
                    simulated: *ei,
                });
            }
        }
        Rebound::Curve(points) => {
            let mut sim: Vec<(f64, f64)> = v.iter().copied().zip(e.iter().copied()).collect();
            sim.sort_by(|a, b| a.0.total_cmp(&b.0));
            for p in points {
                let es = interpolate(&sim, p.impact_speed_m_per_s);
                out.push(Residual {
                    name: format!("rebound.e@{:.3}m/s", p.impact_speed_m_per_s),
                    value: w * (es - p.restitution) / rb.tolerance,
                    target: p.restitution,
                    simulated: es,
                });
            }
        }
        Rebound::HeightCurve(h0, samples) => {
            height_curve_residuals(rb, h0, samples, curve, out)?;
        }
        Rebound::Apexes(_, target) => {
            for (i, (hs, ht)) in apex.iter().zip(target).enumerate() {
                out.push(Residual {
                    name: format!("rebound.apex[{}]", i + 1),
                    value: w * (hs - ht) / (rb.tolerance * ht),
                    target: *ht,
                    simulated: *hs,
                });
            }
        }
    }
    Ok(())
}

/// Residuals of a height curve: the simulated height of the lowest point (`curve`: time s,
/// height m), interpolated at each sample's time since the release, against the sample,
/// in units of the tolerance times the drop height `h0`.
fn height_curve_residuals(
    rb: &ReboundTarget,
    h0: f64,
    samples: &[[f64; 2]],
    curve: Option<&crate::run::Curve>,
    out: &mut Vec<Residual>,
) -> Result<(), String> {
    let rows = curve.map_or(&[][..], |c| &c.rows[..]);
    let Some(t0) = rows.first().map(|r| r[0]) else {
        return Err("drop: no height curve recorded".into());
    };
    let sim: Vec<(f64, f64)> = rows.iter().map(|r| (r[0] - t0, r[1])).collect();
    let end = sim[sim.len() - 1].0;
    for &[t, h] in samples {
        if t > end {
            return Err(format!(
                "drop: the height curve ends at {end:.4} s, before the sample at {t} s"
            ));
        }
        let hs = interpolate(&sim, t);
        out.push(Residual {
            name: format!("rebound.height@{t:.4}s"),
            value: rb.weight * (hs - h) / (rb.tolerance * h0),
            target: h,
            simulated: hs,
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::interpolate;

    #[test]
    fn band_points_past_the_simulated_fracture_are_outside_and_leave_the_fit_to_a() {
        use crate::calibration::specimens::{Specimen, SpecimenColumns, SpecimenCurves};
        use crate::run::Curve;
        // Two specimens of a linear-hardening metal, 400 and 440 MPa at 1 % strain.
        let specimen = |scale: f64| Specimen {
            strain: vec![0.0, 0.01, 0.2],
            stress: vec![0.0, 400e6 * scale, 600e6 * scale],
            ..Specimen::default()
        };
        let curves = SpecimenCurves {
            source: "test".into(),
            files: vec![],
            columns: SpecimenColumns {
                strain: String::new(),
                load: String::new(),
                load_unit_n: 1.0,
                diameter_mm: String::new(),
                gauge_length_mm: String::new(),
                final_length_mm: None,
                final_diameter_mm: None,
            },
            strains: vec![0.01, 0.1, 0.19],
            tolerance: 0.05,
            weight: 1.0,
            specimens: vec![specimen(1.0), specimen(1.1)],
        };
        // A bar on the band's mean curve that breaks at `fracture`.
        let bar = |fracture: f64| {
            let mean = |e: f64| 1.05 * (400e6 + (e - 0.01) / 0.19 * 200e6);
            Curve {
                columns: vec!["strain".into(), "stress_pa".into()],
                rows: vec![
                    vec![0.0, 0.0],
                    vec![0.01, mean(0.01)],
                    vec![fracture, mean(fracture)],
                    vec![fracture + 1e-4, 0.0],
                ],
                title: String::new(),
                axes: (String::new(), String::new()),
                series: vec![],
            }
        };
        let run = |fracture: f64| {
            let mut out = Vec::new();
            let share = super::band_residuals(&curves, &bar(fracture), &mut out);
            (share, out)
        };
        let (share, whole) = run(0.195);
        assert_eq!(share, 1.0);
        assert!(whole.iter().all(|r| r.value.abs() < 1e-9), "{whole:?}");
        for fracture in [0.15, 0.18] {
            let (share, broken) = run(fracture);
            assert!((share - 2.0 / 3.0).abs() < 1e-15, "{share}");
            assert_eq!(broken[2].value, 0.0);
            assert_eq!(broken[2].simulated, 0.0);
            assert!(broken[1].value.abs() < 1e-9);
        }
    }

    #[test]
    fn start_values_keep_their_margin_on_the_parameters_scale() {
        use crate::calibration::param::{Param, Scale};
        use crate::calibration::study::Parameter;
        let p = Parameter::bounded;
        // Rm / E of a steel (288 MPa / 210 GPa) lies near the lower bound of a strain limit
        // spanning 1e-4 … 0.05: a margin of a thousandth of the decades leaves it alone,
        // where a linear one moved it to 1.5e-4.
        let strain = p(Param::BondMaxStrain, 1e-4, 0.05, Scale::Log);
        let v = 288e6 / 210e9;
        assert_eq!(super::strictly_inside(v, &strain), v);
        let lowest = super::strictly_inside(1e-4, &strain);
        assert!(lowest > 1e-4 && lowest < 1.01e-4, "{lowest}");
        let friction = p(Param::ContactFriction, 0.0, 1.0, Scale::Linear);
        assert_eq!(super::strictly_inside(1.0, &friction), 0.999);
        assert_eq!(super::strictly_inside(0.5, &friction), 0.5);
    }

    #[test]
    fn interpolation_is_linear_and_flat_beyond_the_ends() {
        let pts = [(1.0, 0.9), (2.0, 0.8)];
        assert!((interpolate(&pts, 1.5) - 0.85).abs() < 1e-15);
        assert_eq!(interpolate(&pts, 0.5), 0.9);
        assert_eq!(interpolate(&pts, 3.0), 0.8);
    }
}
