//! The run layer: an experiment file → specimen → simulation → test → typed results, and
//! `demcal run`'s run folder.

pub mod file;

pub use crate::experiment::drop::{DROP_GRAVITY, MIN_DROP_HEIGHT_RADII};
pub use crate::experiment::{Curve, Experiment, ExperimentKind, Measured, Property};
pub use crate::util::check;
pub use check::ConfigError;
pub use file::ExperimentFile;

use crate::dem::{BondParams, Bonds, ContactLaw, ContactParams, Particles, SimParams, Simulation};
use crate::experiment::property::{mean_and_std, over_replicas, series_over_replicas};
use crate::experiment::Bench;
use crate::output::next_run_dir;
use crate::specimen::module::Module;
use crate::specimen::packing::PackSpec;
use crate::specimen::recipe;
use crate::specimen::shapes::{cut, Shape};
use file::{ContactLawName, YieldRuleName};
use glam::DVec3;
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
    let shape = cfg
        .shape()
        .map_err(|e| RunError::Config(e.in_file(file, "")))?;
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

/// The engine's bond and contact laws from the file's tables.
fn interaction_laws(cfg: &ExperimentFile) -> (BondParams, ContactParams) {
    let b = &cfg.bond;
    let bond = BondParams {
        micro_modulus: b.micro_modulus_pa,
        compression_ratio: b.compression_ratio,
        shear_ratio: b.shear_ratio,
        damping_ratio: b.damping_ratio,
        max_strain: b.max_strain,
        strength: b.strength(),
        plasticity: b.plasticity(),
        // Checked when the file was read.
        yield_rule: match b.yield_rule_name() {
            Ok(YieldRuleName::Particle) => crate::dem::YieldRule::Particle,
            _ => crate::dem::YieldRule::Bond,
        },
        failure_plastic_strain: b.failure_plastic_strain.unwrap_or(f64::INFINITY),
        yield_stress: b.yield_stress().unwrap_or_default(),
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

/// What the engine is built from for one cut body, as a run of `cfg` builds it: the
/// spheres, the bonds at the search radius, the test's walls and the engine's settings
/// (laws, damping, mass scale, escape box).
fn engine_parts(
    cfg: &ExperimentFile,
    body: &Module,
    pool: &rayon::ThreadPool,
) -> (Particles, Bonds, Vec<crate::dem::Wall>, SimParams) {
    let test = cfg.experiment.test();
    let particles =
        Particles::from_spheres(&body.positions, &body.radii, cfg.material.density_kg_per_m3);
    let (bond, contact) = interaction_laws(cfg);
    let bonds =
        pool.install(|| Bonds::within_search_radius(&particles, &bond, cfg.bond.search_radius));
    let surroundings = test.surroundings(body);
    let params = SimParams {
        bond,
        contact: Some(contact),
        gravity: DVec3::new(0.0, 0.0, -surroundings.gravity),
        local_damping: cfg.engine.local_damping,
        mass_scale: cfg.engine.mass_scale,
        safety_factor: cfg.engine.safety_factor,
        domain: test.escape_box(body),
        lose_escaped_debris: test.debris_may_leave(),
        ..SimParams::default()
    };
    (particles, bonds, surroundings.walls, params)
}

/// The simulation a run of `cfg` starts its test on for `body`, before the test sets its
/// clamps or platens (an exporter reads the engine's own numbers from it).
pub fn simulation(cfg: &ExperimentFile, body: &Module, pool: &rayon::ThreadPool) -> Simulation {
    let (particles, bonds, walls, params) = engine_parts(cfg, body, pool);
    Simulation::new(particles, bonds, walls, params)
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
    let test = cfg.experiment.test();
    let (particles, bonds, walls, params) = engine_parts(cfg, body, pool);
    let (n_particles, n_bonds) = (particles.len(), bonds.len());
    let fresh = || {
        Simulation::new(
            particles.clone(),
            bonds.clone(),
            walls.clone(),
            params.clone(),
        )
        .with_pool(pool.clone())
    };
    let sim = fresh();
    let time_step = sim.dt();
    let frames =
        frames_dir
            .filter(|_| cfg.output.vtk_every > 0)
            .map(|dir| crate::experiment::vtk::Frames {
                dir,
                every: cfg.output.vtk_every,
            });
    // Tests step one at a time; running them inside the pool keeps each step from waking
    // the pool's threads anew.
    let outcome = test.run(Bench {
        sim,
        fresh: &fresh,
        pool,
        body,
        shape,
        frames,
    })?;
    Ok(Replica {
        measured: outcome.measured,
        curve: outcome.curve,
        steps: outcome.steps,
        particles: n_particles,
        bonds: n_bonds,
        // The impact tests may refine the step of a lone sphere (its floor contact).
        time_step: outcome.time_step.unwrap_or(time_step),
    })
}

/// The summary entry of one property key over every replica's JSON: the mean and (sample)
/// standard deviation of numbers, element by element for arrays, by the rule of
/// [`over_replicas`]; None for flags and nulls.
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
        let (m, s) = mean_and_std(&xs);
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
    ready(cfg, file, shape, bodies, start)
}

/// The prepared experiment, once its test has checked the cut bodies.
fn ready(
    cfg: ExperimentFile,
    file: &Path,
    shape: Shape,
    bodies: Vec<Module>,
    start: Instant,
) -> Result<Prepared, RunError> {
    cfg.experiment
        .test()
        .check_bodies(&shape, &bodies)
        .map_err(|e| RunError::Config(e.in_file(file, "")))?;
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
fn single_sphere(cfg: ExperimentFile, file: &Path, start: Instant) -> Result<Prepared, RunError> {
    let shape = cfg
        .shape()
        .map_err(|e| RunError::Config(e.in_file(file, "")))?;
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
    ready(cfg, file, shape, bodies, start)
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
