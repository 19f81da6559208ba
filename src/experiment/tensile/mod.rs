//! The tensile test (thesis §4.3.1): the bottom clamp zone is fixed, the top clamp zone moves at
//! a prescribed velocity reached through a smooth ramp (no shock wave), forces on clamp
//! particles do not move them. Force planes, an extensometer over the gauge length, the
//! clamp path and the lateral strain of the gauge section are recorded; the run stops at
//! fracture (force fallen below a fraction of its peak) or at a strain limit.
//!
//! Elongation follows ISO 6892-1 as carried over into IS 1608:2005 §11: the total extension
//! at fracture A_t is the extensometer's strain just before the sudden drop of force, the
//! elongation after fracture A is A_t less its elastic part (stress at fracture / E), and
//! either is valid only when the fracture lies between the extensometer's marks.

pub mod fit;
mod settings;
pub mod specimens;
pub use settings::*;

use crate::dem::{Diverged, Simulation};
use crate::experiment::clamps::{clamp_ends, clamp_probe, drive, layer_pair, Loading, Reading};
use crate::experiment::properties::{
    modulus_below_yield, peak_index, rp02, slope_over, window_slope, yield_point,
    TensileProperties, INITIAL_WINDOW,
};
use crate::experiment::sensors::{attached, DisplacementSensor, ForcePlane};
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
    /// E's stress window as fractions of the curve's peak, in place of the window below
    /// yield (None: [`modulus_below_yield`]); for elastic bars pulled short of any yield,
    /// whose whole curve is straight.
    pub modulus_window: Option<(f64, f64)>,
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
    /// Cross-section of the narrowest layer of the gauge section over its initial one (from
    /// the layers' polar second moments about their centroids).
    pub neck_area_ratio: f64,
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
    /// Reference height of the fracture from the specimen centre, m (None: no fracture).
    pub fracture_position_m: Option<f64>,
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
    let neck = NeckGauge::new(sim, &gauge.particles);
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
            neck_area_ratio: neck.narrowest(sim),
        };
        let clamp_strain = sample.clamp_strain;
        curve.push(sample);
        Reading {
            force,
            clamp_strain,
        }
    })?;
    let fracture_position_m = if fractured {
        fracture_height(sim, &z)
    } else {
        None
    };
    let properties = extract(&curve, spec, fracture_position_m);
    Ok(TensileResult {
        curve,
        properties,
        steps,
        fractured,
        fracture_position_m,
    })
}

/// The gauge section in layers one mean diameter thick, for the narrowest cross-section.
struct NeckGauge {
    /// Particles of each layer (layers of fewer than [`NeckGauge::MIN_LAYER`] are left out).
    layers: Vec<Vec<usize>>,
    /// Initial polar second moment per particle about the layer's centroid, m².
    initial: Vec<f64>,
}

impl NeckGauge {
    /// Fewest particles a layer needs for its spread to stand for its cross-section.
    const MIN_LAYER: usize = 8;

    fn new(sim: &Simulation, gauge: &[usize]) -> Self {
        let width = 2.0 * sim.particles.mean_radius();
        let mut by_layer: std::collections::BTreeMap<i64, Vec<usize>> = Default::default();
        // Only bonded spheres: one that loses every bond is debris, left out of the section
        // (`moment`), and one never bonded could not be told from it.
        for &i in gauge.iter().filter(|&&i| attached(sim, i)) {
            let z = sim.particles.position[i].z;
            by_layer
                .entry((z / width).floor() as i64)
                .or_default()
                .push(i);
        }
        let layers: Vec<Vec<usize>> = by_layer
            .into_values()
            .filter(|l| l.len() >= Self::MIN_LAYER)
            .collect();
        let initial = layers.iter().map(|l| Self::moment(sim, l)).collect();
        Self { layers, initial }
    }

    /// Mean squared distance of the layer's particles that still have a bond from their
    /// centroid in x–y, m² (NaN when fewer than [`NeckGauge::MIN_LAYER`] have).
    fn moment(sim: &Simulation, layer: &[usize]) -> f64 {
        let p = &sim.particles.position;
        let body: Vec<usize> = layer
            .iter()
            .copied()
            .filter(|&i| attached(sim, i))
            .collect();
        if body.len() < Self::MIN_LAYER {
            return f64::NAN;
        }
        let n = body.len() as f64;
        let (cx, cy) = body
            .iter()
            .fold((0.0, 0.0), |(x, y), &i| (x + p[i].x, y + p[i].y));
        let (cx, cy) = (cx / n, cy / n);
        body.iter()
            .map(|&i| (p[i].x - cx).powi(2) + (p[i].y - cy).powi(2))
            .sum::<f64>()
            / n
    }

    /// Smallest current-over-initial cross-section of the layers (1 without layers).
    fn narrowest(&self, sim: &Simulation) -> f64 {
        self.layers
            .iter()
            .zip(&self.initial)
            .filter(|(_, &i0)| i0 > 0.0)
            .map(|(l, &i0)| Self::moment(sim, l) / i0)
            .filter(|ratio| ratio.is_finite())
            .fold(1.0, f64::min)
    }
}

/// Force-plane heights (m from the centre; the gauge sensor at 0 first) for a bar whose
/// parallel length reaches `parallel_half` either side of the centre and whose free length
/// between the clamp zones reaches `free_half`: two planes near the ends of the parallel
/// length, and one in each shoulder where the free length reaches past it. Every plane lies
/// in the free length, so none reads a clamp's rigid motion as zero force.
pub fn sensor_heights(parallel_half: f64, free_half: f64) -> Vec<f64> {
    let reach = 0.9 * parallel_half.min(free_half);
    let mut heights = vec![0.0, reach, -reach];
    if free_half > parallel_half {
        heights.push(0.5 * (parallel_half + free_half));
    }
    heights
}

/// Where a bar broke: the reference height (m from the centre) of the layer, one mean
/// diameter thick, that holds the most broken bonds (the lowest such layer on a tie); None
/// when no bond broke. `z` holds every sphere's height at the start of the test.
pub(crate) fn fracture_height(sim: &Simulation, z: &[f64]) -> Option<f64> {
    let width = 2.0 * sim.particles.mean_radius();
    let mut layers: std::collections::BTreeMap<i64, (usize, f64)> = Default::default();
    for b in 0..sim.bonds.len() {
        if sim.bonds.is_intact(b) {
            continue;
        }
        let [i, j] = sim.bonds.pair(b);
        let mid = 0.5 * (z[i] + z[j]);
        let layer = layers.entry((mid / width).floor() as i64).or_default();
        layer.0 += 1;
        layer.1 += mid;
    }
    let most = layers.values().map(|l| l.0).max()?;
    layers
        .values()
        .find(|l| l.0 == most)
        .map(|&(count, sum)| sum / count as f64)
}

/// Properties of a recorded curve; `fracture_position_m` is where the bar broke (None: it
/// did not), m from the centre.
pub fn extract(
    curve: &[TensileSample],
    spec: &TensileSpec,
    fracture_position_m: Option<f64>,
) -> TensileProperties {
    let stresses: Vec<f64> = curve.iter().map(|s| s.stress_pa).collect();
    let peak = peak_index(&stresses);
    let rm = curve.get(peak).map_or(0.0, |s| s.stress_pa);
    let rising = &curve[..(peak + 1).min(curve.len())];
    // Slope of `y` against `x` over the samples whose stress lies in `window` × Rm.
    let fit = |window: (f64, f64), x: fn(&TensileSample) -> f64, y: fn(&TensileSample) -> f64| {
        window_slope(
            rising,
            |s| s.stress_pa,
            (window.0 * rm, window.1 * rm),
            x,
            y,
        )
    };
    let column = |x: fn(&TensileSample) -> f64| curve.iter().map(x).collect::<Vec<f64>>();
    let strain = column(|s| s.strain);
    let stress = column(|s| s.stress_pa);
    let lateral = column(|s| s.lateral_strain);
    // A window the spec fixes replaces the one below yield, which is then not taken.
    let modulus_fit = spec
        .modulus_window
        .is_none()
        .then(|| modulus_below_yield(&strain, &stress, peak))
        .flatten();
    let (e, e_clamp, nu) = match spec.modulus_window {
        Some(window) => (
            fit(window, |s| s.strain, |s| s.stress_pa),
            fit(window, |s| s.clamp_strain, |s| s.stress_pa),
            -fit(window, |s| s.strain, |s| s.lateral_strain),
        ),
        // E's samples give the clamp path's modulus and ν too.
        None => {
            let over_window = |x: &[f64], y: &[f64]| {
                modulus_fit
                    .as_ref()
                    .map_or(f64::NAN, |f| slope_over(f.samples, x, y))
            };
            (
                modulus_fit.as_ref().map_or(f64::NAN, |f| f.modulus_pa),
                over_window(&column(|s| s.clamp_strain), &stress),
                -over_window(&strain, &lateral),
            )
        }
    };
    let initial_modulus = fit(INITIAL_WINDOW, |s| s.strain, |s| s.stress_pa);
    let initial_nu = -fit(INITIAL_WINDOW, |s| s.strain, |s| s.lateral_strain);
    let disagreement = curve.get(peak).map_or(0.0, |s| {
        let g = s.forces_n.first().copied().unwrap_or(0.0);
        s.forces_n
            .iter()
            .map(|f| ((f - g) / g).abs())
            .fold(0.0, f64::max)
    });
    // The moment of fracture: the sample just before the first sudden fall of force at or
    // after the peak that the force never recovers half of, sudden meaning faster than an
    // elastic unloading at the clamps' pace (Δσ < −E Δε_clamp; a neck or damage softens far
    // slower; a ductile bar's bonds breaking one by one make short dips that it climbs back
    // out of); failing that, before the largest fall.
    let fall = |k: usize| curve[k].stress_pa - curve[k + 1].stress_pa;
    let after_peak = peak..curve.len().saturating_sub(1);
    // Highest stress after each sample.
    let mut later_max = vec![f64::NEG_INFINITY; curve.len() + 1];
    for k in (0..curve.len()).rev() {
        later_max[k] = later_max[k + 1].max(curve[k].stress_pa);
    }
    let at_fracture = fracture_position_m.and_then(|_| {
        after_peak
            .clone()
            .find(|&k| {
                e.is_finite()
                    && fall(k) > e * (curve[k + 1].clamp_strain - curve[k].clamp_strain)
                    && later_max[k + 1] < curve[k].stress_pa - 0.5 * fall(k)
            })
            .or_else(|| after_peak.max_by(|&a, &b| fall(a).total_cmp(&fall(b)).then(b.cmp(&a))))
            .map(|k| &curve[k])
    });
    let in_gauge = fracture_position_m.map(|zf| zf.abs() <= 0.5 * spec.gauge_length);
    let total_at_break = at_fracture
        .filter(|_| in_gauge == Some(true))
        .map(|s| s.strain);
    let rp02_pa = if e.is_finite() {
        rp02(&strain, &stress, e, peak)
    } else {
        None
    };
    let yield_pt = yield_point(&strain, &stress, peak);
    let plastic_lateral = crate::experiment::properties::plastic_lateral_ratio(
        &strain, &lateral, &stress, e, nu, peak,
    );
    let strain_at_peak = curve.get(peak).map_or(0.0, |s| s.strain);
    let lower_yield_pa = yield_pt.map(|(_, low)| low).or(rp02_pa);
    let yield_tangent = lower_yield_pa.and_then(|y| {
        crate::experiment::properties::yield_tangent_ratio(&strain, &stress, peak, y, e)
    });
    TensileProperties {
        youngs_modulus_pa: e,
        modulus_fit,
        youngs_modulus_clamp_pa: e_clamp,
        poisson_ratio: nu,
        initial_modulus_pa: initial_modulus,
        initial_poisson_ratio: initial_nu,
        tensile_strength_pa: rm,
        strain_at_peak,
        total_strain_at_break: total_at_break,
        strain_at_break: total_at_break
            .zip(at_fracture)
            .filter(|_| e.is_finite() && e > 0.0)
            .map(|(a_t, s)| a_t - s.stress_pa / e),
        fracture_position_m,
        fracture_in_gauge: in_gauge,
        rp02_pa,
        upper_yield_pa: yield_pt.map(|(high, _)| high),
        lower_yield_pa,
        uniform_elongation: if e.is_finite() && e > 0.0 {
            strain_at_peak - rm / e
        } else {
            f64::NAN
        },
        plastic_lateral_ratio: plastic_lateral,
        yield_tangent_ratio: yield_tangent,
        reduction_of_area: at_fracture
            .filter(|_| in_gauge == Some(true))
            .map(|s| 1.0 - s.neck_area_ratio),
        sensor_disagreement: disagreement,
        quasi_static: disagreement < 0.02,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::properties::{ModulusReference, MODULUS_WINDOW};

    fn loading() -> Loading {
        Loading {
            velocity: DVec3::new(0.0, 0.0, 0.1),
            ramp_time: 0.0,
            sample_every: 10,
            max_steps: 1,
            stop_fraction: 0.3,
            max_strain: 0.01,
            frames: None,
            later: None,
        }
    }

    /// A 10 mm gauge on a 10 mm² section.
    fn spec() -> TensileSpec {
        TensileSpec {
            clamp_length: 1e-3,
            gauge_length: 1e-2,
            area: 1e-5,
            sensors: vec![0.0],
            modulus_window: None,
            loading: loading(),
        }
    }

    #[test]
    fn curves_with_no_or_one_sample_give_no_properties_and_no_panic() {
        let spec = spec();
        let p = extract(&[], &spec, None);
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
            neck_area_ratio: 1.0,
        };
        assert!(extract(&[one], &spec, Some(0.0)).youngs_modulus_pa.is_nan());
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

    /// A sample at extensometer and clamp strain `strain` and stress `stress` on a 10 mm²
    /// section, with lateral strain `−ν strain`.
    fn sample(k: usize, strain: f64, stress: f64, nu: f64, neck: f64) -> TensileSample {
        TensileSample {
            time_s: k as f64,
            clamp_displacement_m: 0.0,
            clamp_strain: strain,
            strain,
            lateral_strain: -nu * strain,
            forces_n: vec![stress * 1e-5],
            stress_pa: stress,
            broken_bonds: 0,
            neck_area_ratio: neck,
        }
    }

    /// An elastic–brittle curve: stress E·ε up to Rm at ε = 1e-3, then, after fracture,
    /// the force falls to a tenth in one sample while the extensometer either opens (the
    /// crack lies between its marks) or springs back (the crack lies outside them).
    fn brittle_curve(strain_after: f64) -> Vec<TensileSample> {
        let e = 2e11;
        let mut curve: Vec<TensileSample> = (0..=10)
            .map(|k| {
                let strain = 1e-4 * k as f64;
                sample(k, strain, e * strain, 0.2, 1.0)
            })
            .collect();
        let mut broken = curve[10].clone();
        broken.strain = strain_after;
        broken.stress_pa *= 0.1;
        broken.forces_n[0] *= 0.1;
        broken.broken_bonds = 40;
        curve.push(broken);
        curve
    }

    #[test]
    fn elongation_after_fracture_is_taken_at_fracture_and_only_between_the_marks() {
        let spec = spec();
        // Crack between the marks: A_t is the strain just before the force fell, and an
        // elastic–brittle bar keeps no elongation once its elastic part is taken off.
        let p = extract(&brittle_curve(3e-3), &spec, Some(1e-3));
        assert_eq!(p.fracture_in_gauge, Some(true));
        let a_t = p.total_strain_at_break.unwrap();
        assert!((a_t - 1e-3).abs() < 1e-12, "A_t = {a_t}");
        assert!(p.strain_at_break.unwrap().abs() < 1e-9, "{p:?}");
        // Crack outside the marks: the gauge section springs back; no elongation is claimed
        // (the old rule read the sprung-back strain, 1e-4 here, as the strain at break).
        let p = extract(&brittle_curve(1e-4), &spec, Some(6e-3));
        assert_eq!(p.fracture_in_gauge, Some(false));
        assert_eq!((p.total_strain_at_break, p.strain_at_break), (None, None));
        assert_eq!(p.fracture_position_m, Some(6e-3));
        // No fracture: no elongation at break either.
        let p = extract(&brittle_curve(1e-4), &spec, None);
        assert_eq!((p.strain_at_break, p.fracture_in_gauge), (None, None));
    }

    /// A steel-like curve sampled finely: elastic to ReH = 520 MPa, a fall to a plateau at
    /// 495 MPa (the lowest point 494 MPa) up to 1.7 %, hardening to Rm = 750 MPa at 12 %,
    /// a neck that lowers the force to 600 MPa and halves the narrowest section at 25 %,
    /// then fracture. `yield_drop`: false leaves out the fall (a continuous yield).
    fn ductile_curve(yield_drop: bool) -> Vec<TensileSample> {
        let e = 2e11;
        let stress_at = |x: f64| -> f64 {
            let yield_end = 520e6 / e;
            if x <= yield_end * (1.0 + 1e-9) {
                e * x
            } else if x <= 0.017 && yield_drop {
                if (x - 0.01).abs() < 2e-4 {
                    494e6
                } else {
                    495e6
                }
            } else if x <= 0.12 {
                let start = if yield_drop { 0.017 } else { yield_end };
                let s0 = if yield_drop { 495e6 } else { 520e6 };
                let t = (x - start) / (0.12 - start);
                s0 + (750e6 - s0) * (1.0 - (1.0 - t) * (1.0 - t))
            } else {
                750e6 - 150e6 * (x - 0.12) / 0.13
            }
        };
        let mut curve: Vec<TensileSample> = (0..=2500)
            .map(|k| {
                let strain = 1e-4 * k as f64;
                let neck = if strain > 0.12 {
                    1.0 - 0.5 * (strain - 0.12) / 0.13
                } else {
                    1.0 - strain
                };
                sample(k, strain, stress_at(strain), 0.3, neck)
            })
            .collect();
        // A bond breaking after the peak: a sudden dip that the force climbs back out of.
        let dip = &mut curve[1800];
        dip.stress_pa *= 0.9;
        dip.forces_n[0] *= 0.9;
        let mut broken = curve.last().unwrap().clone();
        broken.strain += 1e-4;
        broken.clamp_strain += 1e-4;
        broken.stress_pa *= 0.05;
        broken.forces_n[0] *= 0.05;
        broken.broken_bonds = 100;
        curve.push(broken);
        curve
    }

    #[test]
    fn iso_6892_properties_of_a_ductile_curve() {
        let spec = spec();
        let p = extract(&ductile_curve(true), &spec, Some(0.0));
        let close = |a: f64, b: f64, tol: f64| (a - b).abs() <= tol * b.abs();
        assert!(
            close(p.youngs_modulus_pa, 2e11, 1e-9),
            "E {}",
            p.youngs_modulus_pa
        );
        assert!(close(p.upper_yield_pa.unwrap(), 520e6, 1e-9), "{p:?}");
        assert_eq!(p.lower_yield_pa, Some(494e6));
        assert!(close(p.tensile_strength_pa, 750e6, 1e-9));
        // Ag: strain at Rm less its elastic part.
        assert!(
            close(p.uniform_elongation, 0.12 - 750e6 / 2e11, 1e-6),
            "{p:?}"
        );
        // A: the strain at fracture (not at the dip) less the elastic part of the stress.
        let at_break = 750e6 - 150e6 * 0.13 / 0.13;
        assert!(
            close(p.strain_at_break.unwrap(), 0.25 - at_break / 2e11, 1e-6),
            "{p:?}"
        );
        // Z from the narrowest section just before fracture.
        assert!(close(p.reduction_of_area.unwrap(), 0.5, 1e-6), "{p:?}");
        // Without a fall there is no ReH, and the lower yield strength is Rp0.2.
        let p = extract(&ductile_curve(false), &spec, Some(0.0));
        assert_eq!(p.upper_yield_pa, None);
        let rp = p.rp02_pa.expect("Rp0.2");
        assert_eq!(p.lower_yield_pa, Some(rp));
        assert!(rp > 520e6 && rp < 600e6, "Rp0.2 {rp}");
    }

    #[test]
    fn e_is_taken_below_yield_and_the_initial_modulus_below_a_gradual_bend() {
        let spec = spec();
        // A bonded bar's curve: linear at 240 GPa with ν = 0.34 to 250 MPa, then a gradual
        // bend (the tangent falls linearly to zero at 0.4 %) and a plateau at Rm.
        let (e0, nu0) = (240e9, 0.34);
        let bend_start = 250e6 / e0;
        let stress_at = |x: f64| -> f64 {
            let end = 4e-3;
            if x <= bend_start {
                e0 * x
            } else if x <= end {
                let t = (x - bend_start) / (end - bend_start);
                e0 * bend_start + e0 * (end - bend_start) * (t - 0.5 * t * t)
            } else {
                e0 * bend_start + 0.5 * e0 * (end - bend_start)
            }
        };
        let bent: Vec<TensileSample> = (0..=600)
            .map(|k| {
                let x = 1e-5 * k as f64;
                sample(k, x, stress_at(x), nu0, 1.0)
            })
            .collect();
        let p = extract(&bent, &spec, None);
        let close = |a: f64, b: f64, tol: f64| (a - b).abs() <= tol * b.abs();
        assert!(close(p.initial_modulus_pa, e0, 1e-9), "{p:?}");
        assert!(close(p.initial_poisson_ratio, nu0, 1e-9), "{p:?}");
        // E's window, 10–40 % of Rp0.2, ends below the bend: E, ν and the clamp path's
        // modulus are the straight part's, and the window is reported straight.
        let fit = p.modulus_fit.clone().expect("a window");
        assert_eq!(fit.reference, ModulusReference::Rp02);
        assert!(fit.reference_pa * MODULUS_WINDOW.1 < 250e6, "{fit:?}");
        assert!(close(p.youngs_modulus_pa, e0, 1e-9), "{p:?}");
        assert!(close(p.poisson_ratio, nu0, 1e-9), "{p:?}");
        assert!(close(p.youngs_modulus_clamp_pa, e0, 1e-9), "{p:?}");
        assert!(
            fit.curvature.abs() < 1e-9 && fit.r_squared > 1.0 - 1e-12,
            "{fit:?}"
        );
        // A straight curve: both windows give the same modulus.
        let straight: Vec<TensileSample> = (0..=100)
            .map(|k| sample(k, 1e-5 * k as f64, 2e11 * 1e-5 * k as f64, 0.3, 1.0))
            .collect();
        let p = extract(&straight, &spec, None);
        assert!(
            close(p.initial_modulus_pa, p.youngs_modulus_pa, 1e-12),
            "{p:?}"
        );
        assert!(close(p.initial_modulus_pa, 2e11, 1e-12), "{p:?}");
    }
}
