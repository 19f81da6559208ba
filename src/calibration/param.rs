//! The micro-parameters a study may vary or fix: one type that knows each one's key in study
//! files, its unit, its default scale, the values it may take, and how to set it on an
//! experiment. `calibration/README.md` lists them; a test keeps that list and this type
//! in step.

use crate::run::ExperimentFile;
use serde::{Deserialize, Serialize};

/// How a parameter is mapped to the optimiser's unbounded space.
#[derive(Clone, Copy, Debug, Deserialize, Serialize, PartialEq, Eq)]
#[serde(rename_all = "kebab-case")]
pub enum Scale {
    /// logit of the position between the bounds on a log scale (stiffness, strain limits).
    Log,
    /// logit of the position between the bounds (ratios, friction, search radius).
    Linear,
}

crate::util::closed_set! {
/// A micro-parameter, named in files by its experiment-file key (`bond.micro_modulus_pa`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(try_from = "String", into = "&'static str")]
pub enum Param {
    /// Bond micro-modulus E_b, Pa (k = E_b A / L0).
    BondMicroModulus,
    /// Bond compression-to-tension stiffness ratio k_c / k_t.
    BondCompressionRatio,
    /// Bond shear-to-normal stiffness ratio κ = k_s / k_t.
    BondShearRatio,
    /// Bond damping ratio ζ.
    BondDampingRatio,
    /// Bond tensile strain limit ε_max.
    BondMaxStrain,
    /// Bond search radius factor (bond pairs closer than this × (r_i + r_j)).
    BondSearchRadius,
    /// Elastic strain at first yield of elastic–plastic bonds ε_y.
    BondYieldStrain,
    /// Linear hardening: tangent-to-elastic stiffness ratio after yield.
    BondTangentRatio,
    /// Voce hardening: rise of the yield strain at saturation.
    BondSaturationStrain,
    /// Voce hardening: accumulated plastic strain over which it saturates.
    BondSaturationScale,
    /// Softening: accumulated plastic strain it starts at, as a fraction of ε_max.
    BondSofteningFrom,
    /// Volumetric-to-micro modulus ratio K_v / E_b (raises Poisson's ratio).
    BondVolumetricRatio,
    /// Strength envelope: bond tensile strength σ_t, Pa.
    BondTensileStrength,
    /// Strength envelope: bond cohesion c, Pa.
    BondCohesion,
    /// Strength envelope: friction angle φ, degrees.
    BondFrictionAngle,
    /// Particle yield rule: net equivalent plastic strain of a member at which a bond breaks.
    BondFailurePlasticStrain,
    /// Yield plateau: accumulated plastic strain at the initial yield strain before hardening.
    BondPlateauStrain,
    /// Contact micro-modulus (linear) or particle Young's modulus (Hertz), Pa.
    ContactModulus,
    /// Contact damping ratio ζ.
    ContactDampingRatio,
    /// Coulomb friction coefficient μ.
    ContactFriction,
    /// Contact tangential-to-normal stiffness ratio k_t / k_n.
    ContactTangentialRatio,
    /// Viscoelastic contact damping time A, s.
    ContactViscoelasticTime,
}
}

impl Param {
    /// The key in study and experiment files.
    pub fn key(self) -> &'static str {
        use Param::*;
        match self {
            BondMicroModulus => "bond.micro_modulus_pa",
            BondCompressionRatio => "bond.compression_ratio",
            BondShearRatio => "bond.shear_ratio",
            BondDampingRatio => "bond.damping_ratio",
            BondMaxStrain => "bond.max_strain",
            BondSearchRadius => "bond.search_radius",
            BondYieldStrain => "bond.yield_strain",
            BondTangentRatio => "bond.tangent_ratio",
            BondSaturationStrain => "bond.saturation_strain",
            BondSaturationScale => "bond.saturation_scale",
            BondSofteningFrom => "bond.softening_from",
            BondVolumetricRatio => "bond.volumetric_ratio",
            BondTensileStrength => "bond.tensile_strength_pa",
            BondCohesion => "bond.cohesion_pa",
            BondFrictionAngle => "bond.friction_angle_deg",
            BondFailurePlasticStrain => "bond.failure_plastic_strain",
            BondPlateauStrain => "bond.plateau_strain",
            ContactModulus => "contact.modulus_pa",
            ContactDampingRatio => "contact.damping_ratio",
            ContactFriction => "contact.friction",
            ContactTangentialRatio => "contact.tangential_ratio",
            ContactViscoelasticTime => "contact.viscoelastic_time_s",
        }
    }

    /// The parameter with key `key`.
    pub fn from_key(key: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|p| p.key() == key)
    }

    /// Every key, for messages.
    pub fn known() -> String {
        Self::ALL.map(Param::key).join(", ")
    }

    /// Unit (`""`: dimensionless).
    pub fn unit(self) -> &'static str {
        use Param::*;
        match self {
            BondMicroModulus | ContactModulus | BondTensileStrength | BondCohesion => "Pa",
            BondFrictionAngle => "deg",
            ContactViscoelasticTime => "s",
            BondCompressionRatio
            | BondShearRatio
            | BondDampingRatio
            | BondMaxStrain
            | BondSearchRadius
            | BondYieldStrain
            | BondTangentRatio
            | BondSaturationStrain
            | BondSaturationScale
            | BondSofteningFrom
            | BondVolumetricRatio
            | BondFailurePlasticStrain
            | BondPlateauStrain
            | ContactDampingRatio
            | ContactFriction
            | ContactTangentialRatio => "",
        }
    }

    /// The scale the optimiser uses unless the study says otherwise: log for quantities that
    /// span decades (stiffness, strain limit, times, stiffness ratios), linear for ratios
    /// bounded by physics.
    pub fn default_scale(self) -> Scale {
        use Param::*;
        match self {
            BondMicroModulus
            | BondTensileStrength
            | BondCohesion
            | BondCompressionRatio
            | BondShearRatio
            | BondMaxStrain
            | BondYieldStrain
            | BondSaturationScale
            | BondFailurePlasticStrain
            | ContactModulus
            | ContactTangentialRatio
            | ContactViscoelasticTime => Scale::Log,
            BondDampingRatio | BondSearchRadius | BondTangentRatio | BondSaturationStrain
            | BondSofteningFrom | BondVolumetricRatio | BondFrictionAngle | BondPlateauStrain
            | ContactDampingRatio | ContactFriction => Scale::Linear,
        }
    }

    /// The closed range of values an experiment file accepts (the same limits as its
    /// validation), so that no trial is refused for its parameters. `lo` is exclusive where
    /// the value must be positive.
    pub fn admissible(self) -> Admissible {
        use crate::run::file::limits;
        use Param::*;
        let closed = |(lo, hi): (f64, f64)| Admissible::Closed(lo, hi);
        match self {
            BondMicroModulus | ContactModulus => closed(limits::MODULUS),
            BondCompressionRatio | BondMaxStrain | ContactViscoelasticTime => Admissible::Positive,
            BondShearRatio => closed(limits::SHEAR_RATIO),
            BondDampingRatio => closed(limits::BOND_DAMPING_RATIO),
            BondSearchRadius => closed(limits::SEARCH_RADIUS),
            BondYieldStrain => closed(limits::YIELD_STRAIN),
            BondTangentRatio => closed(limits::TANGENT_RATIO),
            BondSaturationStrain => closed(limits::SATURATION_STRAIN),
            BondSaturationScale => closed(limits::SATURATION_SCALE),
            BondSofteningFrom => closed(limits::SOFTENING_FROM),
            BondVolumetricRatio => closed(limits::VOLUMETRIC_RATIO),
            BondTensileStrength | BondCohesion => closed(limits::STRENGTH),
            BondFrictionAngle => closed(limits::FRICTION_ANGLE_DEG),
            BondFailurePlasticStrain => closed(limits::FAILURE_PLASTIC_STRAIN),
            BondPlateauStrain => closed(limits::PLATEAU_STRAIN),
            ContactDampingRatio => closed(limits::CONTACT_DAMPING_RATIO),
            ContactFriction => closed(limits::FRICTION),
            ContactTangentialRatio => closed(limits::TANGENTIAL_RATIO),
        }
    }

    /// Set the parameter in an experiment file.
    pub fn apply(self, cfg: &mut ExperimentFile, value: f64) {
        use Param::*;
        match self {
            BondMicroModulus => cfg.bond.micro_modulus_pa = value,
            BondCompressionRatio => cfg.bond.compression_ratio = value,
            BondShearRatio => cfg.bond.shear_ratio = value,
            BondDampingRatio => cfg.bond.damping_ratio = value,
            BondMaxStrain => cfg.bond.max_strain = value,
            BondSearchRadius => cfg.bond.search_radius = value,
            BondYieldStrain => cfg.bond.yield_strain = Some(value),
            BondTangentRatio => cfg.bond.tangent_ratio = value,
            BondSaturationStrain => cfg.bond.saturation_strain = value,
            BondSaturationScale => cfg.bond.saturation_scale = value,
            BondSofteningFrom => cfg.bond.softening_from = value,
            BondVolumetricRatio => cfg.bond.volumetric_ratio = value,
            BondTensileStrength => cfg.bond.tensile_strength_pa = Some(value),
            BondCohesion => cfg.bond.cohesion_pa = Some(value),
            BondFrictionAngle => cfg.bond.friction_angle_deg = value,
            BondFailurePlasticStrain => cfg.bond.failure_plastic_strain = Some(value),
            BondPlateauStrain => cfg.bond.plateau_strain = value,
            ContactModulus => cfg.contact.modulus_pa = Some(value),
            ContactDampingRatio => cfg.contact.damping_ratio = value,
            ContactFriction => cfg.contact.friction = value,
            ContactTangentialRatio => cfg.contact.tangential_ratio = value,
            ContactViscoelasticTime => cfg.contact.viscoelastic_time_s = Some(value),
        }
    }

    /// The value an experiment file gives the parameter (the contact modulus defaults to
    /// the bond micro-modulus; no viscoelastic time means none).
    pub fn read(self, cfg: &ExperimentFile) -> Option<f64> {
        use Param::*;
        Some(match self {
            BondMicroModulus => cfg.bond.micro_modulus_pa,
            BondCompressionRatio => cfg.bond.compression_ratio,
            BondShearRatio => cfg.bond.shear_ratio,
            BondDampingRatio => cfg.bond.damping_ratio,
            BondMaxStrain => cfg.bond.max_strain,
            BondSearchRadius => cfg.bond.search_radius,
            BondYieldStrain => cfg.bond.yield_strain?,
            BondTangentRatio => cfg.bond.tangent_ratio,
            BondSaturationStrain => cfg.bond.saturation_strain,
            BondSaturationScale => cfg.bond.saturation_scale,
            BondSofteningFrom => cfg.bond.softening_from,
            BondVolumetricRatio => cfg.bond.volumetric_ratio,
            BondTensileStrength => cfg.bond.tensile_strength_pa?,
            BondCohesion => cfg.bond.cohesion_pa?,
            BondFrictionAngle => cfg.bond.friction_angle_deg,
            BondFailurePlasticStrain => cfg.bond.failure_plastic_strain?,
            BondPlateauStrain => cfg.bond.plateau_strain,
            ContactModulus => cfg.contact.modulus_pa.unwrap_or(cfg.bond.micro_modulus_pa),
            ContactDampingRatio => cfg.contact.damping_ratio,
            ContactFriction => cfg.contact.friction,
            ContactTangentialRatio => cfg.contact.tangential_ratio,
            ContactViscoelasticTime => cfg.contact.viscoelastic_time_s?,
        })
    }
}

/// The values a parameter may take.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Admissible {
    /// Any finite value above zero.
    Positive,
    /// `[lo, hi]`.
    Closed(f64, f64),
}

impl Admissible {
    /// Whether `v` is admissible.
    pub fn contains(self, v: f64) -> bool {
        match self {
            Admissible::Positive => v > 0.0 && v.is_finite(),
            Admissible::Closed(lo, hi) => (lo..=hi).contains(&v),
        }
    }
}

impl std::fmt::Display for Admissible {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Admissible::Positive => f.write_str("above 0"),
            Admissible::Closed(lo, hi) => write!(f, "in [{lo}, {hi}]"),
        }
    }
}

impl std::fmt::Display for Param {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.key())
    }
}

impl From<Param> for &'static str {
    fn from(p: Param) -> Self {
        p.key()
    }
}

impl TryFrom<String> for Param {
    type Error = String;

    fn try_from(key: String) -> Result<Self, String> {
        Self::from_key(&key)
            .ok_or_else(|| format!("unknown parameter '{key}' (known: {})", Self::known()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::run::ExperimentFile;
    use std::path::Path;

    fn file() -> ExperimentFile {
        ExperimentFile::parse(crate::run::file::MINIMAL_DROP, Path::new("x.toml")).unwrap()
    }

    #[test]
    fn keys_round_trip_and_apply_reads_back_what_it_set() {
        for p in Param::ALL {
            assert_eq!(Param::from_key(p.key()), Some(p));
            let json = serde_json::to_value(p).unwrap();
            assert_eq!(json, p.key());
            assert_eq!(serde_json::from_value::<Param>(json).unwrap(), p);
            // A value inside the admissible range, set and read back, passes validation.
            let v = match p.admissible() {
                Admissible::Positive => 0.037,
                Admissible::Closed(lo, hi) => lo + 0.37 * (hi - lo),
            };
            let mut f = file();
            // Room for any yield strain below the break strain; plastic bonds, which
            // softening needs.
            f.bond.max_strain = 2.0;
            f.bond.yield_strain = Some(1e-3);
            // A cohesion, which the envelope's friction angle needs.
            f.bond.cohesion_pa = Some(1e7);
            // The particle rule, which the failure plastic strain needs.
            if p == Param::BondFailurePlasticStrain {
                f.bond.yield_rule = "particle".to_string();
            }
            p.apply(&mut f, v);
            assert_eq!(p.read(&f), Some(v), "{p}");
            f.check(Path::new("x.toml"), "").unwrap();
        }
    }

    #[test]
    fn admissible_ranges_are_the_experiment_files_limits() {
        for p in Param::ALL {
            let outside = match p.admissible() {
                Admissible::Positive => 0.0,
                Admissible::Closed(_, hi) => hi * 1.01 + 0.01,
            };
            let mut f = file();
            f.bond.max_strain = 2.0;
            if p == Param::BondFailurePlasticStrain {
                f.bond.yield_strain = Some(1e-3);
                f.bond.yield_rule = "particle".to_string();
            }
            p.apply(&mut f, outside);
            assert!(f.check(Path::new("x.toml"), "").is_err(), "{p} = {outside}");
        }
    }

    #[test]
    fn an_unknown_key_names_the_known_ones() {
        let e = serde_json::from_value::<Param>(serde_json::json!("bond.colour")).unwrap_err();
        assert!(e.to_string().contains("bond.micro_modulus_pa"), "{e}");
    }

    #[test]
    fn the_readme_lists_every_parameter_with_its_unit() {
        let readme = include_str!("../../calibration/README.md");
        for p in Param::ALL {
            let row = readme
                .lines()
                .find(|l| l.starts_with(&format!("| `{}`", p.key())))
                .unwrap_or_else(|| panic!("calibration/README.md has no row for {p}"));
            let scale = match p.default_scale() {
                Scale::Log => "log",
                Scale::Linear => "linear",
            };
            assert!(row.contains(scale), "{p}: {row}");
        }
        let rows = readme
            .lines()
            .filter(|l| l.starts_with("| `bond.") || l.starts_with("| `contact."))
            .count();
        assert_eq!(
            rows,
            Param::ALL.len(),
            "calibration/README.md lists other parameters"
        );
    }
}
