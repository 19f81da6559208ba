//! The objective: one trial runs every experiment of the study at one parameter vector and
//! compares what it measures with the target, giving one residual per target quantity and
//! per point of a target curve: `r = w (sim − target) / scale`, with the target's tolerance
//! as the scale. Results stay typed here; the orchestrator turns them into JSON for the
//! store.

use super::study::Study;
use super::target::{Rebound, Target};
use crate::experiment::fit::{Metrics, TrialRun};
use crate::run::{evaluate, prepare, Curve, Evaluation, ExperimentKind, Prepared, RunError};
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

pub use crate::experiment::brazilian::fit::BrazilianMetrics;
pub use crate::experiment::compression::fit::CompressionMetrics;
pub use crate::experiment::drop::fit::DropMetrics;
pub use crate::experiment::fit::{Residual, SizeMetrics};
pub use crate::experiment::oblique::fit::{oblique_residuals, ObliqueMetrics};
pub use crate::experiment::shear::fit::ShearMetrics;
pub use crate::experiment::tensile::fit::{band_residuals, TensileMetrics};

/// Everything one trial measured, per experiment; its JSON is the trial's stored metrics
/// (one key per test, each written only when the study ran it).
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
    /// The compression test, when the study ran one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub compression: Option<CompressionMetrics>,
    /// The Brazilian test, when the study ran one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub brazilian: Option<BrazilianMetrics>,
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

impl TrialMetrics {
    /// Keep one test's metrics (replacing any it held).
    pub fn insert(&mut self, metrics: Metrics) {
        match metrics {
            Metrics::Tensile(m) => self.tensile = Some(m),
            Metrics::Drop(m) => self.drop = Some(m),
            Metrics::Shear(m) => self.shear = Some(m),
            Metrics::Oblique(m) => self.oblique = Some(m),
            Metrics::Compression(m) => self.compression = Some(m),
            Metrics::Brazilian(m) => self.brazilian = Some(m),
        }
    }

    /// The metrics of one test, when the trial ran it.
    pub fn get(&self, kind: ExperimentKind) -> Option<Metrics> {
        match kind {
            ExperimentKind::Tensile => self.tensile.clone().map(Metrics::Tensile),
            ExperimentKind::Drop => self.drop.clone().map(Metrics::Drop),
            ExperimentKind::Shear => self.shear.clone().map(Metrics::Shear),
            ExperimentKind::Oblique => self.oblique.clone().map(Metrics::Oblique),
            ExperimentKind::Compression => self.compression.clone().map(Metrics::Compression),
            ExperimentKind::Brazilian => self.brazilian.clone().map(Metrics::Brazilian),
        }
    }
}

impl TrialResult {
    /// The residual values, in order.
    pub fn values(&self) -> Vec<f64> {
        self.residuals.iter().map(|r| r.value).collect()
    }
}

impl Objective {
    /// The weight the target gives the residual named `name`, so that a residual can be
    /// read back in tolerances: its value over this.
    pub fn residual_weight(&self, name: &str) -> f64 {
        self.target.residual_weight(name)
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
            || [ExperimentKind::Tensile, ExperimentKind::Compression]
                .iter()
                .filter_map(|k| study.experiments.get(k))
                .any(|c| c.bond.volumetric_ratio > 0.0);
        let mut prepared = BTreeMap::new();
        for (kind, cfg) in &study.experiments {
            let mut cfg = cfg.clone();
            // The drop heights, bounces and impact angles follow the target's data.
            if let Some(section) = target.section(*kind) {
                section.adapt(&mut cfg.experiment);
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
            self.scalar_residuals(prep, &eval, &mut residuals)?;
            let replicas = measured(&eval);
            let run = TrialRun {
                experiment: &prep.cfg.experiment,
                replicas: &replicas,
                first_curve: eval.replicas.first().map(|r| &r.curve),
                sizes: size_metrics(&eval),
            };
            let mut m = Metrics::of(&run);
            if let Some(section) = self.target.section(*kind) {
                section.compare(&run, &mut m, &mut residuals)?;
            }
            metrics.insert(m);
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
        prep: &Prepared,
        eval: &Evaluation,
        out: &mut Vec<Residual>,
    ) -> Result<(), String> {
        let kind = prep.cfg.kind();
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
                    prep.cfg
                        .experiment
                        .test()
                        .missing_hint(property, &measured(eval))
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

/// What every finished replica measured.
fn measured(eval: &Evaluation) -> Vec<&crate::run::Measured> {
    eval.replicas.iter().map(|r| &r.measured).collect()
}

/// Spheres and bonds of the first replica, and the steps of all.
fn size_metrics(eval: &Evaluation) -> SizeMetrics {
    let s = eval.sizes();
    SizeMetrics {
        particles: s.particles,
        bonds: s.bonds,
        steps: Some(s.steps),
    }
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

#[cfg(test)]
mod tests {
    use crate::experiment::fit::interpolate;

    #[test]
    fn band_points_past_the_simulated_fracture_are_outside_and_leave_the_fit_to_a() {
        use crate::experiment::tensile::specimens::{Specimen, SpecimenColumns, SpecimenCurves};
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
