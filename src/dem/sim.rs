//! The simulation: state, one explicit step, divergence detection.
//!
//! A step is four passes, each parallel and free of shared writes:
//! bonds (force per bond slot) → contacts (force per contact slot) → walls (per particle) →
//! particles (gather in fixed incidence order, then leapfrog). No atomics, no locks, no
//! order-dependent reductions: the state after any number of steps is bit-identical for any
//! number of threads.

use super::bonds::{self, bond_pass, BondLaw, Bonds, PairForce};
use super::contacts::{contact_pass, ContactLawConsts, Contacts};
use super::params::SimParams;
use super::params::YieldRule;
use super::particles::{Group, Particles, FREE};
use super::timestep::{self, TimeStepReport};
use super::walls::{wall_pass, Wall, WallContact};
use glam::{DMat3, DVec3};
use rayon::prelude::*;
use std::sync::Arc;

/// Why a run was stopped as diverged.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum Divergence {
    /// A position or velocity became NaN or infinite.
    #[error("particle {particle} has a non-finite position or velocity")]
    NonFinite {
        /// Particle id.
        particle: usize,
    },
    /// A particle left the domain box.
    #[error("particle {particle} left the domain at {position:?} m")]
    Escaped {
        /// Particle id.
        particle: usize,
        /// Its position, m.
        position: [f64; 3],
    },
    /// A particle moved faster than the allowed speed (runaway energy).
    #[error("particle {particle} reached {speed:.3e} m/s, above the limit {limit:.3e} m/s")]
    Runaway {
        /// Particle id.
        particle: usize,
        /// Its speed, m/s.
        speed: f64,
        /// The limit, m/s.
        limit: f64,
    },
}

/// A run that blew up, with the step it happened in.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("simulation diverged in step {step}: {reason}")]
pub struct Diverged {
    /// Step index.
    pub step: u64,
    /// What went wrong.
    pub reason: Divergence,
}

/// Mechanical energy at a synchronised time (velocities averaged over the two half steps).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Energy {
    /// Step whose positions it belongs to.
    pub step: u64,
    /// Translational plus rotational kinetic energy of the free particles, J.
    pub kinetic: f64,
    /// Elastic energy of bonds, contacts and walls, J.
    pub potential: f64,
    /// The part of `potential` held in contacts with walls, J.
    pub walls: f64,
}

impl Energy {
    /// Kinetic plus potential, J.
    pub fn total(&self) -> f64 {
        self.kinetic + self.potential
    }
}

/// What one step did.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StepInfo {
    /// Bonds broken in this step.
    pub bonds_broken: usize,
    /// Whether the contact list was rebuilt at the start of this step.
    pub rebuilt: bool,
    /// Bonds made in this step by re-bonding.
    pub bonds_made: usize,
}

/// A bonded-sphere DEM simulation: the state (particles, bonds, contacts, clock) and its
/// named parts (walls, neighbour list, recording).
pub struct Simulation {
    /// Particle state.
    pub particles: Particles,
    /// Bond store.
    pub bonds: Bonds,
    /// Contact candidates.
    pub contacts: Contacts,
    walls: WallSet,
    neighbours: NeighbourList,
    recording: Recording,
    params: SimParams,
    group_velocity: Vec<DVec3>,
    time_step: TimeStepReport,
    step: u64,
    time: f64,
    pool: Option<Arc<rayon::ThreadPool>>,
    /// 1/m and 1/I, fixed at construction (masses do not change during a run); zero for a
    /// sphere taken out of the run.
    inv_mass: Vec<f64>,
    inv_inertia: Vec<f64>,
    /// Spheres taken out of the run (debris that left the domain), in the order they left.
    lost: Vec<usize>,
}

/// The walls and every particle's contact with them.
struct WallSet {
    /// The planes.
    planes: Vec<Wall>,
    /// Contact state of particle p with wall w at `p * planes.len() + w`.
    state: Vec<WallContact>,
    /// Force and torque of all walls on each particle in the last step (empty without walls).
    force: Vec<DVec3>,
    torque: Vec<DVec3>,
}

/// When the contact list is rebuilt: the Verlet skin and the positions at the last build.
struct NeighbourList {
    /// Skin, m.
    skin: f64,
    /// Positions at the last build.
    reference: Vec<DVec3>,
    /// Rebuild before the next step (a bond broke, or bonds were added).
    dirty: bool,
    /// Builds so far.
    rebuilds: u64,
}

/// What steps record besides the state: energy, per-bond forces, pass times.
struct Recording {
    /// Track the energy in every step.
    energy_on: bool,
    /// Energy of the last step.
    energy: Option<Energy>,
    /// Write every bond's force slot in every step.
    forces_always: bool,
    /// Write them in the next step.
    forces_next: bool,
    /// The step whose forces the slots hold.
    forces_at: Option<u64>,
    /// Time per pass so far.
    timing: PassTimes,
}

/// Wall time spent in each pass of the step, s (for profiles; `demcal bench` reports it).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct PassTimes {
    /// Contact-list rebuilds.
    pub neighbour_search: f64,
    /// Bond forces (the walk below included).
    pub bonds: f64,
    /// Of `bonds`: the walk over each particle's bonds before the bond pass (the particle
    /// yield rule's pass, or the volumetric term's first pass; 0 without either).
    pub particle_bond_walk: f64,
    /// Contact forces.
    pub contacts: f64,
    /// Wall contacts.
    pub walls: f64,
    /// Gather and integration.
    pub particles: f64,
}

const PARTICLE_CHUNK: usize = 1024;

/// What the particle pass found wrong with a particle; the step turns it into a
/// [`Divergence`] with the particle's state.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Fault {
    /// A position, velocity or spin is NaN or infinite.
    NonFinite,
    /// The particle left the domain.
    Escaped,
    /// The particle is faster than the speed limit.
    Runaway,
}

#[derive(Clone, Copy, Default)]
struct ParticlePass {
    max_disp2: f64,
    kinetic: f64,
    bad: Option<(usize, Fault)>,
}

impl Simulation {
    /// Set up a simulation. Masses are scaled by `params.mass_scale` here, the contact list is
    /// built, and the time step is computed from the stability bound. Masses and inertias are
    /// fixed from here on.
    pub fn new(
        mut particles: Particles,
        mut bonds: Bonds,
        walls: Vec<Wall>,
        params: SimParams,
    ) -> Self {
        let n = particles.len();
        if params.mass_scale != 1.0 {
            for m in particles.mass.iter_mut() {
                *m *= params.mass_scale;
            }
            for i in particles.inertia.iter_mut() {
                *i *= params.mass_scale;
            }
            bonds.refresh_constants(&particles, &params.bond);
        }
        if !bonds.is_indexed(n) {
            bonds.rebuild_incidence(n);
        }
        let skin = params.skin_ratio * particles.mean_radius();
        let nw = walls.len();
        let groups = particles.group.iter().copied().max().unwrap_or(0) as usize + 1;
        let per_particle = || {
            if nw > 0 {
                vec![DVec3::ZERO; n]
            } else {
                Vec::new()
            }
        };
        let mut sim = Self {
            contacts: Contacts::default(),
            walls: WallSet {
                state: vec![WallContact::default(); n * nw],
                force: per_particle(),
                torque: per_particle(),
                planes: walls,
            },
            group_velocity: vec![DVec3::ZERO; groups],
            time_step: TimeStepReport {
                omega_max: 0.0,
                critical_s: 0.0,
                safety_factor: 0.0,
                time_step_s: 0.0,
                damping_ratio: 0.0,
                limited_by: "",
                method: "",
            },
            step: 0,
            time: 0.0,
            neighbours: NeighbourList {
                skin,
                reference: particles.position.clone(),
                dirty: true,
                rebuilds: 0,
            },
            recording: Recording {
                energy_on: false,
                energy: None,
                forces_always: true,
                forces_next: false,
                forces_at: None,
                timing: PassTimes::default(),
            },
            pool: None,
            inv_mass: particles.mass.iter().map(|m| 1.0 / m).collect(),
            inv_inertia: particles.inertia.iter().map(|i| 1.0 / i).collect(),
            lost: Vec::new(),
            particles,
            bonds,
            params,
        };
        sim.rebuild_contacts();
        sim.recompute_time_step();
        sim
    }

    /// Whether sphere `p` has no intact bond.
    fn is_debris(&self, p: usize) -> bool {
        !self.bonds.of_particle(p).any(|b| self.bonds.is_intact(b))
    }

    /// Take sphere `p` out of the run: it stays where it is, at rest, and no force moves it.
    fn lose(&mut self, p: usize) {
        self.inv_mass[p] = 0.0;
        self.inv_inertia[p] = 0.0;
        self.particles.velocity[p] = DVec3::ZERO;
        self.particles.angular_velocity[p] = DVec3::ZERO;
        self.lost.push(p);
    }

    /// Spheres taken out of the run so far, in the order they left (debris that left the
    /// domain where [`SimParams::lose_escaped_debris`] allows it).
    pub fn lost(&self) -> &[usize] {
        &self.lost
    }

    /// Run all passes on this pool instead of rayon's global one.
    pub fn with_pool(mut self, pool: Arc<rayon::ThreadPool>) -> Self {
        self.pool = Some(pool);
        self
    }

    /// Recompute the time step from the stability bound for the current bonds, contacts,
    /// walls and motion groups (kinematic particles carry no degrees of freedom).
    pub fn recompute_time_step(&mut self) -> &TimeStepReport {
        let report = self.install(|s| {
            timestep::compute(
                &s.particles,
                &s.bonds,
                &s.contacts,
                &s.walls.planes,
                &s.params,
            )
        });
        self.time_step = report;
        &self.time_step
    }

    /// The time step in use and how it was chosen.
    pub fn time_step(&self) -> &TimeStepReport {
        &self.time_step
    }

    /// Use a fixed time step, s (for convergence studies and stability checks).
    pub fn set_time_step(&mut self, dt: f64) {
        self.time_step.time_step_s = dt;
    }

    /// Time step, s.
    pub fn dt(&self) -> f64 {
        self.time_step.time_step_s
    }

    /// Steps done.
    pub fn step_count(&self) -> u64 {
        self.step
    }

    /// Simulated time, s.
    pub fn time(&self) -> f64 {
        self.time
    }

    /// Engine parameters.
    pub fn params(&self) -> &SimParams {
        &self.params
    }

    /// Walls.
    pub fn walls(&self) -> &[Wall] {
        &self.walls.planes
    }

    /// Set the velocity of wall `w`, m/s.
    pub fn set_wall_velocity(&mut self, w: usize, velocity: DVec3) {
        self.walls.planes[w].velocity = velocity;
    }

    /// Contact state of particle `p` with wall `w`.
    pub fn wall_contact(&self, p: usize, w: usize) -> &WallContact {
        &self.walls.state[p * self.walls.planes.len() + w]
    }

    /// Total force of the particles on wall `w` in the last step, N (deterministic sum).
    pub fn wall_load(&self, w: usize) -> DVec3 {
        let nw = self.walls.planes.len();
        -crate::util::det_sum_vec(self.particles.len(), |p| self.walls.state[p * nw + w].force)
    }

    /// Put particle `p` into motion group `g` (0 = free). Call
    /// [`Simulation::recompute_time_step`] after changing groups.
    pub fn set_group(&mut self, p: usize, g: Group) {
        self.particles.group[p] = g;
        if g as usize >= self.group_velocity.len() {
            self.group_velocity.resize(g as usize + 1, DVec3::ZERO);
        }
    }

    /// Prescribe the velocity of kinematic group `g`, m/s.
    pub fn set_group_velocity(&mut self, g: Group, v: DVec3) {
        assert!(g != FREE, "group 0 is free");
        if g as usize >= self.group_velocity.len() {
            self.group_velocity.resize(g as usize + 1, DVec3::ZERO);
        }
        self.group_velocity[g as usize] = v;
    }

    /// Track kinetic and potential energy in every step (a little extra work per step).
    pub fn track_energy(&mut self, on: bool) {
        self.recording.energy_on = on;
    }

    /// Energy at the positions of the last step, when tracking is on.
    pub fn energy(&self) -> Option<Energy> {
        self.recording.energy
    }

    /// Whether every bond writes its force slot in every step (default). Off, bonds whose
    /// two particles are summed inside the bond pass skip the slot (less memory traffic,
    /// and no slots are held, 48 B a bond, until a step records them); then call
    /// [`Simulation::record_next_step`] before a step whose per-bond forces are read (force
    /// sensors).
    pub fn set_record_forces(&mut self, always: bool) {
        self.recording.forces_always = always;
    }

    /// Write every bond's force slot in the next step.
    pub fn record_next_step(&mut self) {
        self.recording.forces_next = true;
    }

    /// Whether the per-bond force slots hold the forces of the last step.
    pub fn bond_forces_current(&self) -> bool {
        self.recording.forces_at == Some(self.step.wrapping_sub(1)) && self.step > 0
    }

    /// Time spent in each pass so far.
    pub fn pass_times(&self) -> PassTimes {
        self.recording.timing
    }

    /// Number of contact-list rebuilds so far.
    pub fn rebuild_count(&self) -> u64 {
        self.neighbours.rebuilds
    }

    /// Verlet skin, m.
    pub fn skin(&self) -> f64 {
        self.neighbours.skin
    }

    /// Append new unstrained bonds (re-bonding) between the given pairs. The contact list is
    /// rebuilt at once (newly bonded pairs leave it), so a time step computed next sees the
    /// new bonds and not the old contacts.
    pub fn add_bonds(&mut self, pairs: &[(usize, usize)]) {
        for &(i, j) in pairs {
            self.bonds.push(&self.particles, &self.params.bond, i, j);
        }
        self.bonds.rebuild_incidence(self.particles.len());
        self.rebuild_contacts();
    }

    fn install<R: Send>(&mut self, f: impl FnOnce(&mut Self) -> R + Send) -> R {
        match self.pool.clone() {
            Some(pool) => pool.install(|| f(self)),
            None => f(self),
        }
    }

    fn rebuild_contacts(&mut self) {
        let skin = self.neighbours.skin;
        self.install(|s| {
            s.contacts.rebuild(&s.particles, &s.bonds, skin);
            s.neighbours.reference.clone_from(&s.particles.position);
        });
        self.neighbours.dirty = false;
        self.neighbours.rebuilds += 1;
    }

    /// Advance one time step.
    pub fn step(&mut self) -> Result<StepInfo, Diverged> {
        self.install(|s| s.step_in_pool())
    }

    /// Run `n` steps, stopping at the first divergence; returns the bonds broken.
    pub fn run(&mut self, n: u64) -> Result<usize, Diverged> {
        self.install(|s| {
            let mut broken = 0;
            for _ in 0..n {
                broken += s.step_in_pool()?.bonds_broken;
            }
            Ok(broken)
        })
    }

    fn step_in_pool(&mut self) -> Result<StepInfo, Diverged> {
        let mut info = StepInfo::default();
        if self.neighbours.dirty {
            let t = std::time::Instant::now();
            let skin = self.neighbours.skin;
            self.contacts.rebuild(&self.particles, &self.bonds, skin);
            self.neighbours
                .reference
                .clone_from(&self.particles.position);
            self.neighbours.dirty = false;
            self.neighbours.rebuilds += 1;
            self.recording.timing.neighbour_search += t.elapsed().as_secs_f64();
            info.rebuilt = true;
        }
        let dt = self.dt();
        let step = self.step;
        let track = self.recording.energy_on;
        let bond_law = BondLaw::new(&self.params.bond, dt);
        let contact_law = self
            .params
            .contact
            .as_ref()
            .map(|c| ContactLawConsts::new(c, dt));
        let pass = {
            let s = &mut *self;
            let t0 = std::time::Instant::now();
            let record = s.recording.forces_always || s.recording.forces_next;
            if record {
                s.recording.forces_at = Some(step);
            }
            s.recording.forces_next = false;
            let particle_rule = match (&s.params.bond.plasticity, s.params.bond.yield_rule) {
                (Some(law), YieldRule::Particle) => Some(*law),
                _ => None,
            };
            let step_mark = step.min(u32::MAX as u64 - 1) as u32;
            // The particle rule's pass is the volumetric term's first pass too.
            let mut failed = 0;
            let volumetric_energy = if let Some(law) = particle_rule {
                let (_, energy, broken) = bonds::particle_yield_pass(
                    &mut s.bonds,
                    &s.particles,
                    &law,
                    s.params.bond.yield_stress,
                    bond_law.volumetric_modulus,
                    s.params.bond.failure_plastic_strain,
                    step_mark,
                );
                failed = broken;
                energy
            } else if bond_law.volumetric_modulus > 0.0 {
                bonds::volumetric_pass(&mut s.bonds, &s.particles, bond_law.volumetric_modulus)
            } else {
                0.0
            };
            s.recording.timing.particle_bond_walk += t0.elapsed().as_secs_f64();
            let bond_result = bond_pass(
                &mut s.bonds,
                &s.particles,
                &bond_law,
                step.min(u32::MAX as u64 - 1) as u32,
                track,
                record,
            );
            let t1 = std::time::Instant::now();
            s.recording.timing.bonds += (t1 - t0).as_secs_f64();
            let mut potential = bond_result.potential_energy + volumetric_energy;
            let mut in_walls = 0.0;
            if let Some(law) = &contact_law {
                potential += contact_pass(&mut s.contacts, &s.particles, law, track);
                let t2 = std::time::Instant::now();
                s.recording.timing.contacts += (t2 - t1).as_secs_f64();
                if !s.walls.planes.is_empty() {
                    in_walls = wall_pass(
                        &s.walls.planes,
                        &mut s.walls.state,
                        &mut s.walls.force,
                        &mut s.walls.torque,
                        &s.particles,
                        &law.for_wall(),
                        track,
                    );
                    potential += in_walls;
                    s.recording.timing.walls += t2.elapsed().as_secs_f64();
                }
            }
            let t3 = std::time::Instant::now();
            let pp = s.particle_pass(dt, contact_law.is_some());
            s.recording.timing.particles += t3.elapsed().as_secs_f64();
            (bond_result.broken + failed, (potential, in_walls), pp)
        };
        let (broken, (potential, in_walls), pp) = pass;
        info.bonds_broken = broken;
        if let Some(overlap) = self.params.bond.rebond_overlap {
            info.bonds_made = self.rebond(overlap);
        }
        if broken > 0 {
            // Newly unbonded pairs must become contact candidates.
            self.neighbours.dirty = true;
        }
        if pp.max_disp2 > 0.25 * self.neighbours.skin * self.neighbours.skin {
            self.neighbours.dirty = true;
        }
        if track {
            self.recording.energy = Some(Energy {
                step,
                kinetic: pp.kinetic,
                potential,
                walls: in_walls,
            });
        }
        for wall in &mut self.walls.planes {
            wall.point += wall.velocity * dt;
        }
        self.step += 1;
        self.time += dt;
        if let Some((p, kind)) = pp.bad {
            if kind == Fault::Escaped && self.params.lose_escaped_debris && self.is_debris(p) {
                self.lose(p);
                return Ok(info);
            }
            let reason = match kind {
                Fault::NonFinite => Divergence::NonFinite { particle: p },
                Fault::Escaped => Divergence::Escaped {
                    particle: p,
                    position: self.particles.position[p].to_array(),
                },
                Fault::Runaway => Divergence::Runaway {
                    particle: p,
                    speed: self.particles.velocity[p].length(),
                    limit: self.params.max_speed,
                },
            };
            return Err(Diverged { step, reason });
        }
        Ok(info)
    }

    /// Give every contact candidate pressed together past `overlap` × (r_i + r_j) a new,
    /// unstrained bond (in the contact list's order, so the same pairs in the same order for
    /// any thread count); returns how many were made.
    fn rebond(&mut self, overlap: f64) -> usize {
        let x = &self.particles.position;
        let r = &self.particles.radius;
        let pressed: Vec<(usize, usize)> = self
            .contacts
            .pairs
            .iter()
            .map(|p| p.map(|v| v as usize))
            .filter(|&[i, j]| (x[i] - x[j]).length() < (1.0 - overlap) * (r[i] + r[j]))
            .map(|[i, j]| (i, j))
            .collect();
        if !pressed.is_empty() {
            self.add_bonds(&pressed);
        }
        pressed.len()
    }

    /// Advance a torque-free free flight analytically over `duration` seconds instead of
    /// stepping: the centre of mass moves by `displacement` and its velocity changes by
    /// `velocity_change`; the body turns rigidly about its centre of mass with its current
    /// rigid angular velocity (constant, as for a body of nearly isotropic inertia). Relative
    /// motion (internal vibration) keeps its amplitude and is carried along in the turning
    /// frame; bond shear springs and contact springs turn with the body. The contact list and
    /// Verlet reference move along and stay valid.
    pub fn drift_rigidly(&mut self, displacement: DVec3, velocity_change: DVec3, duration: f64) {
        let (c, v_c) = self.centre_of_mass();
        let w = self.rigid_angular_velocity();
        let angle = w.length() * duration;
        let rot = if angle > 0.0 {
            DMat3::from_axis_angle(w.normalize(), angle)
        } else {
            DMat3::IDENTITY
        };
        let c_new = c + displacement;
        let p = &mut self.particles;
        for i in 0..p.len() {
            if p.group[i] != FREE {
                continue;
            }
            let shift = c_new + rot * (p.position[i] - c) - p.position[i];
            p.position[i] += shift;
            self.neighbours.reference[i] += shift;
            p.velocity[i] = v_c + velocity_change + rot * (p.velocity[i] - v_c);
            p.angular_velocity[i] = rot * p.angular_velocity[i];
        }
        for b in 0..self.bonds.len() {
            let u = self.bonds.shear_displacement(b);
            self.bonds.set_shear_displacement(b, rot * u);
        }
        for xi in self.contacts.tangential.iter_mut() {
            *xi = rot * *xi;
        }
        self.time += duration;
    }

    /// Rigid-body angular velocity of the free particles about their centre of mass,
    /// `ω = I⁻¹ L` (inertia tensor and angular momentum including the spheres' spins), rad/s.
    pub fn rigid_angular_velocity(&self) -> DVec3 {
        let (c, v_c) = self.centre_of_mass();
        let p = &self.particles;
        let (mut inertia, mut momentum) = (DMat3::ZERO, DVec3::ZERO);
        for i in 0..p.len() {
            if p.group[i] != FREE {
                continue;
            }
            let r = p.position[i] - c;
            let m = p.mass[i];
            inertia += (DMat3::IDENTITY * r.length_squared()
                - DMat3::from_cols(r * r.x, r * r.y, r * r.z))
                * m
                + DMat3::IDENTITY * p.inertia[i];
            momentum += m * r.cross(p.velocity[i] - v_c) + p.inertia[i] * p.angular_velocity[i];
        }
        if inertia.determinant().abs() > 0.0 {
            inertia.inverse() * momentum
        } else {
            DVec3::ZERO
        }
    }

    /// Centre of mass and its velocity over the free particles, m and m/s.
    pub fn centre_of_mass(&self) -> (DVec3, DVec3) {
        let p = &self.particles;
        let (mut m, mut x, mut v) = (0.0, DVec3::ZERO, DVec3::ZERO);
        for i in 0..p.len() {
            if p.group[i] == FREE {
                m += p.mass[i];
                x += p.mass[i] * p.position[i];
                v += p.mass[i] * p.velocity[i];
            }
        }
        if m > 0.0 {
            (x / m, v / m)
        } else {
            (DVec3::ZERO, DVec3::ZERO)
        }
    }

    /// Force and torque on particle `p` in the last step (bonds, contacts, walls and
    /// gravity; before local damping), N and N·m.
    pub fn net_load(&self, p: usize) -> (DVec3, DVec3) {
        let r = self.particles.radius[p];
        let (mut f, mut t) = bonds::bond_load(&self.bonds, p, r);
        if self.params.contact.is_some() {
            let (fc, tc) = bonds::gather(
                &self.contacts.incidence,
                &self.contacts.output,
                PairForce::default(),
                p,
                r,
            );
            f += fc;
            t += tc;
            if !self.walls.planes.is_empty() {
                f += self.walls.force[p];
                t += self.walls.torque[p];
            }
        }
        (
            f + self.particles.mass[p] * self.params.gravity / self.params.mass_scale,
            t,
        )
    }

    /// Gather forces per particle in fixed order and integrate (leapfrog; kinematic groups
    /// move with their prescribed velocity).
    fn particle_pass(&mut self, dt: f64, with_contacts: bool) -> ParticlePass {
        let p = &mut self.particles;
        let bonds = &self.bonds;
        let contacts = &self.contacts;
        let wall_force = &self.walls.force;
        let wall_torque = &self.walls.torque;
        let walls = !wall_force.is_empty() && with_contacts;
        let reference = &self.neighbours.reference;
        let group_velocity = &self.group_velocity;
        let gravity = self.params.gravity / self.params.mass_scale;
        let alpha = self.params.local_damping;
        let domain = self.params.domain;
        let max_speed2 = self.params.max_speed * self.params.max_speed;
        let track = self.recording.energy_on;
        let (radius, mass, inertia, group) = (&p.radius, &p.mass, &p.inertia, &p.group);
        let (inv_mass, inv_inertia) = (&self.inv_mass, &self.inv_inertia);
        let has_gravity = gravity != DVec3::ZERO;
        // Contact gather only where contacts exist (a row walk per particle otherwise).
        let contact_rows = with_contacts && !contacts.output.is_empty();
        let partial: Vec<ParticlePass> = p
            .position
            .par_chunks_mut(PARTICLE_CHUNK)
            .zip(p.velocity.par_chunks_mut(PARTICLE_CHUNK))
            .zip(p.angular_velocity.par_chunks_mut(PARTICLE_CHUNK))
            .enumerate()
            .map(|(ch, ((x, v), w))| {
                let base = ch * PARTICLE_CHUNK;
                let len = x.len();
                let (v, w) = (&mut v[..len], &mut w[..len]);
                let range = base..base + len;
                let radius = &radius[range.clone()];
                let mass = &mass[range.clone()];
                let inertia = &inertia[range.clone()];
                let group = &group[range.clone()];
                let inv_mass = &inv_mass[range.clone()];
                let inv_inertia = &inv_inertia[range.clone()];
                let reference = &reference[range.clone()];
                let mut out = ParticlePass::default();
                // Cheap running check; the exact one (which particle, which reason) runs
                // only when it trips.
                let mut suspect = false;
                for k in 0..len {
                    let i = base + k;
                    let r = radius[k];
                    let (mut f, mut t) = bonds::bond_load(bonds, i, r);
                    if contact_rows {
                        let (fc, tc) = bonds::gather(
                            &contacts.incidence,
                            &contacts.output,
                            PairForce::default(),
                            i,
                            r,
                        );
                        f += fc;
                        t += tc;
                    }
                    if walls {
                        f += wall_force[i];
                        t += wall_torque[i];
                    }
                    if has_gravity {
                        f += mass[k] * gravity;
                    }
                    let g = group[k];
                    if g == FREE {
                        if alpha > 0.0 {
                            f -= alpha * f.abs() * v[k].signum_or_zero();
                            t -= alpha * t.abs() * w[k].signum_or_zero();
                        }
                        let v_old = v[k];
                        let w_old = w[k];
                        v[k] += f * (dt * inv_mass[k]);
                        w[k] += t * (dt * inv_inertia[k]);
                        if track {
                            let vs = 0.5 * (v_old + v[k]);
                            let ws = 0.5 * (w_old + w[k]);
                            out.kinetic += 0.5 * mass[k] * vs.length_squared()
                                + 0.5 * inertia[k] * ws.length_squared();
                        }
                    } else {
                        v[k] = group_velocity[g as usize];
                        w[k] = DVec3::ZERO;
                    }
                    x[k] += v[k] * dt;
                    out.max_disp2 = out.max_disp2.max((x[k] - reference[k]).length_squared());
                    // Any NaN or infinity in a component makes the sum non-finite.
                    let sum = (x[k] + v[k] + w[k]).element_sum();
                    // A sphere taken out of the run (1/m = 0) stays outside.
                    let outside = inv_mass[k] > 0.0
                        && domain
                            .is_some_and(|(lo, hi)| x[k].cmplt(lo).any() | x[k].cmpgt(hi).any());
                    suspect |= !sum.is_finite() | outside | (v[k].length_squared() > max_speed2);
                }
                if suspect {
                    out.bad = (0..len).find_map(|k| {
                        let speed2 = v[k].length_squared();
                        let kind = if !(x[k].is_finite() && speed2.is_finite() && w[k].is_finite())
                        {
                            Fault::NonFinite
                        } else if inv_mass[k] > 0.0
                            && domain.is_some_and(|(lo, hi)| {
                                x[k].cmplt(lo).any() || x[k].cmpgt(hi).any()
                            })
                        {
                            Fault::Escaped
                        } else if speed2 > max_speed2 {
                            Fault::Runaway
                        } else {
                            return None;
                        };
                        Some((base + k, kind))
                    });
                }
                out
            })
            .collect();
        partial
            .into_iter()
            .fold(ParticlePass::default(), |a, b| ParticlePass {
                max_disp2: if a.max_disp2.is_nan() || b.max_disp2.is_nan() {
                    f64::INFINITY
                } else {
                    a.max_disp2.max(b.max_disp2)
                },
                kinetic: a.kinetic + b.kinetic,
                bad: a.bad.or(b.bad),
            })
    }
}

/// `signum` that is zero at zero (Cundall's damping must not act on a particle at rest).
trait SignumOrZero {
    fn signum_or_zero(self) -> Self;
}

impl SignumOrZero for DVec3 {
    fn signum_or_zero(self) -> Self {
        DVec3::new(sgn(self.x), sgn(self.y), sgn(self.z))
    }
}

fn sgn(x: f64) -> f64 {
    if x > 0.0 {
        1.0
    } else if x < 0.0 {
        -1.0
    } else {
        0.0
    }
}
