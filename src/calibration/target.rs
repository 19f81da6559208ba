//! Target materials (`targets/*.json`): what the calibrated model must reproduce, with the
//! source of every number. Validated on load; every error names the file and the field.

use crate::run::check::{positive, within, FieldError};
use crate::run::{ConfigError, ExperimentKind, Property};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// A target material.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Target {
    /// Material name.
    pub material: String,
    /// Where the numbers come from (for the file as a whole).
    pub source: String,
    /// Density, kg/m³ (used as the particle density of every experiment).
    pub density_kg_per_m3: f64,
    /// Where the density comes from, when not the file's source (left out of the stored
    /// JSON when absent).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub density_source: Option<String>,
    /// Tensile-test quantities.
    #[serde(default)]
    pub tensile: Option<TensileTarget>,
    /// Drop-test (rebound) data.
    #[serde(default)]
    pub rebound: Option<ReboundTarget>,
    /// Shear-test quantities (left out of the stored JSON when absent, so that targets
    /// without them keep their identity hash).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shear: Option<ShearTarget>,
    /// Oblique-impact curves (left out of the stored JSON when absent).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub oblique: Option<ObliqueTarget>,
    /// The study `demcal calibrate` runs for this target when given no `--config`, relative
    /// to the target file (absent: the built-in default study).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub study: Option<String>,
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

impl ObliqueQuantity {
    /// Every quantity.
    pub const ALL: [ObliqueQuantity; 3] =
        [Self::TangentialRestitution, Self::ReboundAngle, Self::Spin];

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

    fn fitted(&self) -> bool {
        self.curves().iter().any(|(_, c)| c.weight > 0.0)
    }

    fn validate(&self) -> Result<(), FieldError> {
        if self.source.trim().is_empty() {
            return Err(FieldError::new(
                "oblique.source",
                "name where the data come from",
            ));
        }
        crate::run::check::within(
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
            if c.points.is_empty() || c.points.len() > crate::run::file::MAX_ANGLES {
                return Err(FieldError::new(
                    format!("{f}.points"),
                    format!(
                        "give 1 to {} points, got {}",
                        crate::run::file::MAX_ANGLES,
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
            crate::run::check::within(&format!("{f}.tolerance"), c.tolerance, 1e-9, 1e6)?;
            if !(c.weight >= 0.0 && c.weight.is_finite()) {
                return Err(FieldError::new(
                    format!("{f}.weight"),
                    format!("must be zero or positive, got {}", c.weight),
                ));
            }
            crate::run::check::within(&format!("{f}.fit_from_deg"), c.fit_from_deg, 0.0, 90.0)?;
        }
        Ok(())
    }
}

/// One measured quantity: the value, how closely it must be met and how much it counts.
/// Read only from an object: serde would also take a positional array (`[1, 2]` as value 1,
/// tolerance 2), which no one writing a target means.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Quantity {
    /// Target value (SI); in a tensile target with measured specimens it may be left out,
    /// and is then the specimens' mean.
    #[serde(default = "missing_value")]
    pub value: f64,
    /// Relative tolerance: the residual is `weight (sim − value) / (tolerance |value|)`, so a
    /// residual of 1 is one tolerance off. Taken as one standard deviation in the report.
    #[serde(default = "default_tolerance")]
    pub tolerance: f64,
    /// Weight of the residual (0: reported, not fitted).
    #[serde(default = "one")]
    pub weight: f64,
    /// Where this number comes from, when not the file's source.
    #[serde(default)]
    pub source: Option<String>,
}

/// The fields of a [`Quantity`] as a file writes them.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct QuantityFields {
    #[serde(default = "missing_value")]
    value: f64,
    #[serde(default = "default_tolerance")]
    tolerance: f64,
    #[serde(default = "one")]
    weight: f64,
    #[serde(default)]
    source: Option<String>,
}

impl<'de> Deserialize<'de> for Quantity {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct ObjectOnly;
        impl<'de> serde::de::Visitor<'de> for ObjectOnly {
            type Value = Quantity;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str(r#"an object such as {"value": 2.1e11, "tolerance": 0.03}"#)
            }
            fn visit_map<A: serde::de::MapAccess<'de>>(self, map: A) -> Result<Quantity, A::Error> {
                let q =
                    QuantityFields::deserialize(serde::de::value::MapAccessDeserializer::new(map))?;
                Ok(Quantity {
                    value: q.value,
                    tolerance: q.tolerance,
                    weight: q.weight,
                    source: q.source,
                })
            }
        }
        deserializer.deserialize_map(ObjectOnly)
    }
}

/// A value not given (filled from the specimens, or refused on validation).
fn missing_value() -> f64 {
    f64::NAN
}

fn default_tolerance() -> f64 {
    0.01
}
fn one() -> f64 {
    1.0
}

/// Tensile-test targets; E is required, the rest optional.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct TensileTarget {
    /// Young's modulus, Pa.
    pub youngs_modulus_pa: Option<Quantity>,
    /// Poisson's ratio.
    #[serde(default)]
    pub poisson_ratio: Option<Quantity>,
    /// Tensile strength Rm, Pa.
    #[serde(default)]
    pub tensile_strength_pa: Option<Quantity>,
    /// Elongation after fracture A.
    #[serde(default)]
    pub strain_at_break: Option<Quantity>,
    /// Upper yield strength ReH, Pa (left out of the stored JSON when absent, as the keys
    /// below: targets without them keep their identity hash).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub upper_yield_pa: Option<Quantity>,
    /// Lower yield strength ReL (Rp0.2 where a curve has no yield point), Pa.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lower_yield_pa: Option<Quantity>,
    /// Plastic extension at maximum force Ag.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub uniform_elongation: Option<Quantity>,
    /// Reduction of area Z.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reduction_of_area: Option<Quantity>,
    /// Measured curves of several specimens: the band the simulated curve is fitted to,
    /// and the values of the quantities above that leave theirs out.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub specimens: Option<super::specimens::SpecimenCurves>,
}

impl TensileTarget {
    /// The quantities given, as (property, quantity).
    pub fn quantities(&self) -> Vec<(Property, &Quantity)> {
        [
            (Property::YoungsModulus, &self.youngs_modulus_pa),
            (Property::PoissonRatio, &self.poisson_ratio),
            (Property::TensileStrength, &self.tensile_strength_pa),
            (Property::StrainAtBreak, &self.strain_at_break),
            (Property::UpperYield, &self.upper_yield_pa),
            (Property::LowerYield, &self.lower_yield_pa),
            (Property::UniformElongation, &self.uniform_elongation),
            (Property::ReductionOfArea, &self.reduction_of_area),
        ]
        .into_iter()
        .filter_map(|(k, q)| q.as_ref().map(|q| (k, q)))
        .collect()
    }
}

/// Shear-test targets.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ShearTarget {
    /// Shear modulus G, Pa.
    #[serde(default)]
    pub shear_modulus_pa: Option<Quantity>,
    /// Shear strength (peak shear stress), Pa.
    #[serde(default)]
    pub shear_strength_pa: Option<Quantity>,
}

impl ShearTarget {
    /// The quantities given, as (property, quantity).
    pub fn quantities(&self) -> Vec<(Property, &Quantity)> {
        [
            (Property::ShearModulus, &self.shear_modulus_pa),
            (Property::ShearStrength, &self.shear_strength_pa),
        ]
        .into_iter()
        .filter_map(|(k, q)| q.as_ref().map(|q| (k, q)))
        .collect()
    }
}

/// A kind of target data a study parameter can depend on (`when = "…"`): a scalar property,
/// or the rebound data.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "String", into = "&'static str")]
pub enum TargetData {
    /// A scalar property the target gives.
    Property(Property),
    /// Any rebound data.
    Rebound,
    /// Any oblique-impact data.
    Oblique,
}

impl TargetData {
    /// Its name in study files.
    pub fn name(self) -> &'static str {
        match self {
            TargetData::Property(p) => p.name(),
            TargetData::Rebound => "rebound",
            TargetData::Oblique => "oblique",
        }
    }
}

impl From<TargetData> for &'static str {
    fn from(d: TargetData) -> Self {
        d.name()
    }
}

impl TryFrom<String> for TargetData {
    type Error = String;

    fn try_from(name: String) -> Result<Self, String> {
        if name == "rebound" {
            return Ok(TargetData::Rebound);
        }
        if name == "oblique" {
            return Ok(TargetData::Oblique);
        }
        Property::from_name(&name)
            .filter(|p| TARGET_PROPERTIES.contains(p))
            .map(TargetData::Property)
            .ok_or_else(|| {
                let names: Vec<&str> = TARGET_PROPERTIES.iter().map(|p| p.name()).collect();
                format!(
                    "unknown quantity '{name}' (expected rebound, oblique or {})",
                    names.join(", ")
                )
            })
    }
}

/// The scalar properties a target may give.
pub const TARGET_PROPERTIES: [Property; 10] = [
    Property::YoungsModulus,
    Property::PoissonRatio,
    Property::TensileStrength,
    Property::StrainAtBreak,
    Property::UpperYield,
    Property::LowerYield,
    Property::UniformElongation,
    Property::ReductionOfArea,
    Property::ShearModulus,
    Property::ShearStrength,
];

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
    within(field, h0, 0.0, crate::run::file::MAX_HEIGHT_MM * 1e-3)?;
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

/// A target quantity the model cannot reach, and why.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Unreachable {
    /// The residual's name, e.g. `tensile.poisson_ratio`.
    pub name: String,
    /// The target value.
    pub target: f64,
    /// Why the model cannot reach it.
    pub reason: String,
}

/// The largest Poisson's ratio of a solid of pairwise bonds: central springs give the
/// Cauchy value 1/4, and shear springs (κ > 0) lower it.
pub const PAIRWISE_POISSON_LIMIT: f64 = 0.25;

impl Target {
    /// The fitted quantities that the bonded-sphere model cannot reach by its known limits;
    /// a study reports them and leaves them out of the fit, so that they do not drag the
    /// others off.
    /// `many_body`: the model has the volumetric term (varied, or on in the tensile
    /// experiment), which lifts the pairwise limit on ν.
    pub fn unreachable(&self, many_body: bool) -> Vec<Unreachable> {
        self.quantities()
            .into_iter()
            .filter(|(_, q)| q.weight > 0.0)
            .filter_map(|(p, q)| match p {
                Property::PoissonRatio if q.value > PAIRWISE_POISSON_LIMIT && !many_body => {
                    Some(Unreachable {
                        name: format!("{}.{}", p.experiment(), p.key()),
                        target: q.value,
                        reason: format!(
                        "pairwise bonds give ν ≤ {PAIRWISE_POISSON_LIMIT} (the Cauchy limit; shear \
                         springs lower it)"
                    ),
                    })
                }
                _ => None,
            })
            .collect()
    }

    /// Every scalar quantity given, with the property it targets, tensile before shear.
    pub fn quantities(&self) -> Vec<(Property, &Quantity)> {
        let mut all = self
            .tensile
            .as_ref()
            .map(TensileTarget::quantities)
            .unwrap_or_default();
        all.extend(
            self.shear
                .as_ref()
                .map(ShearTarget::quantities)
                .unwrap_or_default(),
        );
        all
    }

    /// Whether the target has data of this kind that is fitted (weight above zero).
    pub fn has(&self, data: TargetData) -> bool {
        match data {
            TargetData::Rebound => self.rebound.as_ref().is_some_and(|r| r.weight > 0.0),
            TargetData::Oblique => self.oblique.as_ref().is_some_and(ObliqueTarget::fitted),
            TargetData::Property(p) => self
                .quantities()
                .iter()
                .any(|(k, q)| *k == p && q.weight > 0.0),
        }
    }

    /// Whether an experiment of this kind has fitted target data to be compared with.
    pub fn needs(&self, kind: ExperimentKind) -> bool {
        match kind {
            ExperimentKind::Drop => self.has(TargetData::Rebound),
            ExperimentKind::Oblique => self.has(TargetData::Oblique),
            _ => self
                .quantities()
                .iter()
                .any(|(p, q)| p.experiment() == kind && q.weight > 0.0),
        }
    }

    /// Read and validate a target file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text =
            crate::util::read_text_file(path).map_err(|e| ConfigError::new(path, "file", e))?;
        Self::parse(&text, path)
    }

    /// Parse and validate target JSON; `path` names it in errors.
    pub fn parse(text: &str, path: &Path) -> Result<Self, ConfigError> {
        let err = |field: String, message: String| ConfigError::new(path, field, message);
        let target: Target = serde_json::from_str(text).map_err(|e| {
            let msg = e.to_string();
            // serde_json says "... at line L column C"; the field is in the message.
            let (message, field) = match msg.rfind(" at line ") {
                Some(i) => (msg[..i].to_string(), msg[i + 4..].to_string()),
                None => (msg.clone(), "file".into()),
            };
            err(field, message)
        })?;
        let mut target = target;
        target
            .read_specimens(path.parent().unwrap_or(Path::new(".")))
            .map_err(|e| e.in_file(path, ""))?;
        target.validate().map_err(|e| e.in_file(path, ""))?;
        Ok(target)
    }

    /// Read the measured specimens (files relative to `dir`) and give the tensile quantities
    /// that leave their value out the specimens' mean.
    fn read_specimens(&mut self, dir: &Path) -> Result<(), FieldError> {
        let Some(t) = self.tensile.as_mut() else {
            return Ok(());
        };
        let Some(curves) = t.specimens.as_mut() else {
            return Ok(());
        };
        curves.load(dir)?;
        let curves = t.specimens.take().expect("just loaded");
        type Pick = fn(&super::specimens::SpecimenProperties) -> Option<f64>;
        let fill: [(&mut Option<Quantity>, Pick); 7] = [
            (&mut t.youngs_modulus_pa, |p| Some(p.youngs_modulus_pa)),
            (&mut t.tensile_strength_pa, |p| Some(p.tensile_strength_pa)),
            (&mut t.strain_at_break, |p| p.strain_at_break),
            (&mut t.upper_yield_pa, |p| p.upper_yield_pa),
            (&mut t.lower_yield_pa, |p| p.lower_yield_pa),
            (&mut t.uniform_elongation, |p| Some(p.uniform_elongation)),
            (&mut t.reduction_of_area, |p| p.reduction_of_area),
        ];
        for (quantity, pick) in fill {
            if let Some(q) = quantity.as_mut().filter(|q| q.value.is_nan()) {
                if let Some(mean) = curves.mean(pick) {
                    q.value = mean;
                }
            }
        }
        t.specimens = Some(curves);
        Ok(())
    }

    fn validate(&self) -> Result<(), FieldError> {
        let restitution = |field: &str, e: f64| {
            if e > 0.0 && e <= 1.0 {
                Ok(())
            } else {
                Err(FieldError::new(
                    field,
                    format!("must be in (0, 1], got {e}"),
                ))
            }
        };
        // A tolerance below a billionth makes residuals of 1e9 and more from rounding alone.
        let tolerance = |field: &str, t: f64| crate::run::check::within(field, t, 1e-9, 100.0);
        let weight = |field: String, w: f64| {
            if w >= 0.0 && w.is_finite() {
                Ok(())
            } else {
                Err(FieldError::new(
                    field,
                    format!("must be zero or positive, got {w}"),
                ))
            }
        };
        if self.material.trim().is_empty() {
            return Err(FieldError::new("material", "must not be empty"));
        }
        if self.source.trim().is_empty() {
            return Err(FieldError::new(
                "source",
                "name where the numbers come from",
            ));
        }
        let (lo, hi) = crate::run::file::limits::DENSITY;
        crate::run::check::within("density_kg_per_m3", self.density_kg_per_m3, lo, hi)?;
        if self.tensile.is_none()
            && self.rebound.is_none()
            && self.shear.is_none()
            && self.oblique.is_none()
        {
            return Err(FieldError::new(
                "tensile",
                "a target needs tensile, shear, rebound or oblique data",
            ));
        }
        if let Some(o) = &self.oblique {
            o.validate()?;
        }
        if let Some(t) = &self.tensile {
            if t.youngs_modulus_pa.is_none() {
                return Err(FieldError::new(
                    "tensile.youngs_modulus_pa",
                    "missing: the tensile target needs E",
                ));
            }
        }
        if let Some(s) = &self.shear {
            if s.quantities().is_empty() {
                return Err(FieldError::new(
                    "shear",
                    "give shear_modulus_pa or shear_strength_pa",
                ));
            }
        }
        for (property, q) in self.quantities() {
            let f = format!("{}.{}", property.experiment(), property.key());
            if q.value.is_nan() {
                return Err(FieldError::new(
                    format!("{f}.value"),
                    "missing: give the value, or measured specimens that have it",
                ));
            }
            if property == Property::PoissonRatio {
                if !(q.value > -1.0 && q.value < 0.5) {
                    return Err(FieldError::new(
                        format!("{f}.value"),
                        format!("must be in (-1, 0.5), got {}", q.value),
                    ));
                }
            } else {
                positive(&format!("{f}.value"), q.value)?;
            }
            tolerance(&format!("{f}.tolerance"), q.tolerance)?;
            weight(format!("{f}.weight"), q.weight)?;
        }
        let fitted = self.quantities().iter().any(|(_, q)| q.weight > 0.0)
            || self.rebound.as_ref().is_some_and(|r| r.weight > 0.0)
            || self.oblique.as_ref().is_some_and(ObliqueTarget::fitted);
        if !fitted {
            let field = match self.quantities().first() {
                Some((p, _)) => format!("{}.{}.weight", p.experiment(), p.key()),
                None => "rebound.weight".into(),
            };
            return Err(FieldError::new(
                field,
                "every quantity has weight 0: the target gives nothing to fit",
            ));
        }
        if let Some(r) = &self.rebound {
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
            tolerance("rebound.tolerance", r.tolerance)?;
            weight("rebound.weight".into(), r.weight)?;
            match r.form() {
                Rebound::Constant(e) => restitution("rebound.restitution", e)?,
                Rebound::Curve(points) => {
                    if points.is_empty() {
                        return Err(FieldError::new("rebound.curve", "has no points"));
                    }
                    if points.len() > crate::run::file::MAX_HEIGHTS {
                        return Err(FieldError::new(
                            "rebound.curve",
                            format!(
                                "has {} points; at most {} (one drop each)",
                                points.len(),
                                crate::run::file::MAX_HEIGHTS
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
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(json: &str) -> Result<Target, ConfigError> {
        Target::parse(json, Path::new("t.json"))
    }

    #[test]
    fn quantities_come_in_a_fixed_order_with_their_properties() {
        let t = parse(
            r#"{"material":"m","source":"s","density_kg_per_m3":2500,
                "tensile":{"youngs_modulus_pa":{"value":7e10},
                           "poisson_ratio":{"value":0.2,"weight":0}},
                "shear":{"shear_strength_pa":{"value":5e7}}}"#,
        )
        .unwrap();
        let props: Vec<Property> = t.quantities().iter().map(|(p, _)| *p).collect();
        assert_eq!(
            props,
            vec![
                Property::YoungsModulus,
                Property::PoissonRatio,
                Property::ShearStrength
            ]
        );
        assert!(t.has(TargetData::Property(Property::YoungsModulus)));
        // Weight 0: reported, not fitted.
        assert!(!t.has(TargetData::Property(Property::PoissonRatio)));
        assert!(t.needs(ExperimentKind::Shear) && !t.needs(ExperimentKind::Drop));
    }

    #[test]
    fn a_target_without_shear_keeps_its_stored_form() {
        let t = parse(
            r#"{"material":"m","source":"s","density_kg_per_m3":7850,
                "tensile":{"youngs_modulus_pa":{"value":2.1e11}}}"#,
        )
        .unwrap();
        let json = serde_json::to_value(&t).unwrap();
        assert!(json.get("shear").is_none());
        assert!(json.get("rebound").is_some(), "written as before, null");
    }

    #[test]
    fn a_stored_target_keeps_its_measured_specimens() {
        // A resumed study and a worker on another machine read the target from the store,
        // not from its files: the specimens' band must come back whole (it was NaN).
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("targets/steel.json");
        let t = Target::load(&path).unwrap();
        let stored: Target = serde_json::from_str(&serde_json::to_string(&t).unwrap()).unwrap();
        let band = |t: &Target| {
            t.tensile
                .as_ref()
                .unwrap()
                .specimens
                .as_ref()
                .unwrap()
                .band()
        };
        assert_eq!(band(&t).len(), band(&stored).len());
        assert!(band(&t).iter().all(|(m, h)| m.is_finite() && h.is_finite()));
        for ((m1, h1), (m2, h2)) in band(&t).iter().zip(band(&stored)) {
            assert_eq!((m1.to_bits(), h1.to_bits()), (m2.to_bits(), h2.to_bits()));
        }
    }

    #[test]
    fn bad_targets_name_the_field() {
        for (json, field) in [
            (
                r#"{"material":"m","source":"s","density_kg_per_m3":7850,"shear":{}}"#,
                "shear",
            ),
            (
                r#"{"material":"m","source":"s","density_kg_per_m3":7850,
                    "shear":{"shear_modulus_pa":{"value":-1}}}"#,
                "shear.shear_modulus_pa.value",
            ),
            (
                r#"{"material":"m","source":"s","density_kg_per_m3":1e308,
                    "shear":{"shear_modulus_pa":{"value":8e10}}}"#,
                "density_kg_per_m3",
            ),
            (
                r#"{"material":"m","source":"s","density_kg_per_m3":7850,
                    "shear":{"shear_modulus_pa":{"value":8e10,"tolerance":1e-320}}}"#,
                "shear.shear_modulus_pa.tolerance",
            ),
            (
                r#"{"material":"m","source":"s","density_kg_per_m3":7850,
                    "tensile":{"youngs_modulus_pa":{"value":2e11},
                               "poisson_ratio":{"value":0.7}}}"#,
                "tensile.poisson_ratio.value",
            ),
            (
                r#"{"material":"m","source":"s","density_kg_per_m3":7850}"#,
                "tensile",
            ),
            (
                r#"{"material":"m","source":"s","density_kg_per_m3":7850,
                    "tensile":{"youngs_modulus_pa":{"value":2e11,"weight":0}},
                    "rebound":{"source":"s","restitution":0.9,"weight":0}}"#,
                "tensile.youngs_modulus_pa.weight",
            ),
            // A rebound height curve that never bounces gives no start and no residual.
            (
                r#"{"material":"m","source":"s","density_kg_per_m3":7850,
                    "rebound":{"source":"s","drop_height_m":0.01,
                               "height_curve":[[0, 0.01], [100, 0]]}}"#,
                "rebound.height_curve",
            ),
        ] {
            let e = parse(json).unwrap_err();
            assert_eq!(e.field, field, "{e}");
        }
    }

    #[test]
    fn a_quantity_is_an_object_never_a_positional_array() {
        for quantity in ["[1, 2]", "[2e11]", "2e11", "\"2e11\""] {
            let json = format!(
                r#"{{"material":"m","source":"s","density_kg_per_m3":7850,
                    "tensile":{{"youngs_modulus_pa":{quantity}}}}}"#
            );
            let e = parse(&json).expect_err(quantity);
            assert!(
                e.to_string().contains("expected an object"),
                "{quantity}: {e}"
            );
        }
        let t = parse(
            r#"{"material":"m","source":"s","density_kg_per_m3":7850,
                "tensile":{"youngs_modulus_pa":{"value":2e11,"tolerance":0.02}}}"#,
        )
        .unwrap();
        let e = t
            .tensile
            .as_ref()
            .unwrap()
            .youngs_modulus_pa
            .as_ref()
            .unwrap();
        assert_eq!((e.value, e.tolerance, e.weight), (2e11, 0.02, 1.0));
    }

    #[test]
    fn a_poisson_ratio_above_the_pairwise_limit_is_unreachable() {
        let t = |nu: f64, w: f64| {
            parse(&format!(
                r#"{{"material":"m","source":"s","density_kg_per_m3":2700,
                    "tensile":{{"youngs_modulus_pa":{{"value":7e10}},
                               "poisson_ratio":{{"value":{nu},"weight":{w}}}}}}}"#
            ))
            .unwrap()
        };
        let u = t(0.33, 1.0).unreachable(false);
        assert!(
            t(0.33, 1.0).unreachable(true).is_empty(),
            "the volumetric term lifts the limit"
        );
        assert_eq!(u.len(), 1);
        assert_eq!(u[0].name, "tensile.poisson_ratio");
        assert!(t(0.2, 1.0).unreachable(false).is_empty());
        // Reported only (weight 0): nothing to leave out.
        assert!(t(0.33, 0.0).unreachable(false).is_empty());
    }

    #[test]
    fn target_data_names_parse_and_unknown_ones_list_the_known() {
        assert_eq!(
            TargetData::try_from("rebound".to_string()),
            Ok(TargetData::Rebound)
        );
        assert_eq!(
            TargetData::try_from("shear_modulus_pa".to_string()),
            Ok(TargetData::Property(Property::ShearModulus))
        );
        // A property that no target gives is not a valid `when`.
        let e = TargetData::try_from("rp02_pa".to_string()).unwrap_err();
        assert!(e.contains("youngs_modulus_pa"), "{e}");
    }
}
