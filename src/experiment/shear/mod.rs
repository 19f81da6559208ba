//! The shear test (thesis §4.3.1): a block between two clamp zones at its z ends; the bottom
//! clamp is fixed, the top clamp moves parallel to the faces (x or y) through a smooth ramp.
//! A force plane at mid-height reads the shear force; the shear strain comes from the mean
//! displacements of two layers at ±¼ of the free height (away from the clamps), and from
//! the clamp path. Shear modulus G by regression on the rising branch, shear strength as the
//! peak shear stress.

pub mod fit;
mod settings;
pub use settings::*;

use crate::dem::{Diverged, Simulation};
use crate::experiment::clamps::{clamp_ends, clamp_probe, drive, layer_pair, Loading, Reading};
use crate::experiment::properties::{peak_index, window_slope};
use crate::experiment::sensors::ForcePlane;
use serde::Serialize;

/// Settings of a shear test. The block spans z, centred at z = 0.
#[derive(Clone, Debug, PartialEq)]
pub struct ShearSpec {
    /// Thickness of each clamp zone along z, m.
    pub clamp_length: f64,
    /// Sheared area (the block's cross-section normal to z), m².
    pub area: f64,
    /// Stress window for G, as fractions of the largest stress before the first bond
    /// breaks (of the peak stress when the first sample already has broken bonds).
    pub modulus_window: (f64, f64),
    /// Clamp motion (velocity in the x–y plane), sampling and stop rules (the stop rule
    /// follows the shear force; the strain limit is the clamp-path shear strain).
    pub loading: Loading,
}

/// One recorded point.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct ShearSample {
    /// Time, s.
    pub time_s: f64,
    /// Clamp displacement along the shear direction, m.
    pub clamp_displacement_m: f64,
    /// Clamp displacement over the free height.
    pub clamp_strain: f64,
    /// Shear strain between the layers at ±¼ of the free height.
    pub strain: f64,
    /// Shear force at mid-height along the shear direction / area, Pa.
    pub stress_pa: f64,
    /// Broken bonds so far.
    pub broken_bonds: usize,
}

/// Shear properties.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct ShearProperties {
    /// Shear modulus from the layer strain, Pa.
    pub shear_modulus_pa: f64,
    /// Shear modulus from the clamp path, Pa.
    pub shear_modulus_clamp_pa: f64,
    /// Peak shear stress, Pa.
    pub shear_strength_pa: f64,
    /// Layer strain at the peak.
    pub strain_at_peak: f64,
    /// Whether the stress passed a peak; if not (the clamps keep the block from dilating,
    /// so friction and compressed pairs keep carrying load), the strength is the stress at
    /// the strain limit.
    pub peak_reached: bool,
}

/// Curve and properties of one shear test.
#[derive(Clone, Debug, Serialize)]
pub struct ShearResult {
    /// Samples.
    pub curve: Vec<ShearSample>,
    /// Properties.
    pub properties: ShearProperties,
    /// Steps run.
    pub steps: u64,
    /// Whether it ended by fracture.
    pub fractured: bool,
}

/// Run a shear test on `sim`.
pub fn run_shear(sim: &mut Simulation, spec: &ShearSpec) -> Result<ShearResult, Diverged> {
    let (z, free_height) = clamp_ends(sim, spec.clamp_length);
    let dir = spec.loading.velocity.normalize_or_zero();
    let (lower, upper, span) = layer_pair(sim, &z, 0.25 * free_height);
    let plane = ForcePlane::z(0.0);
    let clamp_probe = clamp_probe(sim);
    let mut curve = Vec::new();
    let (steps, fractured) = drive(sim, &spec.loading, |sim, broken_total| {
        // The part above pulls the part below along the shear direction.
        let force = plane.read(sim).dot(dir);
        let clamp = clamp_probe.read(sim).dot(dir);
        let strain = if span > 0.0 {
            (upper.read(sim) - lower.read(sim)).dot(dir) / span
        } else {
            0.0
        };
        let sample = ShearSample {
            time_s: sim.time(),
            clamp_displacement_m: clamp,
            clamp_strain: clamp / free_height,
            strain,
            stress_pa: force / spec.area,
            broken_bonds: broken_total,
        };
        let clamp_strain = sample.clamp_strain;
        curve.push(sample);
        Reading {
            force,
            clamp_strain,
        }
    })?;
    let properties = extract(&curve, spec);
    Ok(ShearResult {
        curve,
        properties,
        steps,
        fractured,
    })
}

/// Properties of a recorded shear curve.
pub fn extract(curve: &[ShearSample], spec: &ShearSpec) -> ShearProperties {
    let stresses: Vec<f64> = curve.iter().map(|s| s.stress_pa).collect();
    let peak = peak_index(&stresses);
    let tau = curve.get(peak).map_or(0.0, |s| s.stress_pa);
    // G is the elastic modulus: fitted before the first bond breaks, where the curve is
    // linear; broken bonds soften it long before the peak.
    let intact = curve.iter().take_while(|s| s.broken_bonds == 0).count();
    let elastic = if intact >= 2 {
        &curve[..intact]
    } else {
        &curve[..(peak + 1).min(curve.len())]
    };
    let top = elastic.iter().map(|s| s.stress_pa).fold(0.0, f64::max);
    let window = (spec.modulus_window.0 * top, spec.modulus_window.1 * top);
    let fit = |x: fn(&ShearSample) -> f64| {
        window_slope(elastic, |s| s.stress_pa, window, x, |s| s.stress_pa)
    };
    ShearProperties {
        shear_modulus_pa: fit(|s| s.strain),
        shear_modulus_clamp_pa: fit(|s| s.clamp_strain),
        shear_strength_pa: tau,
        strain_at_peak: curve.get(peak).map_or(0.0, |s| s.strain),
        peak_reached: peak + 1 < curve.len(),
    }
}
