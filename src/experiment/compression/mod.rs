//! The uniaxial compression test of rock (ISRM suggested method for the complete stress–strain
//! curve; ASTM D7012): a cylinder, axis z, between two rigid platens (walls 0 and 1 of the
//! simulation: the bottom one fixed, the top one moving down at a quasi-static pace through a
//! smooth ramp). Three force planes across the free length read the axial load, and the
//! affine fit of the middle half's displacements its axial and lateral strain (free of the
//! tilt a cylinder takes between frictionless platens). Properties: the uniaxial compressive
//! strength (the stress at the failure peak), E as the tangent at 50 % of it and ν from the lateral strain there (ISRM), and where the broken
//! bonds lie (axial splitting, a shear band, or crushing at the platens).

pub mod fit;
mod settings;
pub use settings::*;

use crate::dem::{Diverged, Simulation};
use crate::experiment::platens::{approach, drive, Pace, Reading};
use crate::experiment::properties::{failure_peak_index, linear_fit, FAILURE_RELEASE};
use crate::experiment::sensors::{DisplacementSensor, ForcePlane};
use serde::Serialize;

/// Settings of a compression test. The cylinder's axis is z, centred at z = 0; wall 0 is the
/// bottom platen, wall 1 the top one.
#[derive(Clone, Debug, PartialEq)]
pub struct CompressionSpec {
    /// Cross-section, m².
    pub area: f64,
    /// Length of the specimen, m.
    pub length: f64,
    /// How the top platen moves, samples and stops (the strain limit is the platens'
    /// approach over the length).
    pub pace: Pace,
}

/// One recorded point.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct CompressionSample {
    /// Time, s.
    pub time_s: f64,
    /// Approach of the platens, m.
    pub platen_displacement_m: f64,
    /// Approach of the platens over the specimen's length.
    pub platen_strain: f64,
    /// Axial strain of the middle half (Green–Lagrange, of its affine fit), positive in
    /// compression.
    pub axial_strain: f64,
    /// Lateral strain of the middle half (the mean of its two lateral Green–Lagrange
    /// strains), positive when it widens.
    pub lateral_strain: f64,
    /// Axial stress from the middle force plane, Pa, positive in compression.
    pub stress_pa: f64,
    /// Axial stress at each force plane (−¼, 0, +¼ of the length), Pa.
    pub plane_stresses_pa: [f64; 3],
    /// Bonds broken so far.
    pub broken_bonds: usize,
}

/// Where the broken bonds of a test lie.
#[derive(Clone, Copy, Debug, Serialize, PartialEq, Eq)]
#[serde(rename_all = "kebab-case")]
pub enum FailureMode {
    /// No bond broke.
    Intact,
    /// Most broken bonds lie within a tenth of the length of the platens.
    Crushing,
    /// The broken bonds' normals lie mostly across the axis: cracks parallel to the load.
    AxialSplitting,
    /// The broken bonds are inclined to the axis: a shear band.
    ShearBand,
}

impl FailureMode {
    /// How a report says it of a cylinder.
    pub fn describe(self) -> &'static str {
        match self {
            FailureMode::Intact => "no bond broke",
            FailureMode::Crushing => "crushed at the platens",
            FailureMode::AxialSplitting => "failed by axial splitting",
            FailureMode::ShearBand => "failed in a shear band",
        }
    }
}

/// Properties of a compression curve.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct CompressionProperties {
    /// Uniaxial compressive strength (peak stress), Pa.
    pub strength_pa: f64,
    /// Tangent modulus at 50 % of the strength, Pa (ISRM).
    pub youngs_modulus_pa: f64,
    /// Poisson's ratio: the slope of lateral over axial strain at 50 % of the strength.
    pub poisson_ratio: f64,
    /// Axial strain at the peak.
    pub strain_at_peak: f64,
    /// Largest relative difference of the three force planes at 50 % of the strength.
    pub plane_disagreement: f64,
    /// Share of the specimen's bonds broken at the end.
    pub broken_share: f64,
    /// Where they lie.
    pub failure: FailureMode,
}

/// Curve and properties of one compression test.
#[derive(Clone, Debug, Serialize)]
pub struct CompressionResult {
    /// Samples.
    pub curve: Vec<CompressionSample>,
    /// Properties.
    pub properties: CompressionProperties,
    /// Steps run.
    pub steps: u64,
    /// Whether the run ended past the peak (the stress fell below the stop fraction).
    pub failed: bool,
    /// The sphere thrown out of the escape box after the peak that ended the run, if one
    /// did ([`PAST_PEAK`](crate::experiment::platens::PAST_PEAK)).
    pub ejected: Option<usize>,
    /// Spheres without bonds (debris) that left the escape box and were taken out of the
    /// run ([`Simulation::lost`]).
    pub debris_lost: usize,
}

/// Run a compression test on `sim` (particles, bonds, laws and the two platens set up).
pub fn run_compression(
    sim: &mut Simulation,
    spec: &CompressionSpec,
) -> Result<CompressionResult, Diverged> {
    let z: Vec<f64> = sim.particles.position.iter().map(|p| p.z).collect();
    let quarter = 0.25 * spec.length;
    // The middle half's strain, axial and lateral, from the affine fit of its displacements:
    // free of the tilt the cylinder takes between frictionless platens.
    let middle = DisplacementSensor::new(
        sim,
        (0..z.len()).filter(|&i| z[i].abs() < quarter).collect(),
    );
    let planes = [-quarter, 0.0, quarter].map(ForcePlane::z);
    let top_start = sim.walls()[1].point.z;
    let mut curve = Vec::new();
    let end = drive(sim, &spec.pace, |sim, broken| {
        let stresses = [0, 1, 2].map(|k| -planes[k].read(sim).z / spec.area);
        let approach = approach(sim, top_start);
        let strain = middle.strain_of_the_set(sim);
        let axial = -strain.col(2).z;
        let sample = CompressionSample {
            time_s: sim.time(),
            platen_displacement_m: approach,
            platen_strain: approach / spec.length,
            axial_strain: axial,
            lateral_strain: 0.5 * (strain.col(0).x + strain.col(1).y),
            stress_pa: stresses[1],
            plane_stresses_pa: stresses,
            broken_bonds: broken,
        };
        let reading = Reading {
            load: sample.stress_pa,
            strain: sample.platen_strain,
        };
        curve.push(sample);
        reading
    })?;
    let mode = failure_mode(sim, &z, spec.length);
    let bonds = sim.bonds.len().max(1);
    let broken = sim.bonds.len() - sim.bonds.intact_count();
    let properties = extract(&curve, broken as f64 / bonds as f64, mode);
    Ok(CompressionResult {
        curve,
        properties,
        steps: end.steps,
        failed: end.past_peak,
        ejected: end.ejected,
        debris_lost: sim.lost().len(),
    })
}

/// Where the broken bonds lie: near the platens (crushing), with normals mostly across the
/// axis (axial splitting: |n_z| < 0.5 for most), or inclined (a shear band). `z` holds the
/// heights at the start.
pub fn failure_mode(sim: &Simulation, z: &[f64], length: f64) -> FailureMode {
    let x = &sim.particles.position;
    let (mut broken, mut near_platens, mut across) = (0usize, 0usize, 0usize);
    for b in 0..sim.bonds.len() {
        if sim.bonds.is_intact(b) {
            continue;
        }
        let [i, j] = sim.bonds.pair(b);
        broken += 1;
        let mid = 0.5 * (z[i] + z[j]);
        near_platens += (0.5 * length - mid.abs() < 0.1 * length) as usize;
        let n = (x[j] - x[i]).normalize_or_zero();
        across += (n.z.abs() < 0.5) as usize;
    }
    if broken == 0 {
        FailureMode::Intact
    } else if 2 * near_platens > broken {
        FailureMode::Crushing
    } else if 3 * across > 2 * broken {
        FailureMode::AxialSplitting
    } else {
        FailureMode::ShearBand
    }
}

/// Samples that take part in the tangent at 50 % of the peak: the rising branch between 40 %
/// and 60 % of the peak stress.
const TANGENT_WINDOW: (f64, f64) = (0.4, 0.6);

/// Properties of a recorded curve.
pub fn extract(
    curve: &[CompressionSample],
    broken_share: f64,
    failure: FailureMode,
) -> CompressionProperties {
    let stress: Vec<f64> = curve.iter().map(|s| s.stress_pa).collect();
    let peak = failure_peak_index(&stress, FAILURE_RELEASE);
    let strength = stress.get(peak).copied().unwrap_or(0.0);
    let rising = &curve[..(peak + 1).min(curve.len())];
    let window: Vec<&CompressionSample> = rising
        .iter()
        .filter(|s| {
            s.stress_pa >= TANGENT_WINDOW.0 * strength && s.stress_pa <= TANGENT_WINDOW.1 * strength
        })
        .collect();
    let column =
        |f: fn(&CompressionSample) -> f64| -> Vec<f64> { window.iter().map(|s| f(s)).collect() };
    let (axial, lateral, stresses) = (
        column(|s| s.axial_strain),
        column(|s| s.lateral_strain),
        column(|s| s.stress_pa),
    );
    let modulus = linear_fit(&axial, &stresses).map_or(f64::NAN, |(slope, _)| slope);
    let poisson = linear_fit(&axial, &lateral).map_or(f64::NAN, |(slope, _)| slope);
    // The planes at 50 %: the sample of the window nearest its middle.
    let plane_disagreement = window.get(window.len() / 2).map_or(f64::NAN, |s| {
        let p = s.plane_stresses_pa;
        let (lo, hi) = p
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
                (a.min(v), b.max(v))
            });
        let mean = p.iter().sum::<f64>() / 3.0;
        if mean > 0.0 {
            (hi - lo) / mean
        } else {
            f64::NAN
        }
    });
    CompressionProperties {
        strength_pa: strength,
        youngs_modulus_pa: modulus,
        poisson_ratio: poisson,
        strain_at_peak: curve.get(peak).map_or(f64::NAN, |s| s.axial_strain),
        plane_disagreement,
        broken_share,
        failure,
    }
}
