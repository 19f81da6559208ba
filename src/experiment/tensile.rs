//! The tensile test (thesis §4.3.1): the bottom clamp zone is fixed, the top clamp zone moves at
//! a prescribed velocity reached through a smooth ramp (no shock wave), forces on clamp
//! particles do not move them. Force planes, an extensometer over the gauge length, the
//! clamp path and the lateral strain of the gauge section are recorded; the run stops at
//! fracture (force fallen below a fraction of its peak) or at a strain limit.

use super::properties::{peak_index, rp02, window_slope, TensileProperties};
use super::sensors::{DisplacementSensor, ForcePlane};
use crate::dem::{Diverged, Simulation};
use glam::DVec3;
use serde::Serialize;

/// Settings of a tensile test. The specimen's axis is z, centred at z = 0.
#[derive(Clone, Debug, PartialEq)]
pub struct TensileSpec {
    /// Length of each clamp zone along z, m.
    pub clamp_length: f64,
    /// Extensometer gauge length L0, centred at z = 0, m.
    pub gauge_length: f64,
    /// Initial cross-section of the gauge section S0, m².
    pub area: f64,
    /// Force planes (z positions, m); the first is the gauge sensor used for stress.
    pub sensors: Vec<f64>,
    /// Rising-branch stress window, as fractions of Rm, for E and ν.
    pub modulus_window: (f64, f64),
    /// Clamp motion, sampling and stop rules (the stop rule follows the gauge force).
    pub loading: Loading,
}

/// One recorded point of the curve.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct TensileSample {
    /// Time, s.
    pub time_s: f64,
    /// Axial clamp displacement, m.
    pub clamp_displacement_m: f64,
    /// Clamp displacement over the free length between the clamps.
    pub clamp_strain: f64,
    /// Extensometer strain.
    pub strain: f64,
    /// Lateral strain of the gauge section.
    pub lateral_strain: f64,
    /// Axial force of each sensor, N.
    pub forces_n: Vec<f64>,
    /// Gauge force / S0, Pa.
    pub stress_pa: f64,
    /// Broken bonds so far.
    pub broken_bonds: usize,
}

/// Curve and properties of one test.
#[derive(Clone, Debug, Serialize)]
pub struct TensileResult {
    /// Recorded samples.
    pub curve: Vec<TensileSample>,
    /// Extracted properties.
    pub properties: TensileProperties,
    /// Steps run.
    pub steps: u64,
    /// Whether the run ended by fracture (force drop) rather than a limit.
    pub fractured: bool,
}

/// Group ids of the clamp zones (tensile and shear tests).
pub(crate) const BOTTOM: u16 = 1;
pub(crate) const TOP: u16 = 2;

/// Make the spheres within `clamp_length` of the lowest and highest z the BOTTOM and TOP
/// clamp groups; returns the z of every sphere and the free length between the clamps.
pub(crate) fn clamp_ends(sim: &mut Simulation, clamp_length: f64) -> (Vec<f64>, f64) {
    let z: Vec<f64> = sim.particles.position.iter().map(|p| p.z).collect();
    let zmin = z.iter().cloned().fold(f64::INFINITY, f64::min);
    let zmax = z.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    for (i, &zi) in z.iter().enumerate() {
        if zi < zmin + clamp_length {
            sim.set_group(i, BOTTOM);
        } else if zi > zmax - clamp_length {
            sim.set_group(i, TOP);
        }
    }
    sim.recompute_time_step();
    // Per-bond forces are needed only in the sampled steps.
    sim.set_record_forces(false);
    let free_length = (zmax - clamp_length) - (zmin + clamp_length);
    (z, free_length)
}

/// Half-cosine ramp from 0 to 1 over `ramp_time`, s.
pub(crate) fn ramp(t: f64, ramp_time: f64) -> f64 {
    if ramp_time > 0.0 && t < ramp_time {
        0.5 * (1.0 - (std::f64::consts::PI * t / ramp_time).cos())
    } else {
        1.0
    }
}

/// Two layers of free particles (one mean radius thick) at `z = ∓offset` and the distance
/// between their mean reference heights, m: the gauge of an extensometer or a shear-strain
/// sensor. `z` holds the particles' heights relative to the specimen centre.
pub(crate) fn layer_pair(
    sim: &Simulation,
    z: &[f64],
    offset: f64,
) -> (DisplacementSensor, DisplacementSensor, f64) {
    let r_mean = sim.particles.mean_radius();
    let band = |centre: f64| -> Vec<usize> {
        (0..z.len())
            .filter(|&i| (z[i] - centre).abs() < r_mean && sim.particles.group[i] == 0)
            .collect()
    };
    let lower = DisplacementSensor::new(sim, band(-offset));
    let upper = DisplacementSensor::new(sim, band(offset));
    let mean_z = |s: &DisplacementSensor| {
        s.reference.iter().map(|p| p.z).sum::<f64>() / s.reference.len().max(1) as f64
    };
    let span = mean_z(&upper) - mean_z(&lower);
    (lower, upper, span)
}

/// A sensor on one particle of the moving clamp: the clamp path.
pub(crate) fn clamp_probe(sim: &Simulation) -> DisplacementSensor {
    let one = (0..sim.particles.len())
        .filter(|&i| sim.particles.group[i] == TOP)
        .take(1)
        .collect();
    DisplacementSensor::new(sim, one)
}

/// How a clamp-driven test (tensile or shear) moves its top clamp, samples and stops.
#[derive(Clone, Debug, PartialEq)]
pub struct Loading {
    /// Velocity of the top clamp after the ramp, m/s.
    pub velocity: DVec3,
    /// Duration of the half-cosine velocity ramp, s.
    pub ramp_time: f64,
    /// Record a sample every this many steps.
    pub sample_every: u64,
    /// Hard limit on steps.
    pub max_steps: u64,
    /// After the peak, stop when the test's load falls below this fraction of it (once a
    /// bond has broken).
    pub stop_fraction: f64,
    /// Stop when the clamp-path strain exceeds this.
    pub max_strain: f64,
    /// ParaView frames, if wanted.
    pub frames: Option<super::vtk::Frames>,
}

/// What one sample of a clamp-driven test reports to the loop.
pub(crate) struct Reading {
    /// The load the stop rule follows, N.
    pub force: f64,
    /// Clamp-path strain.
    pub clamp_strain: f64,
}

/// Drive the top clamp through its ramp, step, and every `sample_every` steps call `sample`
/// (with the bonds broken so far). Stops at fracture (the load fell below `stop_fraction` of
/// its peak after a bond broke), at `max_strain` of the clamp path or after `max_steps`.
/// Returns the steps run and whether it ended by fracture.
pub(crate) fn drive(
    sim: &mut Simulation,
    loading: &Loading,
    mut sample: impl FnMut(&mut Simulation, usize) -> Reading,
) -> Result<(u64, bool), Diverged> {
    let mut peak = 0.0f64;
    let mut broken_total = 0usize;
    let mut step = 0u64;
    while step < loading.max_steps {
        sim.set_group_velocity(TOP, loading.velocity * ramp(sim.time(), loading.ramp_time));
        if (step + 1) % loading.sample_every == 0
            || loading.frames.as_ref().is_some_and(|f| f.due_next(step))
        {
            sim.record_next_step();
        }
        broken_total += sim.step()?.bonds_broken;
        step += 1;
        super::vtk::write_if_due(loading.frames.as_ref(), sim, step);
        if step % loading.sample_every != 0 {
            continue;
        }
        let reading = sample(sim, broken_total);
        peak = peak.max(reading.force);
        if peak > 0.0 && reading.force < loading.stop_fraction * peak && broken_total > 0 {
            return Ok((step, true));
        }
        if reading.clamp_strain > loading.max_strain {
            break;
        }
    }
    Ok((step, false))
}

/// Run a tensile test on `sim` (particles, bonds and laws already set up).
pub fn run_tensile(sim: &mut Simulation, spec: &TensileSpec) -> Result<TensileResult, Diverged> {
    let (z, free_length) = clamp_ends(sim, spec.clamp_length);
    let half = 0.5 * spec.gauge_length;
    let (lower, upper, gauge_ref) = layer_pair(sim, &z, half);
    let gauge = DisplacementSensor::new(
        sim,
        (0..z.len())
            .filter(|&i| z[i].abs() < half && sim.particles.group[i] == 0)
            .collect(),
    );
    let planes: Vec<ForcePlane> = spec.sensors.iter().map(|&s| ForcePlane::z(s)).collect();
    let clamp_probe = clamp_probe(sim);
    let mut curve = Vec::new();
    let (steps, fractured) = drive(sim, &spec.loading, |sim, broken_total| {
        let forces: Vec<f64> = planes.iter().map(|p| p.read(sim).z).collect();
        let clamp = clamp_probe.read(sim).z;
        let strain = if gauge_ref > 0.0 {
            (upper.read(sim).z - lower.read(sim).z) / gauge_ref
        } else {
            0.0
        };
        let force = forces.first().copied().unwrap_or(0.0);
        let sample = TensileSample {
            time_s: sim.time(),
            clamp_displacement_m: clamp,
            clamp_strain: clamp / free_length,
            strain,
            lateral_strain: gauge.lateral_strain(sim, DVec3::ZERO),
            stress_pa: force / spec.area,
            forces_n: forces,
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
    Ok(TensileResult {
        curve,
        properties,
        steps,
        fractured,
    })
}

/// Properties of a recorded curve.
pub fn extract(curve: &[TensileSample], spec: &TensileSpec) -> TensileProperties {
    let stresses: Vec<f64> = curve.iter().map(|s| s.stress_pa).collect();
    let peak = peak_index(&stresses);
    let rm = curve.get(peak).map_or(0.0, |s| s.stress_pa);
    let window = (spec.modulus_window.0 * rm, spec.modulus_window.1 * rm);
    let rising = &curve[..(peak + 1).min(curve.len())];
    let fit = |x: fn(&TensileSample) -> f64, y: fn(&TensileSample) -> f64| {
        window_slope(rising, |s| s.stress_pa, window, x, y)
    };
    let e = fit(|s| s.strain, |s| s.stress_pa);
    let e_clamp = fit(|s| s.clamp_strain, |s| s.stress_pa);
    let nu = -fit(|s| s.strain, |s| s.lateral_strain);
    let strain: Vec<f64> = curve.iter().map(|s| s.strain).collect();
    let stress: Vec<f64> = curve.iter().map(|s| s.stress_pa).collect();
    let disagreement = curve.get(peak).map_or(0.0, |s| {
        let g = s.forces_n.first().copied().unwrap_or(0.0);
        s.forces_n
            .iter()
            .map(|f| ((f - g) / g).abs())
            .fold(0.0, f64::max)
    });
    let after = curve.iter().skip(peak).find(|s| {
        s.forces_n.first().copied().unwrap_or(0.0) < spec.loading.stop_fraction * rm * spec.area
    });
    TensileProperties {
        youngs_modulus_pa: e,
        youngs_modulus_clamp_pa: e_clamp,
        poisson_ratio: nu,
        tensile_strength_pa: rm,
        strain_at_peak: curve.get(peak).map_or(0.0, |s| s.strain),
        strain_at_break: after.map(|s| s.strain),
        rp02_pa: if e.is_finite() {
            rp02(&strain, &stress, e, peak)
        } else {
            None
        },
        sensor_disagreement: disagreement,
        quasi_static: disagreement < 0.02,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn loading() -> Loading {
        Loading {
            velocity: DVec3::new(0.0, 0.0, 0.1),
            ramp_time: 0.0,
            sample_every: 10,
            max_steps: 1,
            stop_fraction: 0.3,
            max_strain: 0.01,
            frames: None,
        }
    }

    #[test]
    fn curves_with_no_or_one_sample_give_no_properties_and_no_panic() {
        let spec = TensileSpec {
            clamp_length: 1e-3,
            gauge_length: 1e-2,
            area: 1e-5,
            sensors: vec![0.0],
            modulus_window: (0.1, 0.5),
            loading: loading(),
        };
        let p = extract(&[], &spec);
        assert!(p.youngs_modulus_pa.is_nan() && p.strain_at_break.is_none());
        let one = TensileSample {
            time_s: 0.0,
            clamp_displacement_m: 0.0,
            clamp_strain: 0.0,
            strain: 0.0,
            lateral_strain: 0.0,
            forces_n: vec![0.0],
            stress_pa: 0.0,
            broken_bonds: 0,
        };
        assert!(extract(&[one], &spec).youngs_modulus_pa.is_nan());
        let shear = crate::experiment::shear::ShearSpec {
            clamp_length: 1e-3,
            area: 1e-5,
            modulus_window: (0.1, 1.0),
            loading: loading(),
        };
        assert!(crate::experiment::shear::extract(&[], &shear)
            .shear_modulus_pa
            .is_nan());
    }
}
