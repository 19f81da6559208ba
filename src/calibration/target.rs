//! Target materials (`targets/*.json`): what the calibrated model must reproduce, with the
//! source of every number. Validated on load; every error names the file and the field.

use crate::experiment::fit::TargetSection;
use crate::run::check::FieldError;
use crate::run::{ConfigError, ExperimentKind, Property};
use serde::{Deserialize, Serialize};
use std::path::Path;

pub use crate::experiment::brazilian::fit::BrazilianTarget;
pub use crate::experiment::compression::fit::CompressionTarget;
pub use crate::experiment::drop::fit::{first_rebound_apex, Rebound, ReboundPoint, ReboundTarget};
pub use crate::experiment::fit::Quantity;
pub use crate::experiment::oblique::fit::{AngleCurve, ObliqueQuantity, ObliqueTarget};
pub use crate::experiment::shear::fit::ShearTarget;
pub use crate::experiment::tensile::fit::TensileTarget;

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
    /// Uniaxial compression quantities (left out of the stored JSON when absent).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub compression: Option<CompressionTarget>,
    /// Brazilian-test quantities (left out of the stored JSON when absent).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub brazilian: Option<BrazilianTarget>,
    /// The study `demcal calibrate` runs for this target when given no `--config`, relative
    /// to the target file (absent: the built-in default study).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub study: Option<String>,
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
pub const TARGET_PROPERTIES: [Property; 14] = [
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
    Property::CompressionModulus,
    Property::CompressionPoissonRatio,
    Property::CompressiveStrength,
    Property::SplittingStrength,
];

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
                p if p.is_poisson_ratio() && q.value > PAIRWISE_POISSON_LIMIT && !many_body => {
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

    /// The section of one test's data, when the target has one.
    pub fn section(&self, kind: ExperimentKind) -> Option<&dyn TargetSection> {
        match kind {
            ExperimentKind::Tensile => self.tensile.as_ref().map(|s| s as &dyn TargetSection),
            ExperimentKind::Drop => self.rebound.as_ref().map(|s| s as &dyn TargetSection),
            ExperimentKind::Shear => self.shear.as_ref().map(|s| s as &dyn TargetSection),
            ExperimentKind::Oblique => self.oblique.as_ref().map(|s| s as &dyn TargetSection),
            ExperimentKind::Compression => {
                self.compression.as_ref().map(|s| s as &dyn TargetSection)
            }
            ExperimentKind::Brazilian => self.brazilian.as_ref().map(|s| s as &dyn TargetSection),
        }
    }

    /// Every section the target has, in the order of [`ExperimentKind::ALL`].
    pub fn sections(&self) -> Vec<&dyn TargetSection> {
        ExperimentKind::ALL
            .into_iter()
            .filter_map(|k| self.section(k))
            .collect()
    }

    /// Every scalar quantity given, with the property it targets, tensile before shear.
    pub fn quantities(&self) -> Vec<(Property, &Quantity)> {
        self.sections()
            .into_iter()
            .flat_map(|s| s.quantities())
            .collect()
    }

    /// Whether the target has data of this kind that is fitted (weight above zero).
    pub fn has(&self, data: TargetData) -> bool {
        match data {
            TargetData::Rebound => self.needs(ExperimentKind::Drop),
            TargetData::Oblique => self.needs(ExperimentKind::Oblique),
            TargetData::Property(p) => self
                .quantities()
                .iter()
                .any(|(k, q)| *k == p && q.weight > 0.0),
        }
    }

    /// Whether an experiment of this kind has fitted target data to be compared with.
    pub fn needs(&self, kind: ExperimentKind) -> bool {
        self.section(kind).is_some_and(|s| s.fitted())
    }

    /// The weight the target gives the residual named `name` (as the sections name them),
    /// so that a residual can be read back in tolerances: its value over this.
    pub fn residual_weight(&self, name: &str) -> f64 {
        self.sections()
            .iter()
            .find_map(|s| s.residual_weight(name))
            .or_else(|| {
                self.quantities()
                    .iter()
                    .find(|(p, _)| format!("{}.{}", p.experiment(), p.key()) == name)
                    .map(|(_, q)| q.weight)
            })
            .unwrap_or(1.0)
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
        if let Some(t) = target.tensile.as_mut() {
            t.read_specimens(path.parent().unwrap_or(Path::new(".")))
                .map_err(|e| e.in_file(path, ""))?;
        }
        target.validate().map_err(|e| e.in_file(path, ""))?;
        Ok(target)
    }

    fn validate(&self) -> Result<(), FieldError> {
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
        let sections = self.sections();
        if sections.is_empty() {
            return Err(FieldError::new(
                "tensile",
                "a target needs tensile, shear, rebound, oblique, compression or brazilian data",
            ));
        }
        for section in &sections {
            section.validate()?;
        }
        if !sections.iter().any(|s| s.fitted()) {
            let field = match self.quantities().first() {
                Some((p, _)) => format!("{}.{}.weight", p.experiment(), p.key()),
                None => "rebound.weight".into(),
            };
            return Err(FieldError::new(
                field,
                "every quantity has weight 0: the target gives nothing to fit",
            ));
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
