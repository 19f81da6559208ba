//! What a calibration compares a drop test with: rebound data (the target's `rebound`
//! section) in one of four forms, the drop heights they ask for, the trial's means over
//! replicas, and the rebound residuals.

use super::{DropMeasured, DROP_GRAVITY, MAX_BOUNCES, MAX_HEIGHTS, MAX_HEIGHT_MM};
use crate::experiment::fit::{
    check_tolerance, check_weight, interpolate, mean_series, Metrics, Residual, SizeMetrics,
    TargetSection, TrialRun,
};
use crate::experiment::property::over_replicas;
use crate::experiment::{Curve, Experiment, ExperimentKind, Measured};
use crate::util::check::{positive, within, FieldError};
use serde::{Deserialize, Serialize};

fn one() -> f64 {
    1.0
}

/// One point of a measured rebound curve.
#[derive(Clone, Copy, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ReboundPoint {
    /// Impact speed, m/s.
    pub impact_speed_m_per_s: f64,
    /// Normal restitution at that speed.
    pub restitution: f64,
}

/// Rebound data, in one of three forms: a restitution independent of speed, a curve of
/// restitution against impact speed, or a drop height with the apex heights of the bounces.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ReboundTarget {
    /// Where the data come from.
    pub source: String,
    /// A speed-independent restitution; every simulated bounce is compared with it.
    #[serde(default)]
    pub restitution: Option<f64>,
    /// Restitution against impact speed (speeds increasing): one drop per point, from the
    /// height that gives its speed.
    #[serde(default)]
    pub curve: Option<Vec<ReboundPoint>>,
    /// Drop height of the lowest point, m (with `apex_heights_m` or `height_curve`).
    #[serde(default)]
    pub drop_height_m: Option<f64>,
    /// Apex height of the lowest point after each bounce, m.
    #[serde(default)]
    pub apex_heights_m: Option<Vec<f64>>,
    /// The height of the lowest point over time in one drop from `drop_height_m`:
    /// `[time since release s, height m]` samples, times increasing (the thesis's damping
    /// test, §5.3.1, records this curve).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub height_curve: Option<Vec<[f64; 2]>>,
    /// Tolerance: absolute on restitution, relative on apex heights, relative to the drop
    /// height on a height curve.
    #[serde(default = "rebound_tolerance")]
    pub tolerance: f64,
    /// Weight of every rebound residual.
    #[serde(default = "one")]
    pub weight: f64,
}

/// The fastest impact a rebound curve may ask for, m/s: a fall from the drop test's
/// highest drop (1 km).
const MAX_DROP_SPEED: f64 = 140.0;

/// The drop height that apex heights or a height curve need (`missing` says so when it is
/// left out): given, positive and no higher than the drop test allows, m.
fn drop_height(r: &ReboundTarget, missing: &str) -> Result<f64, FieldError> {
    let field = "rebound.drop_height_m";
    let Some(h0) = r.drop_height_m else {
        return Err(FieldError::new(field, format!("missing: {missing}")));
    };
    positive(field, h0)?;
    within(field, h0, 0.0, MAX_HEIGHT_MM * 1e-3)?;
    Ok(h0)
}

/// The most samples a height curve may have.
const MAX_HEIGHT_SAMPLES: usize = 100_000;

/// The longest a height curve may last, s.
const MAX_DROP_TIME_S: f64 = 100.0;

fn rebound_tolerance() -> f64 {
    0.02
}

/// The highest sample of a height curve after its first bounce, m: after the first sample
/// from which the height rises again (the impact falls between samples, so the lowest
/// sample need not touch the floor). None when the curve never rises again.
pub fn first_rebound_apex(samples: &[[f64; 2]]) -> Option<f64> {
    let bottom = samples.windows(2).position(|w| w[1][1] > w[0][1])?;
    Some(samples[bottom..].iter().map(|s| s[1]).fold(0.0, f64::max))
}

/// Which form a rebound target takes.
#[derive(Clone, Debug, PartialEq)]
pub enum Rebound<'a> {
    /// Speed-independent restitution.
    Constant(f64),
    /// Restitution against impact speed.
    Curve(&'a [ReboundPoint]),
    /// Drop height and apex heights, m.
    Apexes(f64, &'a [f64]),
    /// Drop height, m, and (time s, height m) samples of the lowest point.
    HeightCurve(f64, &'a [[f64; 2]]),
}

impl ReboundTarget {
    /// The form given (validated: exactly one).
    pub fn form(&self) -> Rebound<'_> {
        if let Some(e) = self.restitution {
            Rebound::Constant(e)
        } else if let Some(c) = &self.curve {
            Rebound::Curve(c)
        } else if let Some(h) = &self.height_curve {
            Rebound::HeightCurve(self.drop_height_m.unwrap_or(0.0), h)
        } else {
            Rebound::Apexes(
                self.drop_height_m.unwrap_or(0.0),
                self.apex_heights_m.as_deref().unwrap_or(&[]),
            )
        }
    }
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

/// The rebound residuals of a drop test that recorded `wanted` bounces and the height
/// `curve` (time s, height m), in the target's form.
fn rebound_residuals(
    rb: &ReboundTarget,
    m: &DropMetrics,
    wanted: usize,
    curve: Option<&Curve>,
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
    curve: Option<&Curve>,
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

/// A restitution lies in (0, 1].
fn check_restitution(field: &str, e: f64) -> Result<(), FieldError> {
    if e > 0.0 && e <= 1.0 {
        Ok(())
    } else {
        Err(FieldError::new(
            field,
            format!("must be in (0, 1], got {e}"),
        ))
    }
}

impl ReboundTarget {
    /// Check the data: exactly one form, each number in range.
    fn check(&self) -> Result<(), FieldError> {
        let r = self;
        let restitution = check_restitution;
        let forms = [
            r.restitution.is_some(),
            r.curve.is_some(),
            r.apex_heights_m.is_some(),
            r.height_curve.is_some(),
        ]
        .iter()
        .filter(|x| **x)
        .count();
        if forms != 1 {
            return Err(FieldError::new(
                "rebound",
                "give exactly one of restitution, curve, apex_heights_m, height_curve",
            ));
        }
        check_tolerance("rebound.tolerance", r.tolerance)?;
        check_weight("rebound.weight", r.weight)?;
        match r.form() {
            Rebound::Constant(e) => restitution("rebound.restitution", e)?,
            Rebound::Curve(points) => {
                if points.is_empty() {
                    return Err(FieldError::new("rebound.curve", "has no points"));
                }
                if points.len() > MAX_HEIGHTS {
                    return Err(FieldError::new(
                        "rebound.curve",
                        format!(
                            "has {} points; at most {} (one drop each)",
                            points.len(),
                            MAX_HEIGHTS
                        ),
                    ));
                }
                for (i, p) in points.iter().enumerate() {
                    let field = format!("rebound.curve[{i}].impact_speed_m_per_s");
                    let v = p.impact_speed_m_per_s;
                    positive(&field, v)?;
                    // Each point is a drop from v²/2g; the drop test stops at 1 km.
                    within(&field, v, 0.0, MAX_DROP_SPEED)?;
                    if i > 0 && v <= points[i - 1].impact_speed_m_per_s {
                        return Err(FieldError::new(
                            field,
                            format!(
                                "impact speeds must increase, without repeats: {} then {v}",
                                points[i - 1].impact_speed_m_per_s
                            ),
                        ));
                    }
                    restitution(&format!("rebound.curve[{i}].restitution"), p.restitution)?;
                }
            }
            Rebound::HeightCurve(_, samples) => {
                let h0 = drop_height(r, "a height curve needs the drop height")?;
                if samples.is_empty() || samples.len() > MAX_HEIGHT_SAMPLES {
                    return Err(FieldError::new(
                        "rebound.height_curve",
                        format!(
                            "give 1 to {MAX_HEIGHT_SAMPLES} samples, got {}",
                            samples.len()
                        ),
                    ));
                }
                for (i, [t, h]) in samples.iter().copied().enumerate() {
                    let field = format!("rebound.height_curve[{i}]");
                    within(&field, t, 0.0, MAX_DROP_TIME_S)?;
                    if i > 0 && t <= samples[i - 1][0] {
                        return Err(FieldError::new(
                            field,
                            format!(
                                "times must increase, without repeats: {} then {t}",
                                samples[i - 1][0]
                            ),
                        ));
                    }
                    // The lowest point never rises above its release, nor sinks more
                    // than a tenth of the drop into the floor.
                    within(&field, h, -0.1 * h0, h0)?;
                }
                // The curve must show a bounce: the study's start (a restitution from the
                // first apex) and its residuals are read from one.
                if first_rebound_apex(samples).is_none_or(|apex| apex <= 0.0) {
                    return Err(FieldError::new(
                        "rebound.height_curve",
                        "shows no rebound: the lowest point must fall and rise again",
                    ));
                }
            }
            Rebound::Apexes(_, apexes) => {
                let h0 = drop_height(r, "apex heights need the drop height")?;
                if apexes.is_empty() {
                    return Err(FieldError::new("rebound.apex_heights_m", "is empty"));
                }
                let mut previous = h0;
                for (i, h) in apexes.iter().enumerate() {
                    positive(&format!("rebound.apex_heights_m[{i}]"), *h)?;
                    if *h >= previous {
                        return Err(FieldError::new(
                            format!("rebound.apex_heights_m[{i}]"),
                            format!("{h} m is not below the height before it ({previous} m)"),
                        ));
                    }
                    previous = *h;
                }
            }
        }
        if r.drop_height_m.is_some() && r.apex_heights_m.is_none() && r.height_curve.is_none() {
            return Err(FieldError::new(
                "rebound.drop_height_m",
                "only goes with apex_heights_m or height_curve",
            ));
        }
        Ok(())
    }
}

impl DropMetrics {
    /// The means over replicas of a trial's drop test.
    pub fn of(run: &TrialRun<'_>) -> Self {
        let drops: Vec<&DropMeasured> = run.each(|m| match m {
            Measured::Drop(d) => Some(d),
            _ => None,
        });
        let heights: Vec<Option<f64>> = drops
            .iter()
            .map(|d| Some(d.drop_height_m).filter(|h| h.is_finite()))
            .collect();
        Self {
            restitution: mean_series(&drops, |d| &d.restitution),
            impact_speeds_m_per_s: mean_series(&drops, |d| &d.impact_speeds_m_per_s),
            apex_heights_m: mean_series(&drops, |d| &d.apex_heights_m),
            drop_height_m: over_replicas(&heights).0,
            sizes: run.sizes.clone(),
        }
    }
}

/// The drop height of the lowest point, mm, at which a body falling from rest meets the
/// floor at `speed` m/s.
fn drop_height_mm(speed: f64) -> f64 {
    speed * speed / (2.0 * DROP_GRAVITY) * 1e3
}

impl TargetSection for ReboundTarget {
    fn kind(&self) -> ExperimentKind {
        ExperimentKind::Drop
    }

    fn validate(&self) -> Result<(), FieldError> {
        self.check()
    }

    fn fitted(&self) -> bool {
        self.weight > 0.0
    }

    /// The drop height and bounce count follow the data's form.
    fn adapt(&self, experiment: &mut Experiment) {
        let Experiment::Drop(d) = experiment else {
            return;
        };
        match self.form() {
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
                // As many bounces as fit: the drop runs a little past the last sample, so
                // that every sample lies inside the simulated curve.
                d.bounces = MAX_BOUNCES;
                let last = samples[samples.len() - 1][0];
                d.until_s = Some(1.02 * last + 1e-3);
            }
            Rebound::Constant(_) => {}
        }
    }

    fn compare(
        &self,
        run: &TrialRun<'_>,
        metrics: &mut Metrics,
        out: &mut Vec<Residual>,
    ) -> Result<(), String> {
        let Metrics::Drop(m) = metrics else {
            return Ok(());
        };
        let wanted = match run.experiment {
            Experiment::Drop(d) => d.bounces,
            _ => 1,
        };
        rebound_residuals(self, m, wanted, run.first_curve, out)
    }

    fn residual_weight(&self, name: &str) -> Option<f64> {
        name.starts_with("rebound.").then_some(self.weight)
    }
}
