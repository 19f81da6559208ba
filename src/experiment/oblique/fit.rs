//! What a calibration compares oblique impacts with: curves against the impact angle (the
//! target's `oblique` section), the trial's means angle by angle, and one residual per fitted
//! point.

use super::ObliqueMeasured;
use crate::experiment::fit::{
    check_weight, mean_series, Metrics, Residual, SizeMetrics, TargetSection, TrialRun,
};
use crate::experiment::{Experiment, ExperimentKind, Measured};
use crate::util::check::{within, FieldError};
use serde::{Deserialize, Serialize};

fn one() -> f64 {
    1.0
}

/// Oblique-impact data: curves against the impact angle from the normal, all at one speed.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ObliqueTarget {
    /// Where the data come from.
    pub source: String,
    /// Impact speed of the measurements, m/s.
    pub speed_m_per_s: f64,
    /// Tangential restitution `v_t'/v_t` of the centre against the angle.
    #[serde(default)]
    pub tangential_restitution: Option<AngleCurve>,
    /// Rebound angle from the normal, degrees, against the angle.
    #[serde(default)]
    pub rebound_angle_deg: Option<AngleCurve>,
    /// Spin after impact, rad/s, against the angle.
    #[serde(default)]
    pub spin_rad_per_s: Option<AngleCurve>,
}

/// A measured curve against the impact angle.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct AngleCurve {
    /// `[impact angle from the normal (degrees), value]`, angles increasing.
    pub points: Vec<[f64; 2]>,
    /// Tolerance per point: in the value's unit, or relative to it with `relative`.
    pub tolerance: f64,
    /// Whether the tolerance is relative to each value.
    #[serde(default)]
    pub relative: bool,
    /// Weight of every residual of the curve (0: reported, not fitted).
    #[serde(default = "one")]
    pub weight: f64,
    /// Only the points at or above this angle are fitted (the others are reported), degrees.
    #[serde(default)]
    pub fit_from_deg: f64,
}

crate::util::closed_set! {
/// The quantities an oblique-impact target may give, with their keys.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ObliqueQuantity {
    /// Tangential restitution.
    TangentialRestitution,
    /// Rebound angle, degrees.
    ReboundAngle,
    /// Spin, rad/s.
    Spin,
}
}

impl ObliqueQuantity {
    /// Its key in targets and in `summary.json`.
    pub fn key(self) -> &'static str {
        match self {
            Self::TangentialRestitution => "tangential_restitution",
            Self::ReboundAngle => "rebound_angle_deg",
            Self::Spin => "spin_rad_per_s",
        }
    }
}

impl ObliqueTarget {
    /// The curves given, with their quantity.
    pub fn curves(&self) -> Vec<(ObliqueQuantity, &AngleCurve)> {
        ObliqueQuantity::ALL
            .into_iter()
            .zip([
                &self.tangential_restitution,
                &self.rebound_angle_deg,
                &self.spin_rad_per_s,
            ])
            .filter_map(|(q, c)| c.as_ref().map(|c| (q, c)))
            .collect()
    }

    /// Every angle of every curve, increasing, each once, degrees: the angles to simulate.
    pub fn angles(&self) -> Vec<f64> {
        let mut all: Vec<f64> = self
            .curves()
            .iter()
            .flat_map(|(_, c)| c.points.iter().map(|p| p[0]))
            .collect();
        all.sort_by(f64::total_cmp);
        all.dedup();
        all
    }

    fn check(&self) -> Result<(), FieldError> {
        if self.source.trim().is_empty() {
            return Err(FieldError::new(
                "oblique.source",
                "name where the data come from",
            ));
        }
        within(
            "oblique.speed_m_per_s",
            self.speed_m_per_s,
            f64::MIN_POSITIVE,
            5e3,
        )?;
        if self.curves().is_empty() {
            return Err(FieldError::new(
                "oblique",
                "give tangential_restitution, rebound_angle_deg or spin_rad_per_s",
            ));
        }
        for (q, c) in self.curves() {
            let f = format!("oblique.{}", q.key());
            if c.points.is_empty() || c.points.len() > super::MAX_ANGLES {
                return Err(FieldError::new(
                    format!("{f}.points"),
                    format!(
                        "give 1 to {} points, got {}",
                        super::MAX_ANGLES,
                        c.points.len()
                    ),
                ));
            }
            for (i, [angle, value]) in c.points.iter().copied().enumerate() {
                let at = format!("{f}.points[{i}]");
                if !(angle > 0.0 && angle < 90.0) {
                    return Err(FieldError::new(
                        at,
                        format!("angles lie in (0, 90) degrees from the normal, got {angle}"),
                    ));
                }
                if i > 0 && angle <= c.points[i - 1][0] {
                    return Err(FieldError::new(
                        at,
                        format!(
                            "angles must increase, without repeats: {} then {angle}",
                            c.points[i - 1][0]
                        ),
                    ));
                }
                if !value.is_finite() || (c.relative && value == 0.0) {
                    return Err(FieldError::new(
                        at,
                        format!("the value must be finite (and not 0 with a relative tolerance), got {value}"),
                    ));
                }
            }
            within(&format!("{f}.tolerance"), c.tolerance, 1e-9, 1e6)?;
            check_weight(&format!("{f}.weight"), c.weight)?;
            within(&format!("{f}.fit_from_deg"), c.fit_from_deg, 0.0, 90.0)?;
        }
        Ok(())
    }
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

impl ObliqueMetrics {
    /// The means over replicas of a trial's impacts.
    pub fn of(run: &TrialRun<'_>) -> Self {
        let impacts: Vec<&ObliqueMeasured> = run.each(|m| match m {
            Measured::Oblique(o) => Some(o),
            _ => None,
        });
        Self {
            angles_deg: mean_series(&impacts, |o| &o.angles_deg),
            normal_restitution: mean_series(&impacts, |o| &o.normal_restitution),
            tangential_restitution: mean_series(&impacts, |o| &o.tangential_restitution),
            rebound_angle_deg: mean_series(&impacts, |o| &o.rebound_angle_deg),
            spin_rad_per_s: mean_series(&impacts, |o| &o.spin_rad_per_s),
            sizes: run.sizes.clone(),
        }
    }
}

impl TargetSection for ObliqueTarget {
    fn kind(&self) -> ExperimentKind {
        ExperimentKind::Oblique
    }

    fn validate(&self) -> Result<(), FieldError> {
        self.check()
    }

    fn fitted(&self) -> bool {
        self.curves().iter().any(|(_, c)| c.weight > 0.0)
    }

    /// The impacts run at the target's speed and at every angle it has data for.
    fn adapt(&self, experiment: &mut Experiment) {
        if let Experiment::Oblique(o) = experiment {
            o.speed_m_per_s = self.speed_m_per_s;
            o.angles_deg = self.angles();
        }
    }

    fn compare(
        &self,
        _run: &TrialRun<'_>,
        metrics: &mut Metrics,
        out: &mut Vec<Residual>,
    ) -> Result<(), String> {
        match metrics {
            Metrics::Oblique(m) => oblique_residuals(self, m, out),
            _ => Ok(()),
        }
    }

    fn residual_weight(&self, name: &str) -> Option<f64> {
        let rest = name.strip_prefix("oblique.")?;
        let key = rest.split('@').next().unwrap_or(rest);
        Some(
            self.curves()
                .into_iter()
                .find(|(q, _)| q.key() == key)
                .map_or(1.0, |(_, c)| c.weight),
        )
    }
}
