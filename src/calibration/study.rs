//! Studies (`calibration/*.toml`): which micro-parameters vary and within which bounds, the
//! values fixed for the rest, the experiments, and the optimiser with its budget.

use super::param::{Param, Scale};
use super::target::{Target, TargetData};
use crate::run::check::positive;
use crate::run::file::toml_error;
use crate::run::{ConfigError, ExperimentFile, ExperimentKind};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The study used when `calibrate` is given no `--config`: a small tensile bar and a small
/// drop sphere, each parameter varied only when the target has the data that identify it.
pub const DEFAULT_STUDY: &str = include_str!("../../calibration/default.toml");

/// Name under which the default study is reported.
pub const DEFAULT_STUDY_PATH: &str = "calibration/default.toml";

/// The narrowest range a varied parameter may have, relative to its bounds' size (on a log
/// scale, the log of their ratio): below it the optimiser's transform has no representable
/// point between them and its difference steps vanish.
pub const MIN_RELATIVE_RANGE: f64 = 1e-6;

/// Optimisation method.
#[derive(Clone, Copy, Debug, Deserialize, Serialize, PartialEq, Eq)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// Gauss–Newton with Levenberg–Marquardt damping on a finite-difference Jacobian.
    GaussNewton,
    /// Nelder–Mead simplex (derivative-free).
    NelderMead,
    /// A space-filling first stage (a Latin hypercube over the bounds, run in parallel),
    /// then Levenberg–Marquardt from its best points in turn.
    DesignLm,
}

impl Method {
    /// The name used in files and the database.
    pub fn name(self) -> &'static str {
        match self {
            Method::GaussNewton => "gauss-newton",
            Method::NelderMead => "nelder-mead",
            Method::DesignLm => "design-lm",
        }
    }
}

/// How Levenberg–Marquardt gets its Jacobian after an accepted step.
#[derive(Clone, Copy, Debug, Default, Deserialize, Serialize, PartialEq, Eq)]
#[serde(rename_all = "kebab-case")]
pub enum JacobianUpdate {
    /// A forward-difference Jacobian at every accepted point (`p` trials, in parallel).
    #[default]
    Difference,
    /// Broyden's rank-one update from the step and the residuals' change (no trials); a
    /// difference Jacobian is taken where a step on an updated one fails, and at the point
    /// where the optimiser stops, whose intervals the report gives.
    Broyden,
}

impl JacobianUpdate {
    fn is_difference(&self) -> bool {
        *self == JacobianUpdate::Difference
    }
}

/// Optimiser settings.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct OptimiserConfig {
    /// Method.
    #[serde(default = "gauss_newton")]
    pub method: Method,
    /// Most trials (distinct parameter vectors) the study may run.
    #[serde(default = "max_trials")]
    pub max_trials: usize,
    /// Stop when the root of the summed squared residuals is at most this (residuals are in
    /// units of their tolerance, so 0.25 means well inside every tolerance).
    #[serde(default = "stop_at")]
    pub stop_at: f64,
    /// Finite-difference step: relative for log-scaled parameters, a fraction of the range
    /// for linear ones.
    #[serde(default = "fd_step")]
    pub step: f64,
    /// Stop when an accepted step lowers the cost by less than this fraction.
    #[serde(default = "stagnation")]
    pub stagnation: f64,
    /// Points of the space-filling first stage of `design-lm` (the start point comes on
    /// top); default: 2 per parameter, and at least 4.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub design_points: Option<usize>,
    /// Levenberg–Marquardt runs of `design-lm`, from the best first-stage points in turn,
    /// while one stops short of `stop_at` (a local minimum, stagnation); default 1.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub starts: Option<usize>,
    /// How Levenberg–Marquardt (`gauss-newton`, and the second stage of `design-lm`) gets
    /// its Jacobian after an accepted step.
    #[serde(default, skip_serializing_if = "JacobianUpdate::is_difference")]
    pub jacobian: JacobianUpdate,
    /// Worker tasks (trials run at once); not part of the study's identity.
    #[serde(default, skip_serializing)]
    pub workers: Option<usize>,
}

fn gauss_newton() -> Method {
    Method::GaussNewton
}
fn max_trials() -> usize {
    40
}
fn stop_at() -> f64 {
    0.25
}
fn fd_step() -> f64 {
    0.03
}
fn stagnation() -> f64 {
    1e-3
}

impl OptimiserConfig {
    /// Points of the space-filling first stage for `parameters` varied parameters.
    pub fn design_size(&self, parameters: usize) -> usize {
        self.design_points
            .unwrap_or((2 * parameters).max(4))
            .min(self.max_trials.saturating_sub(1).max(1))
    }
}

impl Default for OptimiserConfig {
    fn default() -> Self {
        Self {
            method: gauss_newton(),
            max_trials: max_trials(),
            stop_at: stop_at(),
            step: fd_step(),
            stagnation: stagnation(),
            design_points: None,
            starts: None,
            jacobian: JacobianUpdate::default(),
            workers: None,
        }
    }
}

/// One varied parameter.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Parameter {
    /// Which parameter.
    pub name: Param,
    /// Lower bound (SI).
    pub min: f64,
    /// Upper bound (SI).
    pub max: f64,
    /// Start value; default: the analytic estimate from the target, else the experiment
    /// file's value.
    #[serde(default)]
    pub start: Option<f64>,
    /// Scale; default by parameter.
    #[serde(default)]
    pub scale: Option<Scale>,
    /// Vary only when the target has these data; otherwise the parameter keeps its
    /// experiment-file value. Resolved when the study is read (always None after).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub when: Option<TargetData>,
    /// Set the parameter only in these experiments; default: all. Keeps, e.g., the noisy
    /// rebound out of the stiffness column of the Jacobian.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub experiments: Option<Vec<ExperimentKind>>,
    /// This parameter's finite-difference step, instead of the optimiser's `step` (same
    /// meaning). A search radius changes the bond network in steps: its difference must
    /// span enough bond changes to see the trend, not the last bond.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub step: Option<f64>,
}

impl Parameter {
    /// A parameter varied between `min` and `max` on `scale`, everywhere, from the default
    /// start (for tests of the layers that take parameters).
    #[cfg(test)]
    pub(crate) fn bounded(name: Param, min: f64, max: f64, scale: Scale) -> Self {
        Self {
            name,
            min,
            max,
            start: None,
            scale: Some(scale),
            when: None,
            experiments: None,
            step: None,
        }
    }

    /// Whether the parameter is set in experiments of this kind.
    pub fn applies_to(&self, kind: ExperimentKind) -> bool {
        self.experiments
            .as_ref()
            .is_none_or(|list| list.contains(&kind))
    }
}

/// A `[[parameter]]` table as written: names as strings, so that an unknown one is reported
/// at its field.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ParameterFile {
    name: String,
    min: f64,
    max: f64,
    #[serde(default)]
    start: Option<f64>,
    #[serde(default)]
    scale: Option<Scale>,
    #[serde(default)]
    when: Option<When>,
    #[serde(default)]
    experiments: Option<Vec<String>>,
    #[serde(default)]
    step: Option<f64>,
}

/// `when = "rebound"` or `when = ["rebound", "oblique"]`: vary when the target has any.
#[derive(Clone, Debug, Deserialize)]
#[serde(untagged)]
enum When {
    One(String),
    Any(Vec<String>),
}

impl When {
    fn names(&self) -> Vec<String> {
        match self {
            When::One(n) => vec![n.clone()],
            When::Any(ns) => ns.clone(),
        }
    }
}

/// A study file as written.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct StudyFile {
    name: Option<String>,
    #[serde(default)]
    optimiser: OptimiserConfig,
    #[serde(rename = "parameter", default)]
    parameters: Vec<ParameterFile>,
    #[serde(default)]
    fixed: BTreeMap<String, f64>,
    experiments: BTreeMap<String, toml::Value>,
}

/// A resolved study: experiments read and validated, parameters checked, fixed values and
/// the target's density applied. Its JSON form (without the worker count) is the study's
/// identity: its hash decides which stored trials may be reused.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(from = "StudyJson", into = "StudyJson")]
pub struct Study {
    /// Study name from the file (the CLI may override it).
    pub name: Option<String>,
    /// Optimiser settings.
    pub optimiser: OptimiserConfig,
    /// Varied parameters, in order.
    pub parameters: Vec<Parameter>,
    /// The experiments the target has data for, one per kind.
    pub experiments: BTreeMap<ExperimentKind, ExperimentFile>,
}

/// The stored form of a study: one field per experiment kind. Tensile and drop are always
/// written (null when absent), as before shear became calibratable, so that stored studies
/// keep their hash; kinds added since are written only when present.
#[derive(Clone, Debug, Deserialize, Serialize)]
struct StudyJson {
    name: Option<String>,
    optimiser: OptimiserConfig,
    parameters: Vec<Parameter>,
    tensile: Option<ExperimentFile>,
    drop: Option<ExperimentFile>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    shear: Option<ExperimentFile>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    oblique: Option<ExperimentFile>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    compression: Option<ExperimentFile>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    brazilian: Option<ExperimentFile>,
}

impl StudyJson {
    /// The stored slot of one kind's experiment file: every kind has one, and the match
    /// keeps a new kind from being forgotten here.
    fn slot(&mut self, kind: ExperimentKind) -> &mut Option<ExperimentFile> {
        match kind {
            ExperimentKind::Tensile => &mut self.tensile,
            ExperimentKind::Drop => &mut self.drop,
            ExperimentKind::Shear => &mut self.shear,
            ExperimentKind::Oblique => &mut self.oblique,
            ExperimentKind::Compression => &mut self.compression,
            ExperimentKind::Brazilian => &mut self.brazilian,
        }
    }
}

impl From<StudyJson> for Study {
    fn from(mut j: StudyJson) -> Self {
        let experiments = ExperimentKind::ALL
            .into_iter()
            .filter_map(|kind| j.slot(kind).take().map(|f| (f.kind(), f)))
            .collect();
        Self {
            name: j.name,
            optimiser: j.optimiser,
            parameters: j.parameters,
            experiments,
        }
    }
}

impl From<Study> for StudyJson {
    fn from(s: Study) -> Self {
        let mut j = Self {
            name: s.name,
            optimiser: s.optimiser,
            parameters: s.parameters,
            tensile: None,
            drop: None,
            shear: None,
            oblique: None,
            compression: None,
            brazilian: None,
        };
        for (kind, file) in s.experiments {
            *j.slot(kind) = Some(file);
        }
        j
    }
}

fn err(file: &Path, field: impl Into<String>, message: impl Into<String>) -> ConfigError {
    ConfigError::new(file, field, message)
}

/// The kinds named in a list, or the error naming the first unknown one.
fn kinds(list: &[String]) -> Result<Vec<ExperimentKind>, String> {
    list.iter()
        .map(|name| {
            ExperimentKind::from_name(name).ok_or_else(|| {
                format!(
                    "unknown experiment '{name}' (expected {})",
                    ExperimentKind::list()
                )
            })
        })
        .collect()
}

impl Study {
    /// Read a study file (`path`) for `target`.
    pub fn load(path: &Path, target: &Target) -> Result<Self, ConfigError> {
        let text = crate::util::read_text_file(path).map_err(|e| err(path, "file", e))?;
        Self::parse(&text, path, target)
    }

    /// Parse a study; `path` names it in errors and anchors relative experiment paths.
    pub fn parse(text: &str, path: &Path, target: &Target) -> Result<Self, ConfigError> {
        let file: StudyFile = toml::from_str(text).map_err(|e| toml_error(path, text, &e))?;
        let base = path.parent().unwrap_or(Path::new(".")).to_path_buf();
        check_optimiser(&file.optimiser, path)?;
        let mut experiments = read_experiments(&file, &base, path, target)?;
        let fixed = read_fixed(&file, path)?;
        for cfg in experiments.values_mut() {
            settle(cfg, &base, &fixed, target, path)?;
        }
        let mut parameters: Vec<Parameter> = Vec::new();
        for (i, p) in file.parameters.iter().enumerate() {
            if let Some(parameter) = read_parameter(i, p, &file, &parameters, path, target)? {
                parameters.push(parameter);
            }
        }
        if parameters.is_empty() {
            return Err(err(
                path,
                "parameter",
                "no parameter to vary for this target",
            ));
        }
        Ok(Study {
            name: file.name,
            optimiser: file.optimiser,
            parameters,
            experiments,
        })
    }

    /// The default study for a target.
    pub fn default_for(target: &Target) -> Result<Self, ConfigError> {
        Self::parse(DEFAULT_STUDY, Path::new(DEFAULT_STUDY_PATH), target)
    }

    /// The study's identity as JSON (stable field order).
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).expect("serialises")
    }
}

/// 64-bit FNV-1a of the study and target JSON, hex.
pub fn config_hash(study_json: &str, target_json: &str) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in study_json
        .bytes()
        .chain(std::iter::once(0))
        .chain(target_json.bytes())
    {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    format!("{h:016x}")
}

/// Check the optimiser's settings.
fn check_optimiser(o: &OptimiserConfig, path: &Path) -> Result<(), ConfigError> {
    if o.max_trials < 2 {
        return Err(err(path, "optimiser.max_trials", "must be at least 2"));
    }
    for (field, v) in [
        ("optimiser.stop_at", o.stop_at),
        ("optimiser.step", o.step),
        ("optimiser.stagnation", o.stagnation),
    ] {
        positive(field, v).map_err(|e| e.in_file(path, ""))?;
    }
    if o.step >= 0.5 {
        return Err(err(path, "optimiser.step", "must be below 0.5"));
    }
    if o.method == Method::NelderMead && o.jacobian != JacobianUpdate::Difference {
        return Err(err(
            path,
            "optimiser.jacobian",
            "nelder-mead uses no Jacobian; the setting is for gauss-newton and design-lm",
        ));
    }
    if let Some(n) = o.design_points {
        if n < 1 || n + 1 > o.max_trials {
            return Err(err(
                path,
                "optimiser.design_points",
                format!(
                    "must be at least 1 and leave room in max_trials ({}) for the start \
                 point, got {n}",
                    o.max_trials
                ),
            ));
        }
    }
    if let Some(n) = o.starts {
        if n < 1 || n > o.max_trials {
            return Err(err(
                path,
                "optimiser.starts",
                format!("must be in [1, max_trials = {}], got {n}", o.max_trials),
            ));
        }
    }
    if o.workers == Some(0) {
        return Err(err(path, "optimiser.workers", "must be at least 1"));
    }
    Ok(())
}

/// The study's experiments, read and checked, of the kinds the target has data for.
fn read_experiments(
    file: &StudyFile,
    base: &Path,
    path: &Path,
    target: &Target,
) -> Result<BTreeMap<ExperimentKind, ExperimentFile>, ConfigError> {
    let mut experiments: BTreeMap<ExperimentKind, ExperimentFile> = BTreeMap::new();
    for (key, value) in &file.experiments {
        let field = format!("experiments.{key}");
        let kind = ExperimentKind::from_name(key).ok_or_else(|| {
            err(
                path,
                &field,
                format!("unknown experiment (expected {})", ExperimentKind::list()),
            )
        })?;
        let cfg = match value {
            toml::Value::String(p) => ExperimentFile::load(&base.join(p))?,
            toml::Value::Table(_) => {
                let cfg: ExperimentFile = value
                    .clone()
                    .try_into()
                    .map_err(|e: toml::de::Error| err(path, &field, e.message()))?;
                cfg.check(path, &format!("{field}."))?;
                cfg
            }
            _ => {
                return Err(err(
                    path,
                    field,
                    "give an experiment file path or an inline experiment table",
                ))
            }
        };
        if cfg.kind() != kind {
            return Err(err(
                path,
                format!("{field}.experiment"),
                format!("is '{}', expected '{key}'", cfg.kind()),
            ));
        }
        experiments.insert(kind, cfg);
    }
    // Only the experiments whose data the target has are run.
    for kind in ExperimentKind::ALL {
        if !target.needs(kind) {
            experiments.remove(&kind);
        } else if !experiments.contains_key(&kind) {
            return Err(err(
                path,
                format!("experiments.{kind}"),
                format!("missing: the target has {kind} data"),
            ));
        }
    }
    Ok(experiments)
}

/// The fixed parameter values, checked.
fn read_fixed(file: &StudyFile, path: &Path) -> Result<Vec<(Param, f64)>, ConfigError> {
    let mut fixed = Vec::new();
    for (key, value) in &file.fixed {
        let field = format!("fixed.{key}");
        let param = Param::from_key(key).ok_or_else(|| {
            err(
                path,
                &field,
                format!("unknown parameter (known: {})", Param::known()),
            )
        })?;
        if !param.admissible().contains(*value) {
            return Err(err(
                path,
                field,
                format!("must be {}, got {value}", param.admissible()),
            ));
        }
        fixed.push((param, *value));
    }
    Ok(fixed)
}

/// One experiment as the study runs it: module paths absolute, the target's density, no
/// ParaView frames, the fixed values set; checked again.
fn settle(
    cfg: &mut ExperimentFile,
    base: &Path,
    fixed: &[(Param, f64)],
    target: &Target,
    path: &Path,
) -> Result<(), ConfigError> {
    // Relative module paths become absolute, so that a stored study runs from
    // anywhere.
    if let Some(m) = &cfg.specimen.module {
        if m.is_relative() {
            let abs: PathBuf = std::path::absolute(base.join(m)).unwrap_or(base.join(m));
            cfg.specimen.module = Some(abs);
        }
    }
    cfg.material.density_kg_per_m3 = target.density_kg_per_m3;
    cfg.output.vtk_every = 0;
    for (param, value) in fixed {
        param.apply(cfg, *value);
    }
    cfg.check(path, &format!("experiments.{}.", cfg.kind()))?;
    Ok(())
}

/// The `[[parameter]]` table `i`, checked against its bounds, the fixed values and the
/// ones before it (`earlier`); None when its `when` names data the target lacks.
fn read_parameter(
    i: usize,
    p: &ParameterFile,
    file: &StudyFile,
    earlier: &[Parameter],
    path: &Path,
    target: &Target,
) -> Result<Option<Parameter>, ConfigError> {
    let field = format!("parameter[{i}]");
    let at = |f: &str, m: String| err(path, format!("{field}.{f}"), m);
    let name = Param::from_key(&p.name).ok_or_else(|| {
        at(
            "name",
            format!("unknown parameter '{}' (known: {})", p.name, Param::known()),
        )
    })?;
    if !(p.min.is_finite() && p.max.is_finite()) || p.min >= p.max {
        return Err(at(
            "max",
            format!(
                "bounds inverted or empty: min {:e} ≥ max {:e}",
                p.min, p.max
            ),
        ));
    }
    let range = name.admissible();
    for (f, v) in [("min", p.min), ("max", p.max)] {
        if !range.contains(v) {
            return Err(at(f, format!("must be {range} for {name}, got {v:e}")));
        }
    }
    let scale = p.scale.unwrap_or(name.default_scale());
    if scale == Scale::Log && p.min <= 0.0 {
        return Err(at(
            "min",
            format!("must be positive on a log scale, got {:e}", p.min),
        ));
    }
    // The optimiser maps the range onto the real line and takes difference steps of a
    // small share of it: bounds closer than that share (relative to their size) have
    // no representable point between them, and the transform would give NaN.
    let relative_range = match scale {
        Scale::Log => p.max.ln() - p.min.ln(),
        Scale::Linear => (p.max - p.min) / p.min.abs().max(p.max.abs()),
    };
    // NaN (an overflowing range) is refused too.
    if relative_range.is_nan() || relative_range <= MIN_RELATIVE_RANGE {
        return Err(at(
        "max",
        format!(
            "bounds {:e} and {:e} are too close to vary between: they must differ by more than {MIN_RELATIVE_RANGE:e} of their size (fix the parameter instead)",
            p.min, p.max
        ),
    ));
    }
    if let Some(s) = p.start {
        if !(p.min < s && s < p.max) {
            return Err(at(
                "start",
                format!("{s:e} is not strictly inside [{:e}, {:e}]", p.min, p.max),
            ));
        }
    }
    if earlier.iter().any(|q| q.name == name) {
        return Err(at("name", "given twice".into()));
    }
    if file.fixed.contains_key(&p.name) {
        return Err(err(
            path,
            format!("fixed.{}", p.name),
            "is also a varied parameter",
        ));
    }
    let experiments = match &p.experiments {
        Some(list) => Some(kinds(list).map_err(|m| at("experiments", m))?),
        None => None,
    };
    if let Some(w) = &p.when {
        let data = w
            .names()
            .into_iter()
            .map(TargetData::try_from)
            .collect::<Result<Vec<_>, _>>()
            .map_err(|m| at("when", m))?;
        if data.is_empty() {
            return Err(at("when", "names no quantity".into()));
        }
        if !data.into_iter().any(|d| target.has(d)) {
            return Ok(None);
        }
    }
    if let Some(step) = p.step {
        if !(step > 0.0 && step < 0.5) {
            return Err(at("step", format!("must be in (0, 0.5), got {step}")));
        }
    }
    Ok(Some(Parameter {
        name,
        min: p.min,
        max: p.max,
        start: p.start,
        scale: Some(scale),
        when: None,
        experiments,
        step: p.step,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn target(json: &str) -> Target {
        Target::parse(json, Path::new("t.json")).unwrap()
    }

    fn steel() -> Target {
        target(
            r#"{"material":"m","source":"s","density_kg_per_m3":7850,
                "tensile":{"youngs_modulus_pa":{"value":2.1e11}}}"#,
        )
    }

    const SHEAR_STUDY: &str = r#"
[[parameter]]
name = "bond.shear_ratio"
min = 0.1
max = 2.0
when = "shear_modulus_pa"
experiments = ["shear"]

[fixed]
"bond.max_strain" = 0.004

[experiments.shear]
experiment = "shear"
[experiments.shear.specimen]
particles = 600
mean_radius_mm = 0.5
shape = "shear-block"
dims = { x_mm = 8, y_mm = 8, z_mm = 8 }
[experiments.shear.bond]
search_radius = 1.2
micro_modulus_pa = 2e11
max_strain = 0.002
[experiments.shear.shear]
velocity_m_per_s = [0.2, 0.0, 0.0]
clamp_length_mm = 1.5
"#;

    #[test]
    fn the_default_study_varies_only_what_the_target_identifies() {
        let s = Study::default_for(&steel()).unwrap();
        let names: Vec<Param> = s.parameters.iter().map(|p| p.name).collect();
        assert_eq!(names, vec![Param::BondMicroModulus]);
        assert_eq!(
            s.experiments.keys().copied().collect::<Vec<_>>(),
            vec![ExperimentKind::Tensile]
        );
        // The target's density replaces the experiment's.
        let t = &s.experiments[&ExperimentKind::Tensile];
        assert_eq!(t.material.density_kg_per_m3, 7850.0);
    }

    #[test]
    fn the_stored_form_is_stable_and_reads_back() {
        let s = Study::default_for(&steel()).unwrap();
        let json: serde_json::Value = serde_json::from_str(&s.to_json()).unwrap();
        // Tensile and drop are always written (the hash of stored studies depends on it),
        // kinds added later only when present.
        assert!(json["drop"].is_null() && json.get("drop").is_some());
        assert!(json.get("shear").is_none());
        assert_eq!(json["parameters"][0]["name"], "bond.micro_modulus_pa");
        let back: Study = serde_json::from_str(&s.to_json()).unwrap();
        assert_eq!(back, s);
    }

    #[test]
    fn a_shear_target_calibrates_with_a_shear_experiment() {
        let t = target(
            r#"{"material":"m","source":"s","density_kg_per_m3":7850,
                "shear":{"shear_modulus_pa":{"value":8e10}}}"#,
        );
        let s = Study::parse(SHEAR_STUDY, Path::new("s.toml"), &t).unwrap();
        assert_eq!(s.parameters[0].name, Param::BondShearRatio);
        assert_eq!(
            s.parameters[0].experiments,
            Some(vec![ExperimentKind::Shear])
        );
        let cfg = &s.experiments[&ExperimentKind::Shear];
        assert_eq!(cfg.bond.max_strain, 0.004, "fixed values are applied");
        let json: serde_json::Value = serde_json::from_str(&s.to_json()).unwrap();
        assert_eq!(json["shear"]["experiment"], "shear");
        assert_eq!(serde_json::from_str::<Study>(&s.to_json()).unwrap(), s);
    }

    #[test]
    fn bad_studies_name_the_field() {
        let t = target(
            r#"{"material":"m","source":"s","density_kg_per_m3":7850,
                "shear":{"shear_modulus_pa":{"value":8e10}}}"#,
        );
        let cases = [
            (
                "\"bond.shear_ratio\"",
                "\"bond.colour\"",
                "parameter[0].name",
            ),
            ("max = 2.0", "max = 20.0", "parameter[0].max"),
            // Bounds whose range overflows are refused before anything is written.
            (
                "min = 0.1\nmax = 2.0",
                "min = -1e308\nmax = 1e308",
                "parameter[0].min",
            ),
            // Bounds that no representable point lies between (on either scale).
            (
                "min = 0.1\nmax = 2.0",
                "min = 0.5\nmax = 0.5000000000000001",
                "parameter[0].max",
            ),
            (
                "min = 0.1\nmax = 2.0",
                "min = 0.5\nmax = 0.5000000000000001\nscale = \"log\"",
                "parameter[0].max",
            ),
            (
                "\"bond.max_strain\" = 0.004",
                "\"bond.hue\" = 1",
                "fixed.bond.hue",
            ),
            (
                "\"bond.max_strain\" = 0.004",
                "\"bond.max_strain\" = -1",
                "fixed.bond.max_strain",
            ),
            ("[\"shear\"]", "[\"charpy\"]", "parameter[0].experiments"),
            (
                "when = \"shear_modulus_pa\"",
                "when = \"colour\"",
                "parameter[0].when",
            ),
            (
                "[experiments.shear]\nexperiment = \"shear\"",
                "[experiments.shear]\nexperiment = \"drop\"",
                "experiments.shear",
            ),
            // A parameter's own difference step out of (0, 0.5); a first stage of no
            // points, or one that leaves no trial for the start point.
            (
                "experiments = [\"shear\"]",
                "experiments = [\"shear\"]\nstep = 0.7",
                "parameter[0].step",
            ),
            (
                "[[parameter]]",
                "[optimiser]\nmethod = \"design-lm\"\ndesign_points = 0\n\n[[parameter]]",
                "optimiser.design_points",
            ),
            (
                "[[parameter]]",
                "[optimiser]\nmax_trials = 10\ndesign_points = 10\n\n[[parameter]]",
                "optimiser.design_points",
            ),
        ];
        for (from, to, field) in cases {
            let text = SHEAR_STUDY.replace(from, to);
            assert_ne!(text, SHEAR_STUDY, "{from}");
            let e = Study::parse(&text, Path::new("s.toml"), &t)
                .unwrap_err()
                .to_string();
            assert!(e.starts_with(&format!("s.toml: {field}")), "{field}: {e}");
            assert_eq!(e.lines().count(), 1, "{e}");
        }
        // A target with tensile data needs a tensile experiment.
        let e = Study::parse(SHEAR_STUDY, Path::new("s.toml"), &steel())
            .unwrap_err()
            .to_string();
        assert!(e.contains("experiments.tensile: missing"), "{e}");
    }
}
