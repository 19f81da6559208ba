//! Experiment files (TOML): schema and validation. Units are SI, or millimetres where a key
//! ends in `_mm`; every key is checked (unknown keys are errors), and every error names the
//! file and the field.
//!
//! The file names its test with `experiment = "tensile"` and holds that test's settings in a
//! table of the same name (`[tensile]`); in memory the two are one [`Experiment`] value, so a
//! tensile run cannot be asked for its drop height. The file layout itself is kept by a
//! private wire struct, so that every file written so far reads unchanged and a study's JSON
//! (its identity hash) stays what it was.

use crate::experiment::brazilian::BrazilianConfig;
use crate::experiment::compression::CompressionConfig;
use crate::experiment::drop::DropConfig;
use crate::experiment::oblique::ObliqueConfig;
use crate::experiment::shear::ShearConfig;
use crate::experiment::tensile::TensileConfig;
use crate::util::check::{at_least, positive, within, FieldError};
use serde::{Deserialize, Serialize};

pub use crate::experiment::drop::{MAX_BOUNCES, MAX_DROP_DURATION_S, MAX_HEIGHTS, MAX_HEIGHT_MM};
pub use crate::experiment::oblique::MAX_ANGLES;
pub use crate::experiment::{Experiment, ExperimentKind};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

pub use crate::util::check::ConfigError;

/// A TOML parse error as a one-line [`ConfigError`] naming the line (the parser's message
/// names the key).
pub fn toml_error(path: &Path, text: &str, e: &toml::de::Error) -> ConfigError {
    let field = e
        .span()
        .map(|s| format!("line {}", text[..s.start].lines().count().max(1)))
        .unwrap_or_else(|| "file".into());
    ConfigError::new(path, field, e.message().trim())
}

/// An experiment file.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(try_from = "FileShape", into = "FileShape")]
pub struct ExperimentFile {
    /// The test and its settings.
    pub experiment: Experiment,
    /// Specimen.
    pub specimen: SpecimenConfig,
    /// Particle material.
    pub material: MaterialConfig,
    /// Bond law.
    pub bond: BondConfig,
    /// Contact law (also the floor of the drop test).
    pub contact: ContactConfig,
    /// Engine settings.
    pub engine: EngineConfig,
    /// What to write besides the summary and curves.
    pub output: OutputConfig,
}

/// The file as written: the test's name and one optional table per test.
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
struct FileShape {
    experiment: String,
    specimen: SpecimenConfig,
    #[serde(default)]
    material: MaterialConfig,
    bond: BondConfig,
    #[serde(default)]
    contact: ContactConfig,
    #[serde(default)]
    engine: EngineConfig,
    tensile: Option<TensileConfig>,
    drop: Option<DropConfig>,
    shear: Option<ShearConfig>,
    // Written only when present, so that the files of the other tests (and the studies
    // holding them) keep their hash.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    oblique: Option<ObliqueConfig>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    compression: Option<CompressionConfig>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    brazilian: Option<BrazilianConfig>,
    #[serde(default)]
    output: OutputConfig,
}

impl TryFrom<FileShape> for ExperimentFile {
    type Error = FieldError;

    fn try_from(f: FileShape) -> Result<Self, FieldError> {
        let kind = ExperimentKind::from_name(&f.experiment).ok_or_else(|| {
            FieldError::new(
                "experiment",
                format!(
                    "unknown experiment '{}' (expected {})",
                    f.experiment,
                    ExperimentKind::list()
                ),
            )
        })?;
        let missing = |kind: ExperimentKind| {
            FieldError::new(kind.name(), format!("the [{kind}] table is missing"))
        };
        let experiment = match kind {
            ExperimentKind::Tensile => Experiment::Tensile(f.tensile.ok_or_else(|| missing(kind))?),
            ExperimentKind::Drop => Experiment::Drop(f.drop.ok_or_else(|| missing(kind))?),
            ExperimentKind::Shear => Experiment::Shear(f.shear.ok_or_else(|| missing(kind))?),
            ExperimentKind::Oblique => Experiment::Oblique(f.oblique.ok_or_else(|| missing(kind))?),
            ExperimentKind::Compression => {
                Experiment::Compression(f.compression.ok_or_else(|| missing(kind))?)
            }
            ExperimentKind::Brazilian => {
                Experiment::Brazilian(f.brazilian.ok_or_else(|| missing(kind))?)
            }
        };
        Ok(Self {
            experiment,
            specimen: f.specimen,
            material: f.material,
            bond: f.bond,
            contact: f.contact,
            engine: f.engine,
            output: f.output,
        })
    }
}

impl From<ExperimentFile> for FileShape {
    fn from(f: ExperimentFile) -> Self {
        let kind = f.experiment.kind();
        let (mut tensile, mut drop, mut shear, mut oblique) = (None, None, None, None);
        let (mut compression, mut brazilian) = (None, None);
        match f.experiment {
            Experiment::Tensile(t) => tensile = Some(t),
            Experiment::Drop(d) => drop = Some(d),
            Experiment::Shear(s) => shear = Some(s),
            Experiment::Oblique(o) => oblique = Some(o),
            Experiment::Compression(c) => compression = Some(c),
            Experiment::Brazilian(b) => brazilian = Some(b),
        }
        Self {
            experiment: kind.name().into(),
            specimen: f.specimen,
            material: f.material,
            bond: f.bond,
            contact: f.contact,
            engine: f.engine,
            tensile,
            drop,
            shear,
            oblique,
            compression,
            brazilian,
            output: f.output,
        }
    }
}

/// Optional outputs.
#[derive(Clone, Debug, Default, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct OutputConfig {
    /// Write a ParaView (VTK) frame every this many steps (0: none).
    pub vtk_every: u64,
}

/// Where the spheres come from and which shape is cut.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SpecimenConfig {
    /// Reuse this module file (relative to the experiment file) instead of packing.
    pub module: Option<PathBuf>,
    /// Spheres of the packed module (1: the specimen is one sphere of the shape's radius,
    /// nothing packed; give no `mean_radius_mm` then).
    pub particles: Option<usize>,
    /// Mean radius, mm.
    pub mean_radius_mm: Option<f64>,
    /// Radius spread (±, relative).
    #[serde(default = "default_spread")]
    pub spread: f64,
    /// Packing seed.
    #[serde(default = "default_seed")]
    pub seed: u64,
    /// Module box side ratios.
    #[serde(default = "default_aspect")]
    pub aspect: [f64; 3],
    /// Shape name (as `demcal cut`).
    pub shape: String,
    /// Shape dimensions (`_mm` keys in millimetres).
    #[serde(default)]
    pub dims: BTreeMap<String, f64>,
    /// Rotations of the module before cutting, `axis:degrees`.
    #[serde(default)]
    pub rotate: Vec<String>,
    /// Specimens cut at different places of the module (the thesis, Aidi 2009, asks for at
    /// least 5); each is tested, the summary gives each and their mean and standard deviation.
    #[serde(default = "one_replica")]
    pub replicas: usize,
}

fn one_replica() -> usize {
    1
}
/// The thesis's radius spread (±5 %).
fn default_spread() -> f64 {
    0.05
}
fn default_seed() -> u64 {
    1
}
fn default_aspect() -> [f64; 3] {
    [1.0, 1.0, 1.0]
}

/// Particle material.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct MaterialConfig {
    /// Density, kg/m³.
    pub density_kg_per_m3: f64,
}

impl Default for MaterialConfig {
    /// Steel.
    fn default() -> Self {
        Self {
            density_kg_per_m3: 7850.0,
        }
    }
}

/// Bond law.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct BondConfig {
    /// Bond search radius factor (bond pairs closer than this × (r_i + r_j)).
    pub search_radius: f64,
    /// Micro-modulus E_b, Pa.
    pub micro_modulus_pa: f64,
    /// k_c / k_t.
    #[serde(default = "one")]
    pub compression_ratio: f64,
    /// κ = k_s / k_t.
    #[serde(default = "half")]
    pub shear_ratio: f64,
    /// Damping ratio ζ.
    #[serde(default = "default_damping_ratio")]
    pub damping_ratio: f64,
    /// Tensile strain limit ε_max (of the total strain, plastic part included).
    pub max_strain: f64,
    /// Elastic–plastic bonds: elastic strain at first yield ε_y (absent: elastic bonds).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub yield_strain: Option<f64>,
    /// What yields: `"bond"` (each bond on its own strain, the default) or `"particle"`
    /// (each particle on its bonds' deviatoric state; `yield_strain` is then the
    /// equivalent deviatoric strain at first yield, `(1 + ν) σ_y / E`).
    #[serde(default = "bond_rule", skip_serializing_if = "is_bond_rule")]
    pub yield_rule: String,
    /// Particle yield rule: which stress the hardening law bounds, `"nominal"` (force per
    /// initial area, the default) or `"true"` (force per current area: the yield strain of
    /// a particle that has yielded is scaled by `exp(−ε̄)`, and a bar necks by itself).
    #[serde(default = "nominal", skip_serializing_if = "is_nominal")]
    pub yield_stress: String,
    /// Particle yield rule: a bond breaks once either member's net equivalent plastic strain
    /// (in the rule's equivalent measure) passes this (absent: on `max_strain` alone).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub failure_plastic_strain: Option<f64>,
    /// Linear hardening: tangent-to-elastic stiffness ratio after yield, in [0, 1).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub tangent_ratio: f64,
    /// Voce hardening: the yield strain's rise at saturation (0: bilinear).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub saturation_strain: f64,
    /// Voce hardening: accumulated plastic strain over which it saturates (by 1 − 1/e).
    #[serde(
        default = "default_saturation_scale",
        skip_serializing_if = "is_default_saturation_scale"
    )]
    pub saturation_scale: f64,
    /// Yield plateau: the accumulated plastic strain over which the yield strain stays at
    /// `yield_strain` before hardening starts (a Lüders plateau; 0: none).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub plateau_strain: f64,
    /// Softening: the accumulated plastic strain from which the bond carries less and less
    /// of its force (none at ε_max), as a fraction of `max_strain`, in (0, 1] (1: none).
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub softening_from: f64,
    /// Many-body volumetric modulus over the micro-modulus, `K_v / E_b` (0: off); raises
    /// Poisson's ratio.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub volumetric_ratio: f64,
    /// Re-bonding: an unbonded pair pressed together past this overlap, as a fraction of
    /// r_i + r_j, gets a new unstrained bond (absent: never).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rebond_overlap: Option<f64>,
    /// Strength envelope: tensile strength σ_t of the normal spring's stress, Pa (absent:
    /// tension breaks on `max_strain` alone).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tensile_strength_pa: Option<f64>,
    /// Strength envelope: cohesion c, the shear strength at zero normal stress, Pa (absent:
    /// no shear failure).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cohesion_pa: Option<f64>,
    /// Strength envelope: friction angle φ of the shear line `c + σ_c tan φ`, degrees.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub friction_angle_deg: f64,
}

impl BondConfig {
    /// The elastic–plastic law the keys describe, if `yield_strain` is given.
    pub fn plasticity(&self) -> Option<crate::dem::BondPlasticity> {
        self.yield_strain
            .map(|yield_strain| crate::dem::BondPlasticity {
                yield_strain,
                tangent_ratio: self.tangent_ratio,
                saturation_strain: self.saturation_strain,
                saturation_scale: self.saturation_scale,
                softening_from: self.softening_from,
                plateau_strain: self.plateau_strain,
            })
    }

    /// The strength envelope the keys describe, if `tensile_strength_pa` or `cohesion_pa`
    /// is given.
    pub fn strength(&self) -> Option<crate::dem::BondStrength> {
        if self.tensile_strength_pa.is_none() && self.cohesion_pa.is_none() {
            return None;
        }
        Some(crate::dem::BondStrength {
            tensile: self.tensile_strength_pa.unwrap_or(f64::INFINITY),
            cohesion: self.cohesion_pa.unwrap_or(f64::INFINITY),
            friction: self.friction_angle_deg.to_radians().tan(),
        })
    }
}

// Optional keys are written only when set, so that files without them keep their hash.
/// A yield rule named in a file (`bond.yield_rule`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum YieldRuleName {
    /// `"bond"`: each bond on its own strain.
    Bond,
    /// `"particle"`: each particle on its bonds' deviatoric state.
    Particle,
}

fn bond_rule() -> String {
    "bond".to_string()
}

fn is_bond_rule(v: &str) -> bool {
    v == "bond"
}

fn nominal() -> String {
    "nominal".to_string()
}

fn is_nominal(v: &str) -> bool {
    v == "nominal"
}

impl BondConfig {
    /// The yield rule `bond.yield_rule` names (a field error for any other name).
    pub fn yield_rule_name(&self) -> Result<YieldRuleName, FieldError> {
        match self.yield_rule.as_str() {
            "bond" => Ok(YieldRuleName::Bond),
            "particle" => Ok(YieldRuleName::Particle),
            other => Err(FieldError::new(
                "bond.yield_rule",
                format!("give \"bond\" or \"particle\", got \"{other}\""),
            )),
        }
    }

    /// The stress `bond.yield_stress` names (a field error for any other name).
    pub fn yield_stress(&self) -> Result<crate::dem::YieldStress, FieldError> {
        match self.yield_stress.as_str() {
            "nominal" => Ok(crate::dem::YieldStress::Nominal),
            "true" => Ok(crate::dem::YieldStress::True),
            other => Err(FieldError::new(
                "bond.yield_stress",
                format!("give \"nominal\" or \"true\", got \"{other}\""),
            )),
        }
    }
}

fn is_zero(v: &f64) -> bool {
    *v == 0.0
}
fn default_saturation_scale() -> f64 {
    0.05
}
fn is_default_saturation_scale(v: &f64) -> bool {
    *v == default_saturation_scale()
}

fn one() -> f64 {
    1.0
}
fn is_one(v: &f64) -> bool {
    *v == 1.0
}
fn half() -> f64 {
    0.5
}
/// Damping ratio of bonds and contacts when a file gives none.
fn default_damping_ratio() -> f64 {
    0.1
}

/// Which contact law unbonded pairs and the floor follow.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ContactLawName {
    /// Linear spring-dashpot (the thesis, Aidi 2009, eq. 2.20).
    #[default]
    Linear,
    /// Hertz–Mindlin.
    Hertz,
}

/// Contact law: linear spring-dashpot, or Hertz–Mindlin.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct ContactConfig {
    /// `linear` (default) or `hertz`.
    pub law: ContactLawName,
    /// Linear: contact micro-modulus E_c, Pa; Hertz: Young's modulus of the particles, Pa
    /// (default: the bond micro-modulus).
    pub modulus_pa: Option<f64>,
    /// Hertz: Poisson's ratio of the particles.
    pub poisson_ratio: f64,
    /// Viscoelastic damping time A, s: dashpots `γ = A k(δ)` instead of the damping ratio
    /// (with Hertz, a restitution that falls with the impact speed).
    pub viscoelastic_time_s: Option<f64>,
    /// Damping ratio ζ.
    pub damping_ratio: f64,
    /// Coulomb friction μ (static = dynamic).
    pub friction: f64,
    /// Linear law: tangential-to-normal stiffness ratio k_t / k_n (default 2/7, for which a
    /// sphere's tangential and normal contact oscillations have one period). Written only
    /// when set otherwise, so that files without it keep their hash.
    #[serde(skip_serializing_if = "is_default_tangential_ratio")]
    pub tangential_ratio: f64,
}

/// The default tangential-to-normal contact stiffness ratio.
pub const DEFAULT_TANGENTIAL_RATIO: f64 = 2.0 / 7.0;

fn is_default_tangential_ratio(r: &f64) -> bool {
    *r == DEFAULT_TANGENTIAL_RATIO
}

impl Default for ContactConfig {
    fn default() -> Self {
        Self {
            law: ContactLawName::Linear,
            modulus_pa: None,
            poisson_ratio: 0.3,
            viscoelastic_time_s: None,
            damping_ratio: default_damping_ratio(),
            friction: 0.3,
            tangential_ratio: DEFAULT_TANGENTIAL_RATIO,
        }
    }
}

/// Engine settings.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct EngineConfig {
    /// Fraction of the critical time step used.
    pub safety_factor: f64,
    /// Cundall local damping α.
    pub local_damping: f64,
    /// Density scaling factor.
    pub mass_scale: f64,
}

impl Default for EngineConfig {
    fn default() -> Self {
        Self {
            safety_factor: half(),
            local_damping: 0.0,
            mass_scale: one(),
        }
    }
}

/// The most replicas a file may ask for.
pub const MAX_REPLICAS: usize = 1000;

/// The ranges that validation accepts for the bounded micro-parameters (inclusive), shared
/// with the calibration layer's parameter list so that no trial is refused for its values.
pub mod limits {
    /// Bond search radius factor: at least touching, at most three diameters.
    pub const SEARCH_RADIUS: (f64, f64) = (1.0, 3.0);
    /// Bond shear-to-normal stiffness ratio κ.
    pub const SHEAR_RATIO: (f64, f64) = (0.0, 10.0);
    /// Bond damping ratio ζ (up to critical).
    pub const BOND_DAMPING_RATIO: (f64, f64) = (0.0, 1.0);
    /// Contact damping ratio ζ (below critical).
    pub const CONTACT_DAMPING_RATIO: (f64, f64) = (0.0, 0.99);
    /// Coulomb friction μ.
    pub const FRICTION: (f64, f64) = (0.0, 10.0);
    /// Contact tangential-to-normal stiffness ratio.
    pub const TANGENTIAL_RATIO: (f64, f64) = (0.01, 10.0);
    /// Elastic–plastic bonds' initial yield strain ε_y (below `max_strain` too).
    pub const YIELD_STRAIN: (f64, f64) = (1e-6, 1.0);
    /// Linear hardening's tangent-to-elastic stiffness ratio.
    pub const TANGENT_RATIO: (f64, f64) = (0.0, 0.99);
    /// Voce hardening's rise of the yield strain.
    pub const SATURATION_STRAIN: (f64, f64) = (0.0, 1.0);
    /// Voce hardening's saturation scale (accumulated plastic strain).
    pub const SATURATION_SCALE: (f64, f64) = (1e-6, 10.0);
    /// Yield plateau (accumulated plastic strain).
    pub const PLATEAU_STRAIN: (f64, f64) = (0.0, 1.0);
    /// `bond.failure_plastic_strain`.
    pub const FAILURE_PLASTIC_STRAIN: (f64, f64) = (1e-4, 100.0);
    /// Softening's start as a fraction of the break strain (1: none).
    pub const SOFTENING_FROM: (f64, f64) = (1e-3, 1.0);
    /// Volumetric-to-micro modulus ratio `K_v / E_b`: 0 (off) to well past what ν = 0.45
    /// needs.
    pub const VOLUMETRIC_RATIO: (f64, f64) = (0.0, 20.0);
    /// Bond strengths of the envelope, Pa: from soft gels to well past the strongest fibres
    /// (~1e10 Pa).
    pub const STRENGTH: (f64, f64) = (1.0, 1e12);
    /// Friction angle of the bond envelope, degrees (tan φ finite).
    pub const FRICTION_ANGLE_DEG: (f64, f64) = (0.0, 80.0);
    /// Micro-moduli and contact moduli, Pa: from soft gels to well past diamond (1.2e12 Pa).
    pub const MODULUS: (f64, f64) = (1.0, 1e14);
    /// Particle density, kg/m³: from aerogels to well past osmium (2.3e4 kg/m³).
    pub const DENSITY: (f64, f64) = (0.1, 1e5);
}

impl ExperimentFile {
    /// Read and validate an experiment file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text =
            crate::util::read_text_file(path).map_err(|e| ConfigError::new(path, "file", e))?;
        Self::parse(&text, path)
    }

    /// Parse and validate experiment TOML; `path` names it in errors.
    pub fn parse(text: &str, path: &Path) -> Result<Self, ConfigError> {
        // Through the wire struct, so that a missing table names its field, not a line.
        let shape: FileShape = toml::from_str(text).map_err(|e| toml_error(path, text, &e))?;
        let cfg = ExperimentFile::try_from(shape).map_err(|e| e.in_file(path, ""))?;
        cfg.check(path, "")?;
        Ok(cfg)
    }

    /// The specimen's shape from `specimen.shape` and `specimen.dims`.
    pub fn shape(&self) -> Result<crate::specimen::shapes::Shape, FieldError> {
        let dims: Vec<(String, f64)> = self
            .specimen
            .dims
            .iter()
            .map(|(k, v)| (k.clone(), *v))
            .collect();
        crate::specimen::shapes::Shape::from_name(&self.specimen.shape, &dims)
            .map_err(|e| FieldError::new("specimen.shape", e))
    }

    /// Which kind of test the file asks for.
    pub fn kind(&self) -> ExperimentKind {
        self.experiment.kind()
    }

    /// Validate a file built in memory (e.g. from a study); errors name `file` and the
    /// field under `prefix`.
    pub fn check(&self, file: &Path, prefix: &str) -> Result<(), ConfigError> {
        self.validate().map_err(|e| e.in_file(file, prefix))
    }

    fn validate(&self) -> Result<(), FieldError> {
        self.validate_specimen()?;
        // The shape and whether the test takes it, before anything is packed.
        self.experiment.test().check_shape(&self.shape()?)?;
        let range = |field: &str, v: f64, (lo, hi): (f64, f64)| within(field, v, lo, hi);
        range(
            "material.density_kg_per_m3",
            self.material.density_kg_per_m3,
            limits::DENSITY,
        )?;
        self.bond.validate()?;
        self.contact.validate()?;
        let e = &self.engine;
        within("engine.safety_factor", e.safety_factor, 1e-6, 1.0)?;
        within("engine.local_damping", e.local_damping, 0.0, 0.99)?;
        positive("engine.mass_scale", e.mass_scale)?;
        self.experiment.test().validate()
    }

    fn validate_specimen(&self) -> Result<(), FieldError> {
        let s = &self.specimen;
        if s.module.is_none() {
            match (s.particles, s.mean_radius_mm) {
                // One sphere of the shape's radius (checked against the shape when built).
                (Some(1), None) => {}
                (Some(n), Some(r)) => {
                    at_least("specimen.particles", n as u64, 2)?;
                    positive("specimen.mean_radius_mm", r)?;
                }
                _ => {
                    return Err(FieldError::new(
                        "specimen",
                        "give either module or particles and mean_radius_mm",
                    ))
                }
            }
        }
        within("specimen.spread", s.spread, 0.0, 0.99)?;
        at_least("specimen.replicas", s.replicas as u64, 1)?;
        // Far beyond the thesis's five; a bound keeps a typo from sizing an allocation.
        if s.replicas > MAX_REPLICAS {
            return Err(FieldError::new(
                "specimen.replicas",
                format!("at most {MAX_REPLICAS}, got {}", s.replicas),
            ));
        }
        Ok(())
    }
}

impl BondConfig {
    /// Check the bond law's keys (fields under `bond.`).
    fn validate(&self) -> Result<(), FieldError> {
        let range = |field: &str, v: f64, (lo, hi): (f64, f64)| within(field, v, lo, hi);
        let b = self;
        range("bond.search_radius", b.search_radius, limits::SEARCH_RADIUS)?;
        range("bond.micro_modulus_pa", b.micro_modulus_pa, limits::MODULUS)?;
        positive("bond.compression_ratio", b.compression_ratio)?;
        range("bond.shear_ratio", b.shear_ratio, limits::SHEAR_RATIO)?;
        range(
            "bond.damping_ratio",
            b.damping_ratio,
            limits::BOND_DAMPING_RATIO,
        )?;
        positive("bond.max_strain", b.max_strain)?;
        if let Some(y) = b.yield_strain {
            range("bond.yield_strain", y, limits::YIELD_STRAIN)?;
            if y >= b.max_strain {
                return Err(FieldError::new(
                    "bond.yield_strain",
                    format!(
                        "must be below bond.max_strain ({}): the bond would break before it yields, got {y}",
                        b.max_strain
                    ),
                ));
            }
        }
        if b.tangent_ratio < 0.0 {
            return Err(FieldError::new(
                "bond.tangent_ratio",
                format!(
                    "must be >= 0: the hardening law rises (bond.softening_from softens a bond), got {}",
                    b.tangent_ratio
                ),
            ));
        }
        range("bond.tangent_ratio", b.tangent_ratio, limits::TANGENT_RATIO)?;
        if b.saturation_strain < 0.0 {
            return Err(FieldError::new(
                "bond.saturation_strain",
                format!(
                    "must be >= 0: Voce hardening saturates upwards, got {}",
                    b.saturation_strain
                ),
            ));
        }
        range(
            "bond.saturation_strain",
            b.saturation_strain,
            limits::SATURATION_STRAIN,
        )?;
        range(
            "bond.saturation_scale",
            b.saturation_scale,
            limits::SATURATION_SCALE,
        )?;
        range(
            "bond.softening_from",
            b.softening_from,
            limits::SOFTENING_FROM,
        )?;
        let rule = b.yield_rule_name()?;
        if rule == YieldRuleName::Particle && b.yield_strain.is_none() {
            return Err(FieldError::new(
                "bond.yield_rule",
                "the particle rule yields elastic-plastic bonds only: give bond.yield_strain too",
            ));
        }
        if b.yield_stress()? == crate::dem::YieldStress::True && rule != YieldRuleName::Particle {
            return Err(FieldError::new(
                "bond.yield_stress",
                "a yield surface on the true stress is built for the particle rule only: give bond.yield_rule = \"particle\" too",
            ));
        }
        if let Some(f) = b.failure_plastic_strain {
            if rule != YieldRuleName::Particle {
                return Err(FieldError::new(
                    "bond.failure_plastic_strain",
                    "breaks bonds of the particle yield rule only: give bond.yield_rule = \"particle\" too",
                ));
            }
            range(
                "bond.failure_plastic_strain",
                f,
                limits::FAILURE_PLASTIC_STRAIN,
            )?;
        }
        range(
            "bond.plateau_strain",
            b.plateau_strain,
            limits::PLATEAU_STRAIN,
        )?;
        if b.plateau_strain > 0.0 && b.yield_strain.is_none() {
            return Err(FieldError::new(
                "bond.plateau_strain",
                "a yield plateau needs elastic-plastic bonds: give bond.yield_strain too, or 0",
            ));
        }
        if b.softening_from < 1.0 && rule == YieldRuleName::Particle {
            return Err(FieldError::new(
                "bond.softening_from",
                "softening is not yet built for the particle rule: give 1 (no softening)",
            ));
        }
        if b.softening_from < 1.0 && b.yield_strain.is_none() {
            return Err(FieldError::new(
                "bond.softening_from",
                format!(
                    "softens elastic-plastic bonds only: give bond.yield_strain too, or 1 (no softening), got {}",
                    b.softening_from
                ),
            ));
        }
        range(
            "bond.volumetric_ratio",
            b.volumetric_ratio,
            limits::VOLUMETRIC_RATIO,
        )?;
        if let Some(o) = b.rebond_overlap {
            within("bond.rebond_overlap", o, 1e-6, 0.5)?;
        }
        for (field, strength) in [
            ("bond.tensile_strength_pa", b.tensile_strength_pa),
            ("bond.cohesion_pa", b.cohesion_pa),
        ] {
            if let Some(v) = strength {
                range(field, v, limits::STRENGTH)?;
            }
        }
        range(
            "bond.friction_angle_deg",
            b.friction_angle_deg,
            limits::FRICTION_ANGLE_DEG,
        )?;
        if b.friction_angle_deg > 0.0 && b.cohesion_pa.is_none() {
            return Err(FieldError::new(
                "bond.friction_angle_deg",
                format!(
                    "is the slope of the shear envelope: give bond.cohesion_pa too, or 0, got {}",
                    b.friction_angle_deg
                ),
            ));
        }
        Ok(())
    }
}

impl ContactConfig {
    /// Check the contact law's keys (fields under `contact.`).
    fn validate(&self) -> Result<(), FieldError> {
        let range = |field: &str, v: f64, (lo, hi): (f64, f64)| within(field, v, lo, hi);
        let c = self;
        if let Some(m) = c.modulus_pa {
            range("contact.modulus_pa", m, limits::MODULUS)?;
        }
        within("contact.poisson_ratio", c.poisson_ratio, -0.99, 0.49)?;
        if let Some(a) = c.viscoelastic_time_s {
            positive("contact.viscoelastic_time_s", a)?;
        }
        range(
            "contact.damping_ratio",
            c.damping_ratio,
            limits::CONTACT_DAMPING_RATIO,
        )?;
        range("contact.friction", c.friction, limits::FRICTION)?;
        range(
            "contact.tangential_ratio",
            c.tangential_ratio,
            limits::TANGENTIAL_RATIO,
        )?;
        Ok(())
    }
}

/// A small valid drop-test file, for tests of the layers that build on experiment files.
#[cfg(test)]
pub(crate) const MINIMAL_DROP: &str = r#"
experiment = "drop"
[specimen]
particles = 100
mean_radius_mm = 0.5
shape = "sphere"
dims = { radius_mm = 2 }
[bond]
search_radius = 1.1
micro_modulus_pa = 2e11
max_strain = 0.002
[drop]
height_mm = 10
"#;

#[cfg(test)]
mod tests {
    use super::*;

    const MINIMAL: &str = MINIMAL_DROP;

    fn parse(text: &str) -> Result<ExperimentFile, ConfigError> {
        ExperimentFile::parse(text, Path::new("x.toml"))
    }

    #[test]
    fn the_named_test_carries_its_table_and_the_defaults() {
        let f = parse(MINIMAL).unwrap();
        assert_eq!(f.kind(), ExperimentKind::Drop);
        let Experiment::Drop(d) = &f.experiment else {
            panic!("not a drop test");
        };
        assert_eq!((d.height_mm, d.bounces, d.skip_flight), (10.0, 3, true));
        assert_eq!(f.contact, ContactConfig::default());
        assert_eq!(f.engine, EngineConfig::default());
        assert_eq!(f.bond.damping_ratio, 0.1);
        assert_eq!(f.specimen.spread, 0.05);
    }

    #[test]
    fn the_file_layout_survives_a_round_trip() {
        let f = parse(MINIMAL).unwrap();
        let json = serde_json::to_value(&f).unwrap();
        assert_eq!(json["experiment"], "drop");
        // Every test's table is written, the others as null (the study hash depends on it).
        assert!(json["tensile"].is_null() && json["shear"].is_null());
        assert_eq!(json["drop"]["height_mm"], 10.0);
        let back: ExperimentFile = serde_json::from_value(json).unwrap();
        assert_eq!(back, f);
    }

    #[test]
    fn a_missing_table_an_unknown_test_and_a_bad_value_name_their_field() {
        let e = parse(&MINIMAL.replace("[drop]\nheight_mm = 10", ""))
            .unwrap_err()
            .to_string();
        assert!(e.contains("the [drop] table is missing"), "{e}");
        let e = parse(&MINIMAL.replace("\"drop\"", "\"charpy\""))
            .unwrap_err()
            .to_string();
        assert!(e.contains("unknown experiment 'charpy'"), "{e}");
        assert!(
            e.contains("tensile, drop, shear, oblique, compression or brazilian"),
            "{e}"
        );
        let e = parse(&MINIMAL.replace("search_radius = 1.1", "search_radius = 0.5"))
            .unwrap_err()
            .to_string();
        assert_eq!(e, "x.toml: bond.search_radius: must be in [1, 3], got 0.5");
        let e = parse(&format!("{MINIMAL}\n[contact]\nlaw = \"jkr\"\n"))
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("x.toml: line "), "{e}");
        assert!(e.contains("jkr"), "{e}");
    }

    #[test]
    fn kinds_round_trip_through_their_names() {
        for k in ExperimentKind::ALL {
            assert_eq!(ExperimentKind::from_name(k.name()), Some(k));
            assert_eq!(serde_json::to_value(k).unwrap(), k.name());
        }
        assert_eq!(
            ExperimentKind::list(),
            "tensile, drop, shear, oblique, compression or brazilian"
        );
    }
}
