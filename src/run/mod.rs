//! The run layer: an experiment file → specimen → simulation → test → typed results, and
//! `demcal run`'s run folder.

pub mod check;
pub mod file;
pub mod measured;

pub use check::ConfigError;
pub use file::{Experiment, ExperimentFile, ExperimentKind};
pub use measured::{Measured, Property};

use crate::dem::{
    BondParams, Bonds, ContactLaw, ContactParams, Particles, SimParams, Simulation, Wall,
};
use crate::experiment::drop::{run_drop, DropResult, DropSpec};
use crate::experiment::oblique::{run_oblique, ObliqueResult, ObliqueSpec};
use crate::experiment::properties::MODULUS_WINDOW;
use crate::experiment::shear::{run_shear, ShearSpec};
use crate::experiment::tensile::{run_tensile, sensor_heights, Loading, TensileSpec};
use crate::output::{next_run_dir, write_csv, Axis, Plot, Series, Unit};
use crate::specimen::module::Module;
use crate::specimen::packing::PackSpec;
use crate::specimen::recipe;
use crate::specimen::shapes::{cut, Shape};
use file::ContactLawName;
use glam::DVec3;
use measured::{
    over_replicas, series_over_replicas, DropMeasured, ObliqueMeasured, ShearMeasured,
    TensileMeasured,
};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use serde_json::json;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

/// Why a run did not produce results.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The experiment file is invalid (exit code 2).
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The run failed (diverged, I/O); the run folder, if made, says why (exit code 1).
    #[error("{0}")]
    Failed(String),
}

fn bad(file: &Path, field: &str, message: impl Into<String>) -> RunError {
    RunError::Config(ConfigError::new(file, field, message))
}

/// Build the (rotated) module and the shape described by the file.
fn module_and_shape(cfg: &ExperimentFile, file: &Path) -> Result<(Module, Shape), RunError> {
    let s = &cfg.specimen;
    let mut module = match &s.module {
        Some(m) => {
            let path = file.parent().unwrap_or(Path::new(".")).join(m);
            Module::load(&path).map_err(|e| bad(file, "specimen.module", e.to_string()))?
        }
        None => {
            let spec = PackSpec {
                particles: s.particles.unwrap_or(0),
                mean_radius: s.mean_radius_mm.unwrap_or(0.0) * 1e-3,
                spread: s.spread,
                seed: s.seed,
                aspect: s.aspect,
                ..PackSpec::default()
            };
            // A bad specification is bad input (2); a packing that stalls is a failed run (1),
            // as in `demcal pack`.
            recipe::packed_module(&spec).map_err(|e| match e {
                crate::specimen::packing::PackError::Invalid(m) => bad(file, "specimen", m),
                stalled => RunError::Failed(format!("{}: {stalled}", file.display())),
            })?
        }
    };
    let rotations: Vec<recipe::Rotation> = s
        .rotate
        .iter()
        .map(|r| r.parse())
        .collect::<Result<_, String>>()
        .map_err(|e| bad(file, "specimen.rotate", e))?;
    recipe::rotate_all(&mut module, &rotations).map_err(|e| bad(file, "specimen.rotate", e))?;
    let dims: Vec<(String, f64)> = s.dims.iter().map(|(k, v)| (k.clone(), *v)).collect();
    let shape = Shape::from_name(&s.shape, &dims).map_err(|e| bad(file, "specimen.shape", e))?;
    Ok((module, shape))
}

/// Cut centres of `n` replicas: spread evenly along the module axis with the most room
/// around the shape (the module's centre for one).
fn replica_centres(module: &Module, shape: &Shape, n: usize) -> Vec<DVec3> {
    let [lo, hi] = module.region();
    let slack = 0.5 * (hi - lo) - shape.half_extents();
    let axis = if slack.x >= slack.y && slack.x >= slack.z {
        DVec3::X
    } else if slack.y >= slack.z {
        DVec3::Y
    } else {
        DVec3::Z
    };
    let room = slack.dot(axis).max(0.0);
    let turn = module.orientation();
    (0..n)
        .map(|k| {
            let offset = if n == 1 {
                0.0
            } else {
                -room + 2.0 * room * (k as f64 + 0.5) / n as f64
            };
            module.centre() + turn * (axis * offset)
        })
        .collect()
}

/// A sampled curve of one replica: named columns of numbers, and what to plot.
#[derive(Clone, Debug)]
pub struct Curve {
    /// Column names; the suffix gives the SI unit (`_pa`, `_s`, `_m`; strains by name).
    pub columns: Vec<String>,
    /// Rows of values, one per sample.
    pub rows: Vec<Vec<f64>>,
    /// Plot title.
    pub title: String,
    /// Plot axis quantities (the units follow from the first series' columns).
    pub axes: (String, String),
    /// Plotted series: name, x column, y column.
    pub series: Vec<(String, usize, usize)>,
}

impl Curve {
    /// The curve's plot.
    pub fn plot(&self) -> Plot {
        let unit = |c: usize| Unit::of_column(&self.columns[c]);
        let (x_unit, y_unit) = self
            .series
            .first()
            .map_or((Unit::Number, Unit::Number), |s| (unit(s.1), unit(s.2)));
        let mut plot = Plot::new(
            &self.title,
            Axis::new(&self.axes.0, x_unit),
            Axis::new(&self.axes.1, y_unit),
        );
        for (name, x, y) in &self.series {
            let points = self.rows.iter().map(|r| (r[*x], r[*y])).collect();
            plot = plot.with(Series::line(name, points));
        }
        plot
    }

    /// Write the curve as CSV and its plot as SVG.
    pub fn write(&self, csv: &Path, svg: &Path) -> std::io::Result<()> {
        let header: Vec<&str> = self.columns.iter().map(String::as_str).collect();
        write_csv(csv, &header, &self.rows)?;
        self.plot().write_svg(svg)
    }
}

/// What one replica produced.
#[derive(Clone, Debug)]
pub struct Replica {
    /// What it measured.
    pub measured: Measured,
    /// The recorded curve.
    pub curve: Curve,
    /// Steps integrated.
    pub steps: u64,
    /// Spheres of the specimen.
    pub particles: usize,
    /// Bonds made at the search radius.
    pub bonds: usize,
    /// Time step, s.
    pub time_step: f64,
}

/// The [`Loading`] of a tensile or shear file section `$t` (`TensileConfig` and
/// `ShearConfig` carry the same loading keys, kept flat in the file; `serde(flatten)` does not
/// combine with `deny_unknown_fields`, so they stay two structs).
macro_rules! loading_of {
    ($t:expr, $frames:expr, $later:expr) => {
        Loading {
            later: $later,
            velocity: DVec3::from($t.velocity_m_per_s),
            ramp_time: $t.ramp_s,
            sample_every: $t.sample_every,
            max_steps: $t.max_steps,
            stop_fraction: $t.stop_fraction,
            max_strain: $t.max_strain,
            frames: $frames,
        }
    };
}

/// Gravity of the drop test, m/s² (downwards along z).
pub const DROP_GRAVITY: f64 = 9.81;

/// The engine's bond and contact laws from the file's tables.
fn interaction_laws(cfg: &ExperimentFile) -> (BondParams, ContactParams) {
    let b = &cfg.bond;
    let bond = BondParams {
        micro_modulus: b.micro_modulus_pa,
        compression_ratio: b.compression_ratio,
        shear_ratio: b.shear_ratio,
        damping_ratio: b.damping_ratio,
        max_strain: b.max_strain,
        shear_strength: None,
        plasticity: b.plasticity(),
        volumetric_modulus: b.volumetric_ratio * b.micro_modulus_pa,
        rebond_overlap: b.rebond_overlap,
    };
    let c = &cfg.contact;
    let modulus = c.modulus_pa.unwrap_or(b.micro_modulus_pa);
    let contact = ContactParams {
        law: match c.law {
            ContactLawName::Hertz => ContactLaw::Hertz {
                youngs_modulus: modulus,
                poisson_ratio: c.poisson_ratio,
            },
            ContactLawName::Linear => ContactLaw::Linear {
                modulus,
                tangential_ratio: c.tangential_ratio,
            },
        },
        damping_ratio: c.damping_ratio,
        viscoelastic_time: c.viscoelastic_time_s,
        static_friction: c.friction,
        dynamic_friction: c.friction,
        allow_attraction: false,
    };
    (bond, contact)
}

/// Build the simulation of one cut body and run the experiment on it. `frames` names a
/// folder for ParaView frames when the file asks for them.
fn run_replica(
    cfg: &ExperimentFile,
    body: &Module,
    shape: &Shape,
    pool: &Arc<rayon::ThreadPool>,
    frames_dir: Option<PathBuf>,
) -> Result<Replica, String> {
    let particles =
        Particles::from_spheres(&body.positions, &body.radii, cfg.material.density_kg_per_m3);
    let (bond, contact) = interaction_laws(cfg);
    let bonds =
        pool.install(|| Bonds::within_search_radius(&particles, &bond, cfg.bond.search_radius));
    // The drop test is the only one under gravity and with a floor.
    let drop = matches!(cfg.experiment, Experiment::Drop(_));
    let params = SimParams {
        bond,
        contact: Some(contact),
        gravity: if drop {
            DVec3::new(0.0, 0.0, -DROP_GRAVITY)
        } else {
            DVec3::ZERO
        },
        local_damping: cfg.engine.local_damping,
        mass_scale: cfg.engine.mass_scale,
        safety_factor: cfg.engine.safety_factor,
        ..SimParams::default()
    };
    // The drop and oblique impact tests have a floor.
    let floor = drop || matches!(cfg.experiment, Experiment::Oblique(_));
    let walls = if floor {
        vec![Wall::fixed(DVec3::ZERO, DVec3::Z)]
    } else {
        vec![]
    };
    let (n_particles, n_bonds) = (particles.len(), bonds.len());
    let make_sim = || {
        Simulation::new(
            particles.clone(),
            bonds.clone(),
            walls.clone(),
            params.clone(),
        )
        .with_pool(pool.clone())
    };
    let mut sim = make_sim();
    let frames =
        frames_dir
            .filter(|_| cfg.output.vtk_every > 0)
            .map(|dir| crate::experiment::vtk::Frames {
                dir,
                every: cfg.output.vtk_every,
            });
    // Experiments step one at a time; running them inside the pool keeps each step from
    // waking the pool's threads anew.
    // The impact tests may refine the step of a lone sphere (its floor contact).
    let mut time_step = sim.dt();
    let (measured, steps, curve) = match &cfg.experiment {
        Experiment::Drop(d) => {
            let spec = DropSpec {
                gravity: DROP_GRAVITY,
                bounces: d.bounces,
                skip_flight: d.skip_flight,
                until_s: d.until_s,
                ..DropSpec::default()
            };
            let r = if d.heights_mm.is_empty() {
                let spec = DropSpec { frames, ..spec };
                pool.install(|| run_drop(&mut sim, d.height_mm * 1e-3, &spec))
            } else {
                // One fresh body per height, side by side; ParaView frames would mix them.
                pool.install(|| {
                    d.heights_mm
                        .par_iter()
                        .map(|&h| run_drop(&mut make_sim(), h * 1e-3, &spec))
                        .collect::<Result<Vec<_>, _>>()
                })
                .map(DropResult::joined)
            }
            .map_err(|e| e.to_string())?;
            time_step = r.time_step_s;
            let curve = Curve {
                columns: vec!["time_s".into(), "height_m".into()],
                rows: r.curve.iter().map(|(t, h)| vec![*t, *h]).collect(),
                title: "Drop test: height of the lowest point".into(),
                axes: ("time".into(), "height of the lowest point".into()),
                series: vec![("height".into(), 0, 1)],
            };
            let m = Measured::Drop(DropMeasured {
                apex_heights_m: r.apex_heights_m,
                restitution: r.restitution,
                impact_speeds_m_per_s: r.impact_speeds_m_per_s,
                rebound_speeds_m_per_s: r.rebound_speeds_m_per_s,
                ringing_below_limit: r
                    .ringing_energy_share
                    .iter()
                    .all(|&s| s < crate::experiment::drop::RINGING_SHARE_LIMIT),
                ringing_energy_share: r.ringing_energy_share,
                drop_height_m: r.drop_height_m,
                skipped_flight_s: r.skipped_s,
            });
            (m, r.steps, curve)
        }
        Experiment::Oblique(o) => {
            // One fresh body per angle, the angles side by side on the worker's threads.
            let impacts = pool
                .install(|| {
                    o.angles_deg
                        .par_iter()
                        .map(|&angle: &f64| {
                            let spec = ObliqueSpec {
                                max_steps: o.max_steps,
                                ..ObliqueSpec::new(o.speed_m_per_s, angle)
                            };
                            run_oblique(&mut make_sim(), &spec)
                        })
                        .collect::<Result<Vec<_>, _>>()
                })
                .map_err(|e| e.to_string())?;
            let steps = impacts.iter().map(|r| r.steps).sum();
            time_step = impacts.first().map_or(time_step, |r| r.time_step_s);
            let curve = Curve {
                columns: [
                    "angle_deg",
                    "normal_restitution",
                    "tangential_restitution",
                    "rebound_angle_deg",
                    "spin_rad_per_s",
                ]
                .map(String::from)
                .to_vec(),
                rows: impacts
                    .iter()
                    .map(|r| {
                        vec![
                            r.angle_deg,
                            r.normal_restitution,
                            r.tangential_restitution,
                            r.rebound_angle_deg,
                            r.spin_rad_per_s,
                        ]
                    })
                    .collect(),
                title: "Oblique impact".into(),
                axes: ("impact angle from the normal".into(), "restitution".into()),
                series: vec![("tangential".into(), 0, 2), ("normal".into(), 0, 1)],
            };
            let column = |f: fn(&ObliqueResult) -> f64| impacts.iter().map(f).collect();
            let m = Measured::Oblique(ObliqueMeasured {
                speed_m_per_s: o.speed_m_per_s,
                angles_deg: column(|r| r.angle_deg),
                normal_restitution: column(|r| r.normal_restitution),
                tangential_restitution: column(|r| r.tangential_restitution),
                rebound_angle_deg: column(|r| r.rebound_angle_deg),
                spin_rad_per_s: column(|r| r.spin_rad_per_s),
                contact_time_s: column(|r| r.contact_time_s),
            });
            (m, steps, curve)
        }
        Experiment::Shear(t) => {
            let (area, _, _) = shape.gauge().expect("a block");
            let spec = ShearSpec {
                clamp_length: t.clamp_length_mm * 1e-3,
                area,
                modulus_window: (0.1, 1.0),
                loading: loading_of!(t, frames, None),
            };
            let r = pool
                .install(|| run_shear(&mut sim, &spec))
                .map_err(|e| e.to_string())?;
            let curve = Curve {
                columns: [
                    "time_s",
                    "clamp_displacement_m",
                    "clamp_strain",
                    "shear_strain",
                    "shear_stress_pa",
                    "broken_bonds",
                ]
                .map(String::from)
                .to_vec(),
                rows: r
                    .curve
                    .iter()
                    .map(|s| {
                        vec![
                            s.time_s,
                            s.clamp_displacement_m,
                            s.clamp_strain,
                            s.strain,
                            s.stress_pa,
                            s.broken_bonds as f64,
                        ]
                    })
                    .collect(),
                title: "Shear test".into(),
                axes: ("shear strain".into(), "shear stress".into()),
                series: vec![("layers".into(), 3, 4), ("clamp path".into(), 2, 4)],
            };
            let m = Measured::Shear(ShearMeasured {
                properties: r.properties,
                fractured: r.fractured,
            });
            (m, r.steps, curve)
        }
        Experiment::Tensile(t) => {
            let (area, gauge_default, parallel_half) = shape.gauge().expect("checked");
            let clamp = t.clamp_length_mm * 1e-3;
            let sensors = sensor_heights(parallel_half, free_half_length(body, clamp));
            let spec = TensileSpec {
                clamp_length: clamp,
                gauge_length: t.gauge_length_mm.map_or(gauge_default, |g| g * 1e-3),
                area,
                sensors: sensors.clone(),
                modulus_window: MODULUS_WINDOW,
                loading: loading_of!(
                    t,
                    frames,
                    t.fast_after_clamp_strain
                        .zip(t.fast_velocity_m_per_s)
                        .map(|(e, v)| (e, DVec3::from(v)))
                ),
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
            let m = Measured::Tensile(TensileMeasured {
                properties: r.properties,
                fractured: r.fractured,
                sensor_positions_m: sensors,
            });
            (m, r.steps, curve)
        }
    };
    Ok(Replica {
        measured,
        curve,
        steps,
        particles: n_particles,
        bonds: n_bonds,
        time_step,
    })
}

/// The summary entry of one property key over every replica's JSON: the mean and (sample)
/// standard deviation of numbers, element by element for arrays, by the rule of
/// [`measured::over_replicas`]; None for flags and nulls.
fn mean_and_spread(
    replicas: &[serde_json::Value],
    key: &str,
) -> Option<(serde_json::Value, serde_json::Value)> {
    let values: Vec<&serde_json::Value> = replicas.iter().filter_map(|r| r.get(key)).collect();
    if values.len() != replicas.len() {
        return None;
    }
    if let Some(xs) = values
        .iter()
        .map(|v| v.as_f64())
        .collect::<Option<Vec<f64>>>()
    {
        let (m, s) = measured::mean_and_std(&xs);
        return Some((json!(m), json!(s)));
    }
    let arrays: Vec<Vec<f64>> = values
        .iter()
        .filter_map(|v| {
            v.as_array()
                .map(|a| a.iter().filter_map(|x| x.as_f64()).collect())
        })
        .collect();
    if arrays.len() == values.len() && !arrays.is_empty() {
        let slices: Vec<&[f64]> = arrays.iter().map(Vec::as_slice).collect();
        let (m, s) = series_over_replicas(&slices);
        return Some((json!(m), json!(s)));
    }
    None
}

/// Half the free length between the clamp zones of a body whose axis is z (centred at
/// z = 0), less the largest radius, m: the reach of the part that neither clamp holds (see
/// `clamp_ends`), with room for a force plane to cut free spheres only.
fn free_half_length(body: &Module, clamp: f64) -> f64 {
    let (low, high) = body
        .positions
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
            (lo.min(p.z), hi.max(p.z))
        });
    let r_max = body.radii.iter().cloned().fold(0.0, f64::max);
    high.min(-low) - clamp - r_max
}

/// A clamp-driven test needs a free length between its clamp zones, and a tensile test's
/// extensometer marks must lie in it: otherwise a gauge layer is empty or held by a clamp.
fn check_clamps(
    cfg: &ExperimentFile,
    file: &Path,
    shape: &Shape,
    bodies: &[Module],
) -> Result<(), RunError> {
    let (clamp_mm, gauge_mm, key) = match &cfg.experiment {
        Experiment::Tensile(t) => (t.clamp_length_mm, t.gauge_length_mm, "tensile"),
        Experiment::Shear(t) => (t.clamp_length_mm, None, "shear"),
        Experiment::Drop(_) | Experiment::Oblique(_) => return Ok(()),
    };
    let free = bodies
        .iter()
        .map(|b| free_half_length(b, clamp_mm * 1e-3))
        .fold(f64::INFINITY, f64::min);
    let length_mm = 2e3 * shape.half_extents().z;
    if free <= 0.0 {
        return Err(bad(
            file,
            &format!("{key}.clamp_length_mm"),
            format!(
                "two clamp zones of {clamp_mm} mm leave no free length on a {length_mm:.3} mm specimen"
            ),
        ));
    }
    if let Experiment::Tensile(_) = cfg.experiment {
        let gauge = gauge_mm.map_or_else(|| shape.gauge().map_or(0.0, |g| g.1), |g| g * 1e-3);
        if 0.5 * gauge > free {
            let field = if gauge_mm.is_some() {
                "tensile.gauge_length_mm"
            } else {
                "tensile.clamp_length_mm"
            };
            return Err(bad(
                file,
                field,
                format!(
                    "the extensometer's marks ({:.3} mm apart) reach into the clamp zones: \
                     the free length is {:.3} mm",
                    gauge * 1e3,
                    2e3 * free
                ),
            ));
        }
    }
    Ok(())
}

/// The element-wise mean of one series over replicas' measurements.
fn mean_series<T>(replicas: Vec<&T>, series: impl Fn(&T) -> &[f64]) -> Vec<f64> {
    let all: Vec<&[f64]> = replicas.into_iter().map(series).collect();
    series_over_replicas(&all).0
}

/// An experiment ready to run: its validated file, the shape, and the cut bodies of every
/// replica. Packing and cutting happen once; the bodies do not depend on the bond and
/// contact parameters, so a calibration runs many trials on the same prepared experiment.
#[derive(Clone, Debug)]
pub struct Prepared {
    /// The experiment file as read (parameters may be changed before each evaluation).
    pub cfg: ExperimentFile,
    /// The file it came from (for messages).
    pub file: PathBuf,
    /// The cut shape.
    pub shape: Shape,
    /// One cut body per replica (shared: a trial copies the file, not the spheres).
    pub bodies: Arc<Vec<Module>>,
    /// Seconds spent packing and cutting.
    pub setup_seconds: f64,
}

/// Pack (or load) the module, rotate it and cut every replica.
pub fn prepare(
    cfg: ExperimentFile,
    file: &Path,
    pool: &rayon::ThreadPool,
) -> Result<Prepared, RunError> {
    let start = Instant::now();
    if cfg.specimen.particles == Some(1) {
        return single_sphere(cfg, file, start);
    }
    let (module, shape) = pool.install(|| module_and_shape(&cfg, file))?;
    let kind = cfg.kind();
    if kind == ExperimentKind::Oblique && shape.name() != "sphere" {
        return Err(bad(
            file,
            "specimen.shape",
            format!("an oblique impact needs a sphere, not {}", shape.name()),
        ));
    }
    if kind == ExperimentKind::Shear && shape.name() != "shear-block" {
        return Err(bad(
            file,
            "specimen.shape",
            format!("a shear test needs a shear-block, not {}", shape.name()),
        ));
    }
    if kind == ExperimentKind::Tensile && shape.gauge().is_none() {
        return Err(bad(
            file,
            "specimen.shape",
            format!(
                "a tensile test needs a bar (din50125-b, iso527-*, shear-block), not {}",
                shape.name()
            ),
        ));
    }
    // Cut every replica first: a shape that does not fit is bad input, found before any run.
    let replicas = cfg.specimen.replicas;
    let mut bodies = Vec::with_capacity(replicas);
    for (k, centre) in replica_centres(&module, &shape, replicas)
        .into_iter()
        .enumerate()
    {
        let body = cut(&module, &shape, centre).map_err(|e| {
            let which = if replicas > 1 {
                format!(" (replica {} of {replicas}; make the module longer)", k + 1)
            } else {
                String::new()
            };
            bad(file, "specimen.shape", format!("{e}{which}"))
        })?;
        bodies.push(body);
    }
    check_clamps(&cfg, file, &shape, &bodies)?;
    check_drop_heights(&cfg, file, &bodies)?;
    Ok(Prepared {
        cfg,
        file: file.to_path_buf(),
        shape,
        bodies: Arc::new(bodies),
        setup_seconds: start.elapsed().as_secs_f64(),
    })
}

/// `specimen.particles = 1`: the specimen is one sphere of the shape's radius (the classic
/// case of impact theory), nothing packed or cut.
/// The lowest drop height, in mean sphere radii of the body. Below it the body barely leaves
/// the floor: a drop from next to nothing (1e-300 mm passed before) sits in its contact and
/// never bounces, and ran towards the step cap for minutes. At this height the first flight
/// clears the gap at which a skipped flight lands (0.05 r̄) twice over.
pub const MIN_DROP_HEIGHT_RADII: f64 = 0.1;

/// Refuse drop heights below [`MIN_DROP_HEIGHT_RADII`] of the bodies' mean radius.
fn check_drop_heights(
    cfg: &ExperimentFile,
    file: &Path,
    bodies: &[Module],
) -> Result<(), RunError> {
    let Experiment::Drop(d) = &cfg.experiment else {
        return Ok(());
    };
    let Some(body) = bodies.first().filter(|b| !b.radii.is_empty()) else {
        return Ok(());
    };
    let mean_radius_mm = body.mean_radius() * 1e3;
    let lowest_mm = MIN_DROP_HEIGHT_RADII * mean_radius_mm;
    let (field, heights) = if d.heights_mm.is_empty() {
        ("drop.height_mm", std::slice::from_ref(&d.height_mm))
    } else {
        ("drop.heights_mm", &d.heights_mm[..])
    };
    if let Some(h) = heights.iter().find(|h| **h < lowest_mm) {
        return Err(bad(
            file,
            field,
            format!(
                "{h:e} mm is below the lowest drop height, {MIN_DROP_HEIGHT_RADII} mean sphere radii ({lowest_mm:.3e} mm): the body would not leave the floor"
            ),
        ));
    }
    Ok(())
}

fn single_sphere(cfg: ExperimentFile, file: &Path, start: Instant) -> Result<Prepared, RunError> {
    let dims: Vec<(String, f64)> = cfg
        .specimen
        .dims
        .iter()
        .map(|(k, v)| (k.clone(), *v))
        .collect();
    let shape =
        Shape::from_name(&cfg.specimen.shape, &dims).map_err(|e| bad(file, "specimen.shape", e))?;
    let Shape::Sphere { radius } = shape else {
        return Err(bad(
            file,
            "specimen.particles",
            format!(
                "one particle makes a sphere specimen only, not {}",
                shape.name()
            ),
        ));
    };
    let one = Module::new(
        vec![DVec3::ZERO],
        vec![radius],
        [DVec3::splat(-radius), DVec3::splat(radius)],
        serde_json::json!({ "single_sphere": { "radius_m": radius } }),
    );
    let bodies = vec![one; cfg.specimen.replicas];
    check_drop_heights(&cfg, file, &bodies)?;
    Ok(Prepared {
        cfg,
        file: file.to_path_buf(),
        shape,
        bodies: Arc::new(bodies),
        setup_seconds: start.elapsed().as_secs_f64(),
    })
}

/// The result of running every replica of a prepared experiment.
#[derive(Clone, Debug)]
pub struct Evaluation {
    /// Which test ran.
    pub kind: ExperimentKind,
    /// Finished replicas, in order.
    pub replicas: Vec<Replica>,
    /// Why the run stopped early (a replica diverged), if it did.
    pub failure: Option<String>,
    /// Log lines.
    pub log: String,
}

impl Evaluation {
    /// A scalar property over the replicas: (mean, standard deviation) when every replica
    /// measured it, else the first replica's value and no spread (as `summary.json` says).
    pub fn property(&self, property: Property) -> (Option<f64>, Option<f64>) {
        let values: Vec<Option<f64>> = self
            .replicas
            .iter()
            .map(|r| r.measured.get(property))
            .collect();
        over_replicas(&values)
    }

    /// The drop tests' measurements, one per replica.
    pub fn drops(&self) -> Vec<&DropMeasured> {
        self.each(|m| match m {
            Measured::Drop(d) => Some(d),
            _ => None,
        })
    }

    /// The element-wise mean over replicas of a series every drop replica measured.
    pub fn drop_series(&self, series: impl Fn(&DropMeasured) -> &[f64]) -> Vec<f64> {
        mean_series(self.drops(), series)
    }

    /// The oblique-impact measurement of every replica.
    pub fn obliques(&self) -> Vec<&ObliqueMeasured> {
        self.each(|m| match m {
            Measured::Oblique(o) => Some(o),
            _ => None,
        })
    }

    /// The element-wise mean over replicas of a series every oblique-impact replica
    /// measured.
    pub fn oblique_series(&self, series: impl Fn(&ObliqueMeasured) -> &[f64]) -> Vec<f64> {
        mean_series(self.obliques(), series)
    }

    /// What `pick` takes from every replica's measurement.
    fn each<'a, T>(&'a self, pick: impl Fn(&'a Measured) -> Option<&'a T>) -> Vec<&'a T> {
        self.replicas
            .iter()
            .filter_map(|r| pick(&r.measured))
            .collect()
    }

    /// Spheres, bonds and time step of the first replica, and the steps of all.
    pub fn sizes(&self) -> Sizes {
        let first = self.replicas.first();
        Sizes {
            particles: first.map(|r| r.particles),
            bonds: first.map(|r| r.bonds),
            steps: self.replicas.iter().map(|r| r.steps).sum(),
            time_step_s: first.map(|r| r.time_step),
        }
    }

    /// The summary (`summary.json`): experiment, sizes, each replica's properties, and for
    /// every property the mean over replicas and `<key>_std`, the sample standard deviation.
    pub fn summary(&self) -> serde_json::Value {
        let replicas: Vec<serde_json::Value> = self
            .replicas
            .iter()
            .map(|r| serde_json::to_value(&r.measured).expect("serialises"))
            .collect();
        let sizes = self.sizes();
        let mut summary = json!({
            "experiment": self.kind,
            "particles": sizes.particles,
            "bonds": sizes.bonds,
            "steps": sizes.steps,
            "time_step_s": sizes.time_step_s,
            "replicas": replicas,
        });
        if let Some(serde_json::Value::Object(map)) = replicas.first() {
            for key in map.keys() {
                match mean_and_spread(&replicas, key) {
                    Some((mean, spread)) => {
                        summary[key] = mean;
                        summary[format!("{key}_std")] = spread;
                    }
                    // Flags and nulls: the first replica's value.
                    None => summary[key] = map[key].clone(),
                }
            }
        }
        if let Some(e) = &self.failure {
            summary["error"] = json!(e);
        }
        summary
    }
}

/// How big a run was.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Sizes {
    /// Spheres of the first replica's specimen.
    pub particles: Option<usize>,
    /// Bonds of the first replica's specimen.
    pub bonds: Option<usize>,
    /// Steps integrated over all replicas.
    pub steps: u64,
    /// Time step of the first replica, s.
    pub time_step_s: Option<f64>,
}

/// Run every replica of `prep` on `pool`. `frames_root` is where ParaView frames go, when
/// the file asks for them.
pub fn evaluate(
    prep: &Prepared,
    pool: &Arc<rayon::ThreadPool>,
    frames_root: Option<&Path>,
) -> Evaluation {
    let cfg = &prep.cfg;
    let mut log = String::new();
    let mut done: Vec<Replica> = Vec::new();
    let mut failure = None;
    for (k, body) in prep.bodies.iter().enumerate() {
        let frames = frames_root.map(|d| d.join(format!("vtk{}", suffix(k))));
        match run_replica(cfg, body, &prep.shape, pool, frames) {
            Ok(r) => {
                log.push_str(&format!(
                    "replica {}: {} spheres, {} bonds, {} steps\n",
                    k + 1,
                    r.particles,
                    r.bonds,
                    r.steps
                ));
                done.push(r);
            }
            Err(e) => {
                log.push_str(&format!("replica {}: failed: {e}\n", k + 1));
                failure = Some(e);
                break;
            }
        }
    }
    Evaluation {
        kind: cfg.kind(),
        replicas: done,
        failure,
        log,
    }
}

/// File-name suffix of replica `k`: none for the first, `-2`, `-3`, … after.
fn suffix(k: usize) -> String {
    if k == 0 {
        String::new()
    } else {
        format!("-{}", k + 1)
    }
}

/// Run the experiment in `file`, writing a run folder under `out`; returns its path.
pub fn run_file(file: &Path, out: &Path, threads: Option<usize>) -> Result<PathBuf, RunError> {
    let cfg = ExperimentFile::load(file)?;
    let pool = Arc::new(
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads.unwrap_or(0))
            .build()
            .map_err(|e| RunError::Failed(e.to_string()))?,
    );
    let start = Instant::now();
    let prep = prepare(cfg, file, &pool)?;
    let dir = next_run_dir(out, prep.cfg.kind().name())
        .map_err(|e| RunError::Failed(format!("{}: {e}", out.display())))?;
    let io = |e: std::io::Error| RunError::Failed(format!("{}: {e}", dir.display()));
    std::fs::copy(file, dir.join("experiment.toml")).map_err(io)?;
    let test_start = Instant::now();
    let eval = evaluate(&prep, &pool, Some(&dir));
    for (k, r) in eval.replicas.iter().enumerate() {
        let s = suffix(k);
        r.curve
            .write(
                &dir.join(format!("curve{s}.csv")),
                &dir.join(format!("plot{s}.svg")),
            )
            .map_err(io)?;
    }
    let mut summary = eval.summary();
    summary["wall_seconds"] = json!(start.elapsed().as_secs_f64());
    summary["setup_seconds"] = json!(prep.setup_seconds);
    summary["test_seconds"] = json!(test_start.elapsed().as_secs_f64());
    let log = format!(
        "demcal {} run of {}\n{}{:.2} s in all, {:.2} s of it packing and cutting\n",
        env!("CARGO_PKG_VERSION"),
        file.display(),
        eval.log,
        start.elapsed().as_secs_f64(),
        prep.setup_seconds
    );
    std::fs::write(
        dir.join("summary.json"),
        serde_json::to_string_pretty(&summary).expect("serialises"),
    )
    .map_err(io)?;
    std::fs::write(dir.join("log.txt"), log).map_err(io)?;
    match eval.failure {
        None => Ok(dir),
        Some(e) => Err(RunError::Failed(format!("{}: {e}", dir.display()))),
    }
}
