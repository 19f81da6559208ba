//! `demcal run`: an experiment file → specimen → simulation → test → run folder.

use crate::config::{ConfigError, ExperimentFile};
use crate::dem::{
    BondParams, Bonds, ContactLaw, ContactParams, Particles, SimParams, Simulation, Wall,
};
use crate::experiment::drop::{run_drop, DropSpec};
use crate::experiment::output::{next_run_dir, write_csv, write_svg_plot};
use crate::experiment::tensile::{run_tensile, TensileSpec};
use crate::specimen::module::Module;
use crate::specimen::packing::{pack, PackSpec};
use crate::specimen::shapes::{cut, Shape};
use glam::DVec3;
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
    RunError::Config(ConfigError {
        file: file.to_path_buf(),
        field: field.into(),
        message: message.into(),
    })
}

/// Build the specimen described by the file.
fn specimen(cfg: &ExperimentFile, file: &Path) -> Result<(Module, Shape), RunError> {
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
            let p = pack(&spec).map_err(|e| bad(file, "specimen", e.to_string()))?;
            Module::new(
                p.positions,
                p.radii,
                [DVec3::ZERO, p.box_size],
                json!({ "pack": spec }),
            )
        }
    };
    for r in &s.rotate {
        let (axis, deg) = r.split_once(':').ok_or_else(|| {
            bad(
                file,
                "specimen.rotate",
                format!("expected axis:degrees, got '{r}'"),
            )
        })?;
        let deg: f64 = deg
            .parse()
            .map_err(|_| bad(file, "specimen.rotate", format!("'{deg}' is not a number")))?;
        module
            .rotate(axis.chars().next().unwrap_or('?'), deg)
            .map_err(|e| bad(file, "specimen.rotate", e))?;
    }
    let dims: Vec<(String, f64)> = s.dims.iter().map(|(k, v)| (k.clone(), *v)).collect();
    let shape = Shape::from_name(&s.shape, &dims).map_err(|e| bad(file, "specimen.shape", e))?;
    let centre = module.centre();
    let body = cut(&module, &shape, centre).map_err(|e| bad(file, "specimen.shape", e))?;
    Ok((body, shape))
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
    let (body, shape) = pool.install(|| specimen(&cfg, file))?;
    if cfg.experiment == "tensile" && shape.gauge().is_none() {
        return Err(bad(
            file,
            "specimen.shape",
            format!(
                "a tensile test needs a bar (din50125-b, iso527-*, shear-block), not {}",
                shape.name()
            ),
        ));
    }
    let particles =
        Particles::from_spheres(&body.positions, &body.radii, cfg.material.density_kg_per_m3);
    let b = &cfg.bond;
    let bond = BondParams {
        micro_modulus: b.micro_modulus_pa,
        compression_ratio: b.compression_ratio,
        shear_ratio: b.shear_ratio,
        damping_ratio: b.damping_ratio,
        max_strain: b.max_strain,
        shear_strength: None,
    };
    let contact = ContactParams {
        law: ContactLaw::Linear {
            modulus: cfg.contact.modulus_pa.unwrap_or(b.micro_modulus_pa),
            tangential_ratio: 2.0 / 7.0,
        },
        damping_ratio: cfg.contact.damping_ratio,
        static_friction: cfg.contact.friction,
        dynamic_friction: cfg.contact.friction,
        allow_attraction: false,
    };
    let bonds = pool.install(|| Bonds::within_search_radius(&particles, &bond, b.search_radius));
    let drop = cfg.experiment == "drop";
    let params = SimParams {
        bond,
        contact: Some(contact),
        gravity: if drop {
            DVec3::new(0.0, 0.0, -9.81)
        } else {
            DVec3::ZERO
        },
        local_damping: cfg.engine.local_damping,
        mass_scale: cfg.engine.mass_scale,
        safety_factor: cfg.engine.safety_factor,
        ..SimParams::default()
    };
    let walls = if drop {
        vec![Wall::fixed(DVec3::ZERO, DVec3::Z)]
    } else {
        vec![]
    };
    let n_particles = particles.len();
    let n_bonds = bonds.len();
    let mut sim = Simulation::new(particles, bonds, walls, params).with_pool(pool.clone());
    let dir = next_run_dir(out, &cfg.experiment)
        .map_err(|e| RunError::Failed(format!("{}: {e}", out.display())))?;
    let io = |e: std::io::Error| RunError::Failed(format!("{}: {e}", dir.display()));
    std::fs::copy(file, dir.join("experiment.toml")).map_err(io)?;
    let mut log = format!(
        "demcal {} run of {}\n{} spheres, {} bonds\n",
        env!("CARGO_PKG_VERSION"),
        file.display(),
        n_particles,
        n_bonds
    );
    let mut summary = json!({
        "experiment": cfg.experiment,
        "particles": n_particles,
        "bonds": n_bonds,
    });
    let setup_seconds = start.elapsed().as_secs_f64();
    let test_start = Instant::now();
    let outcome = if drop {
        let d = cfg.drop.as_ref().expect("validated");
        let spec = DropSpec {
            bounces: d.bounces,
            skip_flight: d.skip_flight,
            ..DropSpec::default()
        };
        // Experiments step one at a time; running them inside the pool keeps each step from
        // waking the pool's threads anew.
        pool.install(|| run_drop(&mut sim, d.height_mm * 1e-3, &spec))
            .map(|r| {
                let rows: Vec<Vec<f64>> = r.curve.iter().map(|(t, h)| vec![*t, *h]).collect();
                let _ = write_csv(&dir.join("curve.csv"), &["time_s", "height_m"], &rows);
                let _ = write_svg_plot(
                    &dir.join("plot.svg"),
                    "Drop test: height of the lowest point",
                    "time, s",
                    "height, m",
                    &[("height", r.curve.clone())],
                );
                summary["apex_heights_m"] = json!(r.apex_heights_m);
                summary["restitution"] = json!(r.restitution);
                summary["impact_speeds_m_per_s"] = json!(r.impact_speeds_m_per_s);
                summary["drop_height_m"] = json!(r.drop_height_m);
                summary["skipped_flight_s"] = json!(r.skipped_s);
                summary["replicas"] =
                    json!([{ "apex_heights_m": r.apex_heights_m, "restitution": r.restitution }]);
                r.steps
            })
    } else {
        let t = cfg.tensile.as_ref().expect("validated");
        let (area, gauge_default, parallel_half) = shape.gauge().expect("checked");
        let half_z = shape.half_extents().z;
        let clamp = t.clamp_length_mm * 1e-3;
        let mut sensors = vec![0.0, 0.9 * parallel_half, -0.9 * parallel_half];
        let head = 0.5 * (parallel_half + (half_z - clamp));
        if head > parallel_half {
            sensors.push(head);
        }
        let spec = TensileSpec {
            clamp_length: clamp,
            velocity: DVec3::from(t.velocity_m_per_s),
            ramp_time: t.ramp_s,
            gauge_length: t.gauge_length_mm.map_or(gauge_default, |g| g * 1e-3),
            area,
            sensors: sensors.clone(),
            stop_fraction: t.stop_fraction,
            max_strain: t.max_strain,
            sample_every: t.sample_every,
            modulus_window: (0.1, 0.5),
            max_steps: t.max_steps,
        };
        pool.install(|| run_tensile(&mut sim, &spec)).map(|r| {
            let mut header = vec![
                "time_s",
                "clamp_displacement_m",
                "clamp_strain",
                "strain",
                "lateral_strain",
                "stress_pa",
                "broken_bonds",
            ];
            let names: Vec<String> = sensors
                .iter()
                .map(|z| format!("force_n_at_z_{z:.4}"))
                .collect();
            header.extend(names.iter().map(String::as_str));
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
            let _ = write_csv(&dir.join("curve.csv"), &header, &rows);
            let stress: Vec<(f64, f64)> = r.curve.iter().map(|s| (s.strain, s.stress_pa)).collect();
            let clamp_curve: Vec<(f64, f64)> = r
                .curve
                .iter()
                .map(|s| (s.clamp_strain, s.stress_pa))
                .collect();
            let _ = write_svg_plot(
                &dir.join("plot.svg"),
                "Tensile test",
                "strain",
                "stress, Pa",
                &[("extensometer", stress), ("clamp path", clamp_curve)],
            );
            let p = serde_json::to_value(&r.properties).expect("serialises");
            if let serde_json::Value::Object(map) = &p {
                for (k, v) in map {
                    summary[k] = v.clone();
                }
            }
            summary["replicas"] = json!([p]);
            summary["fractured"] = json!(r.fractured);
            summary["sensor_positions_m"] = json!(sensors);
            r.steps
        })
    };
    summary["time_step_s"] = json!(sim.dt());
    summary["wall_seconds"] = json!(start.elapsed().as_secs_f64());
    summary["setup_seconds"] = json!(setup_seconds);
    summary["test_seconds"] = json!(test_start.elapsed().as_secs_f64());
    let result = match outcome {
        Ok(steps) => {
            summary["steps"] = json!(steps);
            log.push_str(&format!(
                "finished: {steps} steps in {:.2} s\n",
                start.elapsed().as_secs_f64()
            ));
            Ok(dir.clone())
        }
        Err(e) => {
            summary["error"] = json!(e.to_string());
            summary["steps"] = json!(sim.step_count());
            log.push_str(&format!("failed: {e}\n"));
            Err(RunError::Failed(format!("{}: {e}", dir.display())))
        }
    };
    std::fs::write(
        dir.join("summary.json"),
        serde_json::to_string_pretty(&summary).expect("serialises"),
    )
    .map_err(io)?;
    std::fs::write(dir.join("log.txt"), log).map_err(io)?;
    result
}
