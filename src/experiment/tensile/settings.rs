//! The tensile test as an experiment file gives it (`[tensile]`): its settings and their
//! checks, what one replica measures, and its run on a cut bar.

use super::{run_tensile, sensor_heights, TensileSpec};
use crate::experiment::clamps::{
    check_free_length, check_loading_keys, defaults, Loading, PaceSwitch,
};
use crate::experiment::properties::TensileProperties;
use crate::experiment::{Bench, Curve, ExperimentKind, Measured, Outcome, Property, VirtualTest};
use crate::specimen::module::Module;
use crate::specimen::shapes::Shape;
use crate::util::check::{positive, within, FieldError};
use glam::DVec3;
use serde::{Deserialize, Serialize};

/// Tensile test settings.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct TensileConfig {
    /// Top clamp velocity, m/s.
    pub velocity_m_per_s: [f64; 3],
    /// Velocity ramp, s.
    #[serde(default)]
    pub ramp_s: f64,
    /// Clamp zone length, mm.
    pub clamp_length_mm: f64,
    /// Extensometer gauge length, mm (default 5 d for round bars, 0.75 of the narrow part
    /// for dog-bones).
    pub gauge_length_mm: Option<f64>,
    /// Stop after the peak when the force falls below this fraction of it.
    #[serde(default = "defaults::stop_fraction")]
    pub stop_fraction: f64,
    /// Stop at this clamp-path strain.
    #[serde(default = "defaults::max_strain")]
    pub max_strain: f64,
    /// Sample every this many steps.
    #[serde(default = "defaults::sample_every")]
    pub sample_every: u64,
    /// Upper limit on steps.
    #[serde(default = "defaults::max_steps")]
    pub max_steps: u64,
    /// Clamp-path strain past which the clamp speeds up to `fast_velocity_m_per_s` (the
    /// plastic range; ISO 6892-1 method A allows a higher rate there).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fast_after_clamp_strain: Option<f64>,
    /// Speed up at yield instead of at a clamp strain: once the force's tangent against the
    /// clamp strain has fallen below half its elastic value.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub fast_after_yield: bool,
    /// Top clamp velocity past `fast_after_clamp_strain` or yield, m/s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fast_velocity_m_per_s: Option<[f64; 3]>,
}

/// What one replica of a tensile test measured.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TensileMeasured {
    /// The properties of its curve.
    #[serde(flatten)]
    pub properties: TensileProperties,
    /// Whether it ended by fracture.
    pub fractured: bool,
    /// Force-plane positions along the bar axis from the centre, m.
    pub sensor_positions_m: Vec<f64>,
}

impl TensileMeasured {
    /// The value of a tensile property (None for another test's, or one not measured).
    pub fn get(&self, property: Property) -> Option<f64> {
        use Property::*;
        let p = &self.properties;
        match property {
            YoungsModulus => Some(p.youngs_modulus_pa),
            YoungsModulusClamp => Some(p.youngs_modulus_clamp_pa),
            PoissonRatio => Some(p.poisson_ratio),
            InitialModulus => Some(p.initial_modulus_pa),
            InitialPoissonRatio => Some(p.initial_poisson_ratio),
            TensileStrength => Some(p.tensile_strength_pa),
            StrainAtPeak => Some(p.strain_at_peak),
            StrainAtBreak => p.strain_at_break,
            Rp02 => p.rp02_pa,
            UpperYield => p.upper_yield_pa,
            LowerYield => p.lower_yield_pa,
            UniformElongation => Some(p.uniform_elongation),
            ReductionOfArea => p.reduction_of_area,
            SensorDisagreement => Some(p.sensor_disagreement),
            _ => None,
        }
    }
}

/// A pulling velocity: a positive z component, every component finite and at most 1 km/s.
fn pulling(v: [f64; 3]) -> bool {
    v[2] > 0.0 && v.iter().all(|c| c.is_finite() && c.abs() <= 1e3)
}

impl TensileConfig {
    /// The clamp loading, with ParaView frames when wanted.
    fn loading(&self, frames: Option<crate::experiment::vtk::Frames>) -> Loading {
        Loading {
            later: self.fast_velocity_m_per_s.and_then(|v| {
                let switch = match self.fast_after_clamp_strain {
                    Some(e) => PaceSwitch::ClampStrain(e),
                    None if self.fast_after_yield => PaceSwitch::Yield,
                    None => return None,
                };
                Some((switch, DVec3::from(v)))
            }),
            velocity: DVec3::from(self.velocity_m_per_s),
            ramp_time: self.ramp_s,
            sample_every: self.sample_every,
            max_steps: self.max_steps,
            stop_fraction: self.stop_fraction,
            max_strain: self.max_strain,
            frames,
        }
    }
}

impl VirtualTest for TensileConfig {
    fn kind(&self) -> ExperimentKind {
        ExperimentKind::Tensile
    }

    fn validate(&self) -> Result<(), FieldError> {
        let v = self.velocity_m_per_s;
        if v[2] <= 0.0 || v.iter().any(|v| !v.is_finite()) {
            return Err(FieldError::new(
                "tensile.velocity_m_per_s",
                "needs a positive z component (pulling)",
            ));
        }
        positive("tensile.clamp_length_mm", self.clamp_length_mm)?;
        if self.fast_after_yield && self.fast_after_clamp_strain.is_some() {
            return Err(FieldError::new(
                "tensile.fast_after_yield",
                "give fast_after_yield or fast_after_clamp_strain, not both",
            ));
        }
        let switch = self
            .fast_after_clamp_strain
            .or(self.fast_after_yield.then_some(0.0));
        match (switch, self.fast_velocity_m_per_s) {
            (None, None) => {}
            (Some(e), Some(v)) => {
                within("tensile.fast_after_clamp_strain", e, 0.0, 10.0)?;
                if !pulling(v) {
                    return Err(FieldError::new(
                        "tensile.fast_velocity_m_per_s",
                        "needs a positive z component (pulling), each at most 1000 m/s",
                    ));
                }
            }
            _ => {
                return Err(FieldError::new(
                    "tensile.fast_velocity_m_per_s",
                    "give fast_velocity_m_per_s with fast_after_clamp_strain or fast_after_yield, or none of them",
                ))
            }
        }
        if let Some(g) = self.gauge_length_mm {
            positive("tensile.gauge_length_mm", g)?;
        }
        check_loading_keys(
            "tensile",
            self.stop_fraction,
            self.max_strain,
            self.sample_every,
            self.max_steps,
        )
    }

    fn check_shape(&self, shape: &Shape) -> Result<(), FieldError> {
        if shape.gauge().is_none() {
            return Err(FieldError::new(
                "specimen.shape",
                format!(
                    "a tensile test needs a bar (din50125-b, iso527-*, shear-block), not {}",
                    shape.name()
                ),
            ));
        }
        Ok(())
    }

    fn check_bodies(&self, shape: &Shape, bodies: &[Module]) -> Result<(), FieldError> {
        let free = check_free_length(
            "tensile.clamp_length_mm",
            self.clamp_length_mm,
            shape,
            bodies,
        )?;
        // The extensometer's marks must lie between the clamp zones.
        let gauge = self
            .gauge_length_mm
            .map_or_else(|| shape.gauge().map_or(0.0, |g| g.1), |g| g * 1e-3);
        if 0.5 * gauge > free {
            let field = if self.gauge_length_mm.is_some() {
                "tensile.gauge_length_mm"
            } else {
                "tensile.clamp_length_mm"
            };
            return Err(FieldError::new(
                field,
                format!(
                    "the extensometer's marks ({:.3} mm apart) reach into the clamp zones: \
                     the free length is {:.3} mm",
                    gauge * 1e3,
                    2e3 * free
                ),
            ));
        }
        Ok(())
    }

    fn run(&self, bench: Bench<'_>) -> Result<Outcome, String> {
        let Bench {
            mut sim,
            pool,
            body,
            shape,
            frames,
            ..
        } = bench;
        let (area, gauge_default, parallel_half) = shape.gauge().expect("checked");
        let clamp = self.clamp_length_mm * 1e-3;
        let free_half = crate::experiment::clamps::free_half_length(body, clamp);
        let sensors = sensor_heights(parallel_half, free_half);
        let spec = TensileSpec {
            clamp_length: clamp,
            gauge_length: self.gauge_length_mm.map_or(gauge_default, |g| g * 1e-3),
            area,
            sensors: sensors.clone(),
            modulus_window: None,
            loading: self.loading(frames),
        };
        let r = pool
            .install(|| run_tensile(&mut sim, &spec))
            .map_err(|e| e.to_string())?;
        let mut columns: Vec<String> = [
            "time_s",
            "clamp_displacement_m",
            "clamp_strain",
            "strain",
            "lateral_strain",
            "stress_pa",
            "broken_bonds",
        ]
        .map(String::from)
        .to_vec();
        columns.extend(sensors.iter().map(|z| format!("force_n_at_z_{z:.4}")));
        let rows: Vec<Vec<f64>> = r
            .curve
            .iter()
            .map(|s| {
                let mut row = vec![
                    s.time_s,
                    s.clamp_displacement_m,
                    s.clamp_strain,
                    s.strain,
                    s.lateral_strain,
                    s.stress_pa,
                    s.broken_bonds as f64,
                ];
                row.extend(&s.forces_n);
                row
            })
            .collect();
        let curve = Curve {
            columns,
            rows,
            title: "Tensile test".into(),
            axes: ("strain".into(), "engineering stress".into()),
            series: vec![("extensometer".into(), 3, 5), ("clamp path".into(), 2, 5)],
        };
        let measured = Measured::Tensile(TensileMeasured {
            properties: r.properties,
            fractured: r.fractured,
            sensor_positions_m: sensors,
        });
        Ok(Outcome {
            measured,
            steps: r.steps,
            curve,
            time_step: None,
        })
    }

    fn missing_hint(&self, property: Property, replicas: &[&Measured]) -> String {
        // A bar that broke outside the extensometer's marks has no A or Z.
        let outside_gauge = replicas.iter().find_map(|m| match m {
            Measured::Tensile(t) if t.properties.fracture_in_gauge == Some(false) => {
                t.properties.fracture_position_m
            }
            _ => None,
        });
        match outside_gauge {
            Some(z)
                if matches!(
                    property,
                    Property::StrainAtBreak | Property::ReductionOfArea
                ) =>
            {
                format!(
                    "the bar broke outside the extensometer's marks, {:.1} mm from its centre, so \
                     it has no A or Z",
                    z.abs() * 1e3
                )
            }
            _ => "did the bar break? raise tensile.max_strain".into(),
        }
    }
}
