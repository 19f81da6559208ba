//! `demcal bench`: speed of whole engine steps on a bonded random bar under a small
//! tensile load (bonds, contacts, neighbour search and integration all included).

use crate::dem::{
    BondParams, BondPlasticity, Bonds, ContactParams, Particles, SimParams, Simulation, YieldRule,
    YieldStress,
};
use crate::export::lammps::{bench_files, BondConstants, BondStyle};
use crate::specimen::module::Module;
use crate::specimen::packing::{pack, PackSpec};
use glam::DVec3;
use serde::Serialize;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

/// Folder under `--lammps` of the LAMMPS input with one bond type a bond (the engine's
/// per-bond constants).
pub const LAMMPS_PER_BOND: &str = "per-bond-types";
/// Folder under `--lammps` of the LAMMPS input with one bond type for all bonds.
pub const LAMMPS_ONE_TYPE: &str = "one-bond-type";

/// What to benchmark.
#[derive(Clone, Debug)]
pub struct BenchSpec {
    /// Spheres in the bar.
    pub particles: usize,
    /// Steps to time, per run.
    pub steps: u64,
    /// Timed runs of `steps` steps, one after another on the same bar (at least 1). On a
    /// shared machine one run is a single sample of a noisy speed; the median of several is
    /// the figure to compare.
    pub repeat: usize,
    /// Worker threads (None: all cores).
    pub threads: Option<usize>,
    /// Packing seed.
    pub seed: u64,
    /// Reuse this packed module instead of packing a new bar.
    pub module: Option<Module>,
    /// Bond law to time.
    pub law: BenchLaw,
    /// Also write the workload as LAMMPS input into this folder, in two sub-folders
    /// ([`LAMMPS_PER_BOND`], [`LAMMPS_ONE_TYPE`]); `Elastic` and `Central` only: the laws
    /// LAMMPS's BPM bonds have.
    pub lammps: Option<PathBuf>,
}

/// The bond laws `demcal bench` can time (all on the same bar and load).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum BenchLaw {
    /// Elastic bonds (the default study's law).
    #[default]
    Elastic,
    /// Elastic bonds without shear springs (κ = 0): central springs and dashpots, the law of
    /// LAMMPS's `bpm/spring`.
    Central,
    /// Elastic–plastic bonds whose yield strain (1e-3) the load never reaches: the cost of
    /// the plastic state alone.
    Plastic,
    /// Elastic–plastic bonds with a yield strain (1e-7) below the load's, so that loaded bonds
    /// yield in most steps: the return mapping's cost at its worst.
    Yielding,
    /// As `Yielding`, and softening from an accumulated plastic strain of 2e-5, so that most
    /// yielded bonds carry a reduced share of their force: the softening's cost on top.
    Softening,
    /// Elastic bonds with the volumetric term (K_v = E_b).
    Volumetric,
    /// The particle yield rule with the volumetric term (K_v = E_b) and a yield strain (1e-3)
    /// the load never reaches: its yield tests alone, against `volumetric`.
    Particle,
    /// As `Particle` with a yield strain (1e-7) below the load's, so that every loaded
    /// particle yields in most steps: its returns at their worst.
    ParticleYielding,
    /// As `ParticleYielding` on the true stress (`bond.yield_stress = "true"`): every yielded
    /// particle fits its deformation gradient before its yield test.
    ParticleTrueYielding,
}

/// Measured speed.
#[derive(Clone, Debug, Serialize)]
pub struct BenchReport {
    /// Spheres.
    pub particles: usize,
    /// Intact bonds at the start.
    pub bonds: usize,
    /// Contact candidates at the end.
    pub contacts: usize,
    /// Worker threads.
    pub threads: usize,
    /// Steps timed, per run.
    pub steps: u64,
    /// Timed runs.
    pub repeat: usize,
    /// Wall time of all timed steps, s.
    pub seconds: f64,
    /// Particles × steps / s over all runs.
    pub particle_steps_per_s: f64,
    /// Bonds × steps / s over all runs.
    pub bond_updates_per_s: f64,
    /// Bonds × steps / s of each run, in run order.
    pub bond_updates_per_s_runs: Vec<f64>,
    /// Median of `bond_updates_per_s_runs`.
    pub bond_updates_per_s_median: f64,
    /// Seconds of the bond pass in each run, in run order.
    pub bond_pass_seconds_runs: Vec<f64>,
    /// Seconds of each run's walk over every particle's bonds before the bond pass (the
    /// particle yield rule's or the volumetric term's; part of `bond_pass_seconds_runs`).
    pub particle_bond_walk_seconds_runs: Vec<f64>,
    /// Bonds × steps / s of the bond pass alone, median of the runs.
    pub bond_pass_updates_per_s_median: f64,
    /// Time step, s.
    pub time_step_s: f64,
    /// Contact-list rebuilds during the timed steps.
    pub rebuilds: u64,
    /// Time to pack and bond the bar, s (not part of `seconds`).
    pub setup_seconds: f64,
    /// Peak resident memory of the process, bytes (packing included).
    pub peak_rss_bytes: Option<u64>,
    /// Engine arrays per particle, bytes (particles, bonds, contacts, incidence).
    pub engine_bytes_per_particle: f64,
    /// Where the time went, s per pass.
    pub pass_seconds: crate::dem::PassTimes,
    /// Bond law timed.
    pub law: BenchLaw,
    /// Bonds that had yielded by the end.
    pub yielded_bonds: usize,
    /// Bonds that had begun to soften by the end.
    pub softened_bonds: usize,
    /// Particles that had yielded by the end (the particle yield rule).
    pub yielded_particles: usize,
}

/// Pack, bond and load a bar, then time `steps` steps.
pub fn run(spec: &BenchSpec) -> Result<BenchReport, String> {
    let lammps_style = match (spec.law, &spec.lammps) {
        (_, None) => None,
        (BenchLaw::Elastic, Some(_)) => Some(BondStyle::Rotational),
        (BenchLaw::Central, Some(_)) => Some(BondStyle::Spring),
        (law, Some(_)) => {
            return Err(format!(
                "--lammps: the {law:?} bond law has no counterpart among LAMMPS's BPM bonds \
                 (elastic or central only)"
            ))
        }
    };
    let threads = spec
        .threads
        .unwrap_or_else(rayon::current_num_threads)
        .max(1);
    let pool = Arc::new(
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .map_err(|e| e.to_string())?,
    );
    let setup = Instant::now();
    let (positions, radii) = match &spec.module {
        Some(m) => (m.positions.clone(), m.radii.clone()),
        None => {
            let p = pool
                .install(|| {
                    pack(&PackSpec {
                        particles: spec.particles,
                        mean_radius: 5e-4,
                        seed: spec.seed,
                        aspect: [1.0, 1.0, 3.0],
                        ..PackSpec::default()
                    })
                })
                .map_err(|e| e.to_string())?;
            (p.positions, p.radii)
        }
    };
    let particles = Particles::from_spheres(&positions, &radii, 7850.0);
    let max_strain = 0.02;
    let plastic = |yield_strain: f64, softening_start: f64| {
        Some(BondPlasticity {
            yield_strain,
            tangent_ratio: 0.1,
            saturation_strain: 1e-3,
            saturation_scale: 0.01,
            softening_from: softening_start / max_strain,
            plateau_strain: 0.0,
        })
    };
    let bond = BondParams {
        max_strain,
        plasticity: match spec.law {
            BenchLaw::Plastic => plastic(1e-3, max_strain),
            BenchLaw::Yielding => plastic(1e-7, max_strain),
            BenchLaw::Softening => plastic(1e-7, 2e-5),
            BenchLaw::Particle => plastic(1e-3, max_strain),
            BenchLaw::ParticleYielding | BenchLaw::ParticleTrueYielding => {
                plastic(1e-7, max_strain)
            }
            BenchLaw::Elastic | BenchLaw::Central | BenchLaw::Volumetric => None,
        },
        yield_rule: match spec.law {
            BenchLaw::Particle | BenchLaw::ParticleYielding | BenchLaw::ParticleTrueYielding => {
                YieldRule::Particle
            }
            _ => YieldRule::Bond,
        },
        yield_stress: if spec.law == BenchLaw::ParticleTrueYielding {
            YieldStress::True
        } else {
            YieldStress::Nominal
        },
        volumetric_modulus: if matches!(
            spec.law,
            BenchLaw::Volumetric
                | BenchLaw::Particle
                | BenchLaw::ParticleYielding
                | BenchLaw::ParticleTrueYielding
        ) {
            210e9
        } else {
            0.0
        },
        shear_ratio: if spec.law == BenchLaw::Central {
            0.0
        } else {
            BondParams::default().shear_ratio
        },
        ..BondParams::default()
    };
    let bonds = pool.install(|| Bonds::within_search_radius(&particles, &bond, 1.2));
    let n_bonds = bonds.len();
    let params = SimParams {
        bond,
        contact: Some(ContactParams::default()),
        ..SimParams::default()
    };
    let (lo, hi) = crate::util::bounding_box(&positions);
    let length = hi.z - lo.z;
    let mut sim = Simulation::new(particles, bonds, vec![], params).with_pool(pool);
    // Per-bond force slots are only needed by sensors, which this workload has none of.
    sim.set_record_forces(false);
    let clamp = 0.05 * length;
    for i in 0..sim.particles.len() {
        let z = sim.particles.position[i].z;
        if z < lo.z + clamp {
            sim.set_group(i, 1);
        } else if z > hi.z - clamp {
            sim.set_group(i, 2);
        }
    }
    sim.recompute_time_step();
    let repeat = spec.repeat.max(1);
    let total_steps = spec.steps.max(1) * repeat as u64;
    // Pull to a strain of 1e-4 over the timed steps: small, elastic, but everything moves.
    let speed = 1e-4 * length / (total_steps as f64 * sim.dt());
    sim.set_group_velocity(2, DVec3::new(0.0, 0.0, speed));
    if let (Some(dir), Some(style)) = (&spec.lammps, lammps_style) {
        let constants = BondConstants {
            micro_modulus_pa: sim.params().bond.micro_modulus,
            shear_ratio: sim.params().bond.shear_ratio,
            break_strain: max_strain,
        };
        let io = |e: std::io::Error| format!("{}: {e}", dir.display());
        for (sub, one_type) in [(LAMMPS_PER_BOND, false), (LAMMPS_ONE_TYPE, true)] {
            let dir = dir.join(sub);
            std::fs::create_dir_all(&dir).map_err(io)?;
            for (name, text) in
                bench_files(&sim, style, &constants, speed, spec.steps, repeat, one_type)
            {
                std::fs::write(dir.join(name), text).map_err(io)?;
            }
        }
    }
    let setup_seconds = setup.elapsed().as_secs_f64();
    let rebuilds_before = sim.rebuild_count();
    let times_before = sim.pass_times();
    let mut run_seconds = Vec::with_capacity(repeat);
    let mut bond_pass_seconds_runs = Vec::with_capacity(repeat);
    let mut particle_bond_walk_seconds_runs = Vec::with_capacity(repeat);
    for _ in 0..repeat {
        let before = sim.pass_times();
        let start = Instant::now();
        sim.run(spec.steps).map_err(|e| e.to_string())?;
        run_seconds.push(start.elapsed().as_secs_f64());
        let after = sim.pass_times();
        bond_pass_seconds_runs.push(after.bonds - before.bonds);
        particle_bond_walk_seconds_runs.push(after.particle_bond_walk - before.particle_bond_walk);
    }
    let seconds: f64 = run_seconds.iter().sum();
    let bond_updates_per_s_runs: Vec<f64> = run_seconds
        .iter()
        .map(|s| n_bonds as f64 * spec.steps as f64 / s)
        .collect();
    let n = sim.particles.len();
    let bytes = n * Particles::BYTES_PER_PARTICLE
        + sim.bonds.len() * Bonds::BYTES_PER_BOND
        + sim.bonds.force_slot_bytes()
        + sim.bonds.plastic.stretch.len() * crate::dem::PlasticState::BYTES_PER_BOND
        + sim.contacts.len() * (8 + 8 + 24 + 1 + 24 + 24 + 8)
        + 2 * 4 * n
        + 24 * n;
    Ok(BenchReport {
        particles: n,
        bonds: n_bonds,
        contacts: sim.contacts.len(),
        threads,
        steps: spec.steps,
        repeat,
        seconds,
        particle_steps_per_s: n as f64 * total_steps as f64 / seconds,
        bond_updates_per_s: n_bonds as f64 * total_steps as f64 / seconds,
        bond_updates_per_s_median: median(&bond_updates_per_s_runs),
        bond_pass_updates_per_s_median: median(
            &bond_pass_seconds_runs
                .iter()
                .map(|s| n_bonds as f64 * spec.steps as f64 / s)
                .collect::<Vec<_>>(),
        ),
        bond_pass_seconds_runs,
        particle_bond_walk_seconds_runs,
        bond_updates_per_s_runs,
        time_step_s: sim.dt(),
        rebuilds: sim.rebuild_count() - rebuilds_before,
        setup_seconds,
        peak_rss_bytes: crate::util::peak_rss_bytes(),
        engine_bytes_per_particle: bytes as f64 / n as f64,
        pass_seconds: {
            let (a, b) = (sim.pass_times(), times_before);
            crate::dem::PassTimes {
                neighbour_search: a.neighbour_search - b.neighbour_search,
                bonds: a.bonds - b.bonds,
                particle_bond_walk: a.particle_bond_walk - b.particle_bond_walk,
                contacts: a.contacts - b.contacts,
                walls: a.walls - b.walls,
                particles: a.particles - b.particles,
            }
        },
        law: spec.law,
        yielded_bonds: sim.bonds.plastic.yielded_count(),
        yielded_particles: sim.bonds.particle_yield.yielded_count(),
        softened_bonds: sim.params().bond.plasticity.map_or(0, |law| {
            let (start, _) = law.softening(sim.params().bond.max_strain);
            let alpha = &sim.bonds.plastic.accumulated;
            alpha.iter().filter(|&&a| a > start).count()
        }),
    })
}

/// Median of a non-empty list (mean of the middle two for an even count).
fn median(values: &[f64]) -> f64 {
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let m = v.len() / 2;
    if v.len() % 2 == 1 {
        v[m]
    } else {
        0.5 * (v[m - 1] + v[m])
    }
}
