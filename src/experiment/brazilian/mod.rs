//! The Brazilian (splitting tensile) test of rock (ISRM suggested method; ASTM D3967): a disc,
//! axis x, between two rigid platens that load it along the diameter z (walls 0 and 1 of the
//! simulation; the top one moves down through a smooth ramp). The load P is read by a force
//! plane across the loaded diameter's middle; the tensile strength is `σ_t = 2P / (π D t)`
//! at the peak load, the elastic solution for a disc under two line loads (Hondros 1959),
//! whose stress across the loaded diameter is that tension, uniform away from the platens.
//! A force plane normal to y, windowed to the middle half of the loaded diameter, reads that
//! stress in the specimen; and where the broken bonds lie says whether the disc split along
//! its loaded diameter or was crushed at the platens.

pub mod fit;
mod settings;
pub use settings::*;

use crate::dem::{Diverged, Simulation};
use crate::experiment::platens::{approach, drive, Pace, Reading};
use crate::experiment::properties::{failure_peak_index, FAILURE_RELEASE};
use crate::experiment::sensors::ForcePlane;
use glam::DVec3;
use serde::Serialize;

/// Settings of a Brazilian test. The disc's axis is x, centred at the origin; wall 0 is the
/// bottom platen, wall 1 the top one.
#[derive(Clone, Debug, PartialEq)]
pub struct BrazilianSpec {
    /// Diameter, m.
    pub diameter: f64,
    /// Thickness, m.
    pub thickness: f64,
    /// How the top platen moves, samples and stops (the strain limit is the platens'
    /// approach over the diameter).
    pub pace: Pace,
}

/// One recorded point.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct BrazilianSample {
    /// Time, s.
    pub time_s: f64,
    /// Approach of the platens, m.
    pub platen_displacement_m: f64,
    /// Approach of the platens over the diameter.
    pub platen_strain: f64,
    /// Load across the loaded diameter's middle, N (compression positive).
    pub load_n: f64,
    /// `2P / (π D t)`, Pa.
    pub splitting_stress_pa: f64,
    /// Mean tension across the middle half of the loaded diameter, Pa.
    pub centre_stress_pa: f64,
    /// Bonds broken so far.
    pub broken_bonds: usize,
}

/// How a disc failed.
#[derive(Clone, Copy, Debug, Serialize, PartialEq, Eq)]
#[serde(rename_all = "kebab-case")]
pub enum DiscFailure {
    /// No bond broke.
    Intact,
    /// Most broken bonds lie in the band of a fifth of the diameter about the loaded one.
    Split,
    /// Most lie within a tenth of the diameter of the platens.
    Crushed,
    /// Neither: scattered damage.
    Scattered,
}

impl DiscFailure {
    /// How a report says it of a disc.
    pub fn describe(self) -> &'static str {
        match self {
            DiscFailure::Intact => "no bond broke",
            DiscFailure::Split => "split along its loaded diameter",
            DiscFailure::Crushed => "crushed at the platens, not split",
            DiscFailure::Scattered => "neither split nor crushed: scattered damage",
        }
    }
}

/// Properties of a Brazilian test.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct BrazilianProperties {
    /// Splitting tensile strength `2 P_max / (π D t)`, Pa.
    pub tensile_strength_pa: f64,
    /// Peak load, N.
    pub peak_load_n: f64,
    /// The tension across the middle of the loaded diameter over `2P / (π D t)`, at half the
    /// peak load (1 for the elastic solution).
    pub centre_stress_ratio: f64,
    /// Share of the broken bonds in the band about the loaded diameter.
    pub split_share: f64,
    /// How it failed.
    pub failure: DiscFailure,
}

/// Curve and properties of one Brazilian test.
#[derive(Clone, Debug, Serialize)]
pub struct BrazilianResult {
    /// Samples.
    pub curve: Vec<BrazilianSample>,
    /// Properties.
    pub properties: BrazilianProperties,
    /// Steps run.
    pub steps: u64,
    /// Whether the run ended past the peak.
    pub failed: bool,
    /// The sphere thrown out of the escape box after the peak that ended the run, if one
    /// did ([`PAST_PEAK`](crate::experiment::platens::PAST_PEAK)).
    pub ejected: Option<usize>,
    /// Spheres without bonds (debris) that left the escape box and were taken out of the
    /// run ([`Simulation::lost`]).
    pub debris_lost: usize,
}

/// Run a Brazilian test on `sim` (particles, bonds, laws and the two platens set up).
pub fn run_brazilian(
    sim: &mut Simulation,
    spec: &BrazilianSpec,
) -> Result<BrazilianResult, Diverged> {
    let radius = 0.5 * spec.diameter;
    let load_plane = ForcePlane::z(0.0);
    let across = ForcePlane::y(0.0);
    let top_start = sim.walls()[1].point.z;
    let reference: Vec<DVec3> = sim.particles.position.clone();
    let splitting = |p: f64| 2.0 * p / (std::f64::consts::PI * spec.diameter * spec.thickness);
    let mut curve = Vec::new();
    let end = drive(sim, &spec.pace, |sim, broken| {
        let load = -load_plane.read(sim).z;
        // Tension across y = 0 pulls the part below (y < 0) towards +y.
        let window = 0.5 * radius;
        let tension = across.read_where(sim, |m| m.z.abs() < window).y;
        let approach = approach(sim, top_start);
        curve.push(BrazilianSample {
            time_s: sim.time(),
            platen_displacement_m: approach,
            platen_strain: approach / spec.diameter,
            load_n: load,
            splitting_stress_pa: splitting(load),
            centre_stress_pa: tension / (2.0 * window * spec.thickness),
            broken_bonds: broken,
        });
        Reading {
            load,
            strain: approach / spec.diameter,
        }
    })?;
    let (split_share, failure) = disc_failure(sim, &reference, spec.diameter);
    let properties = extract(&curve, split_share, failure);
    Ok(BrazilianResult {
        curve,
        properties,
        steps: end.steps,
        failed: end.past_peak,
        ejected: end.ejected,
        debris_lost: sim.lost().len(),
    })
}

/// The share of the broken bonds in the band `|y| < D/10` about the loaded diameter, and
/// how the disc failed; `reference` holds the positions at the start.
pub fn disc_failure(sim: &Simulation, reference: &[DVec3], diameter: f64) -> (f64, DiscFailure) {
    let (mut broken, mut band, mut platens) = (0usize, 0usize, 0usize);
    for b in 0..sim.bonds.len() {
        if sim.bonds.is_intact(b) {
            continue;
        }
        let [i, j] = sim.bonds.pair(b);
        let mid = 0.5 * (reference[i] + reference[j]);
        broken += 1;
        band += (mid.y.abs() < 0.1 * diameter) as usize;
        platens += (0.5 * diameter - mid.z.abs() < 0.1 * diameter) as usize;
    }
    if broken == 0 {
        return (0.0, DiscFailure::Intact);
    }
    let share = band as f64 / broken as f64;
    let failure = if 2 * platens > broken {
        DiscFailure::Crushed
    } else if 2 * band > broken {
        DiscFailure::Split
    } else {
        DiscFailure::Scattered
    };
    (share, failure)
}

/// Properties of a recorded curve.
pub fn extract(
    curve: &[BrazilianSample],
    split_share: f64,
    failure: DiscFailure,
) -> BrazilianProperties {
    let loads: Vec<f64> = curve.iter().map(|s| s.load_n).collect();
    let peak = failure_peak_index(&loads, FAILURE_RELEASE);
    let peak_load = loads.get(peak).copied().unwrap_or(0.0);
    // The rising sample nearest half the peak load.
    let half = curve[..(peak + 1).min(curve.len())].iter().min_by(|a, b| {
        (a.load_n - 0.5 * peak_load)
            .abs()
            .total_cmp(&(b.load_n - 0.5 * peak_load).abs())
    });
    BrazilianProperties {
        tensile_strength_pa: curve.get(peak).map_or(0.0, |s| s.splitting_stress_pa),
        peak_load_n: peak_load,
        centre_stress_ratio: half.map_or(f64::NAN, |s| {
            if s.splitting_stress_pa > 0.0 {
                s.centre_stress_pa / s.splitting_stress_pa
            } else {
                f64::NAN
            }
        }),
        split_share,
        failure,
    }
}
