//! Virtual material tests, one module each (`tensile`, `drop`, `shear`, `oblique`): the test
//! on the engine, its settings as an experiment file gives them and their checks, what one
//! replica measures, and what a calibration compares with target data (`fit.rs` of each
//! module). Shared machinery has its own modules that the tests compose: clamps, the rigid
//! floor, force planes and displacement sensors, property extraction, curves, VTK frames.
//!
//! The closed set of tests is [`ExperimentKind`] with [`Experiment`] (the settings),
//! [`Measured`] (one replica's results) and [`fit::Metrics`] (one trial's means): each has
//! one variant per kind, and every `match` on them is exhaustive, so a new test that lacks
//! one of its parts does not compile. The run layer drives a test through [`VirtualTest`];
//! the objective compares it through [`fit::TargetSection`].
//!
//! This layer knows nothing of optimisers, databases or async.

pub mod brazilian;
pub mod clamps;
pub mod compression;
pub mod curve;
pub mod drop;
pub mod fit;
pub mod floor;
pub mod oblique;
pub mod platens;
pub mod properties;
pub mod property;
pub mod sensors;
pub mod shear;
pub mod tensile;
pub mod vtk;

pub use curve::Curve;
pub use property::Property;

use crate::dem::{Simulation, Wall};
use crate::specimen::module::Module;
use crate::specimen::shapes::Shape;
use crate::util::check::FieldError;
use serde::{Deserialize, Serialize};

crate::util::closed_set! {
/// The kinds of virtual test, as named in files (`experiment = "tensile"`), study keys and
/// parameter `experiments` lists.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ExperimentKind {
    /// Tensile test of a bar (E, ν, Rm, Rp0.2, strain at break).
    Tensile,
    /// Drop of a sphere onto a rigid floor (restitution, apex heights).
    Drop,
    /// Shear test of a block between two clamps (G, shear strength).
    Shear,
    /// Oblique impacts of a sphere on a rigid floor at a list of angles (tangential
    /// restitution, rebound angle, spin).
    Oblique,
    /// Uniaxial compression of a rock cylinder between platens (UCS, E, ν).
    Compression,
    /// Brazilian test: a rock disc split between platens (splitting tensile strength).
    Brazilian,
}
}

impl ExperimentKind {
    /// The name used in files.
    pub fn name(self) -> &'static str {
        match self {
            Self::Tensile => "tensile",
            Self::Drop => "drop",
            Self::Shear => "shear",
            Self::Oblique => "oblique",
            Self::Compression => "compression",
            Self::Brazilian => "brazilian",
        }
    }

    /// The kind named `name`.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.name() == name)
    }

    /// The names of every kind, for messages: `tensile, drop, shear or oblique`.
    pub fn list() -> String {
        let names: Vec<&str> = Self::ALL.iter().map(|k| k.name()).collect();
        match names.split_last() {
            Some((last, rest)) if !rest.is_empty() => format!("{} or {last}", rest.join(", ")),
            _ => names.join(""),
        }
    }
}

impl std::fmt::Display for ExperimentKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// The test an experiment file asks for, with its own settings.
#[derive(Clone, Debug, PartialEq)]
pub enum Experiment {
    /// A tensile test.
    Tensile(tensile::TensileConfig),
    /// A drop (rebound) test.
    Drop(drop::DropConfig),
    /// A shear test.
    Shear(shear::ShearConfig),
    /// Oblique impacts.
    Oblique(oblique::ObliqueConfig),
    /// A compression test.
    Compression(compression::CompressionConfig),
    /// A Brazilian test.
    Brazilian(brazilian::BrazilianConfig),
}

impl Experiment {
    /// Which kind of test this is.
    pub fn kind(&self) -> ExperimentKind {
        self.test().kind()
    }

    /// The test, as the run layer drives it.
    pub fn test(&self) -> &dyn VirtualTest {
        match self {
            Self::Tensile(t) => t,
            Self::Drop(d) => d,
            Self::Shear(s) => s,
            Self::Oblique(o) => o,
            Self::Compression(c) => c,
            Self::Brazilian(b) => b,
        }
    }
}

/// What one replica measured (its JSON form is the replica's entry in `summary.json`).
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(untagged)]
pub enum Measured {
    /// A tensile test.
    Tensile(tensile::TensileMeasured),
    /// A drop test.
    Drop(drop::DropMeasured),
    /// A shear test.
    Shear(shear::ShearMeasured),
    /// Oblique impacts.
    Oblique(oblique::ObliqueMeasured),
    /// A compression test.
    Compression(compression::CompressionMeasured),
    /// A Brazilian test.
    Brazilian(brazilian::BrazilianMeasured),
}

impl Measured {
    /// Which experiment measured it.
    pub fn kind(&self) -> ExperimentKind {
        match self {
            Measured::Tensile(_) => ExperimentKind::Tensile,
            Measured::Drop(_) => ExperimentKind::Drop,
            Measured::Shear(_) => ExperimentKind::Shear,
            Measured::Oblique(_) => ExperimentKind::Oblique,
            Measured::Compression(_) => ExperimentKind::Compression,
            Measured::Brazilian(_) => ExperimentKind::Brazilian,
        }
    }

    /// The value of a scalar property, when this experiment measured a finite one.
    pub fn get(&self, property: Property) -> Option<f64> {
        match self {
            Measured::Tensile(t) => t.get(property),
            Measured::Shear(s) => s.get(property),
            Measured::Compression(c) => c.get(property),
            Measured::Brazilian(b) => b.get(property),
            Measured::Drop(_) | Measured::Oblique(_) => None,
        }
        .filter(|v| v.is_finite())
    }
}

/// What a test needs of the simulation around the specimen.
#[derive(Clone, Debug, PartialEq)]
pub struct Surroundings {
    /// Gravity along −z, m/s² (0: none).
    pub gravity: f64,
    /// Rigid walls, in the order the test addresses them (a floor, platens).
    pub walls: Vec<Wall>,
}

impl Surroundings {
    /// No gravity, no walls.
    pub fn none() -> Self {
        Self {
            gravity: 0.0,
            walls: Vec::new(),
        }
    }

    /// A rigid floor at z = 0 (wall 0), under `gravity` m/s².
    pub fn floor(gravity: f64) -> Self {
        Self {
            gravity,
            walls: vec![Wall::fixed(glam::DVec3::ZERO, glam::DVec3::Z)],
        }
    }
}

/// The box, m, that the spheres of a test on a fixed specimen must stay in: the cut body's
/// bounding box (its centres' box grown by the largest radius) widened on every side by the
/// body's largest extent. Clamps, platens and the specimen's own stretch stay well inside
/// it; a sphere outside it was thrown off (a fragment flung from a fracture, a blow-up), and
/// the engine stops the run and reports it as a divergence instead of a result. None for an
/// empty body.
pub fn escape_box(body: &Module) -> Option<(glam::DVec3, glam::DVec3)> {
    if body.positions.is_empty() {
        return None;
    }
    let (centres_lo, centres_hi) = crate::util::bounding_box(&body.positions);
    let largest = glam::DVec3::splat(body.radii.iter().copied().fold(0.0, f64::max));
    let (lo, hi) = (centres_lo - largest, centres_hi + largest);
    let margin = glam::DVec3::splat((hi - lo).max_element());
    Some((lo - margin, hi + margin))
}

/// What one replica's run hands a test: the simulation of its cut body, a way to make fresh
/// copies of it (for tests that run several bodies side by side), the worker's thread pool,
/// the body and shape it was cut to, and ParaView frames when wanted.
pub struct Bench<'a> {
    /// The simulation of the body, laws and walls set up, at rest.
    pub sim: Simulation,
    /// A fresh copy of `sim` as it was before the test started.
    pub fresh: &'a (dyn Fn() -> Simulation + Sync),
    /// The worker's threads; tests step inside it.
    pub pool: &'a rayon::ThreadPool,
    /// The cut body, m.
    pub body: &'a Module,
    /// The shape it was cut to.
    pub shape: &'a Shape,
    /// ParaView frames, when the file asks for them.
    pub frames: Option<vtk::Frames>,
}

/// What a test's run of one replica gives back.
#[derive(Clone, Debug)]
pub struct Outcome {
    /// What it measured.
    pub measured: Measured,
    /// Steps integrated.
    pub steps: u64,
    /// The recorded curve.
    pub curve: Curve,
    /// Time step, s, when the test changed the engine's (a lone sphere's floor contact).
    pub time_step: Option<f64>,
}

/// One kind of virtual test as the run layer drives it: its settings' checks, what it needs
/// of the specimen and the simulation, and its run on one replica.
pub trait VirtualTest: Sync {
    /// Which kind it is.
    fn kind(&self) -> ExperimentKind;

    /// Check the settings (fields named under the test's table, e.g. `tensile.max_steps`).
    fn validate(&self) -> Result<(), FieldError>;

    /// Check the shape before any replica is cut (fields named in the file, e.g.
    /// `specimen.shape`).
    fn check_shape(&self, shape: &Shape) -> Result<(), FieldError>;

    /// Check the cut bodies of every replica before any run (metres, centred, axis z).
    fn check_bodies(&self, _shape: &Shape, _bodies: &[Module]) -> Result<(), FieldError> {
        Ok(())
    }

    /// Gravity and walls around the cut `body` (m, centred, axis z).
    fn surroundings(&self, _body: &Module) -> Surroundings {
        Surroundings::none()
    }

    /// The box, m, that every sphere must stay in (see [`escape_box`]); None for a test
    /// whose spheres travel by design (a dropped or launched sphere).
    fn escape_box(&self, body: &Module) -> Option<(glam::DVec3, glam::DVec3)> {
        escape_box(body)
    }

    /// Whether spheres without intact bonds may leave the escape box without failing the
    /// run (taken out of it and counted instead): true for the platen tests, where a brittle
    /// specimen throws off fragments as it fails.
    fn debris_may_leave(&self) -> bool {
        false
    }

    /// Run the test on one replica.
    fn run(&self, bench: Bench<'_>) -> Result<Outcome, String>;

    /// Why a run of this test may have given no value for `property`, or what to do about
    /// it, from what its replicas measured.
    fn missing_hint(&self, property: Property, replicas: &[&Measured]) -> String;
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DVec3;

    #[test]
    fn the_escape_box_is_the_bodys_box_widened_by_its_largest_extent() {
        // A 2 × 4 × 10 mm bar of 1 mm spheres (centres 1 mm inside its faces).
        let (lo, hi) = (
            DVec3::new(-1e-3, -2e-3, -5e-3),
            DVec3::new(1e-3, 2e-3, 5e-3),
        );
        let r = 1e-3;
        let positions = vec![lo + DVec3::splat(r), hi - DVec3::splat(r)];
        let body = Module::new(positions, vec![r; 2], [lo, hi], serde_json::Value::Null);
        let (a, b) = escape_box(&body).expect("a body has a box");
        let expected = (lo - DVec3::splat(10e-3), hi + DVec3::splat(10e-3));
        assert!(
            (a - expected.0).abs().max_element() < 1e-15
                && (b - expected.1).abs().max_element() < 1e-15,
            "{a} {b}"
        );
        let empty = Module::new(vec![], vec![], [lo, hi], serde_json::Value::Null);
        assert_eq!(escape_box(&empty), None);
    }
}
