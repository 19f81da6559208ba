//! The rigid floor z = 0 of the impact tests (drop and oblique impact): the lowest gap to it,
//! and the time step that resolves a lone sphere's contact with it.

use crate::dem::Simulation;

/// Steps over the half period of a lone sphere's floor contact.
const CONTACT_STEPS: f64 = 100.0;

/// The stability bound leaves a lone sphere's floor contact about four steps; its
/// restitution then depends on where in a step the contact begins. ω_max bounds that
/// contact's frequency: shorten the step of a one-sphere simulation so that the contact's
/// half period takes `CONTACT_STEPS`. (A bonded body's contact lasts thousands of steps
/// already.)
pub(crate) fn resolve_lone_contact(sim: &mut Simulation) {
    if sim.particles.len() == 1 {
        let resolved = std::f64::consts::PI / sim.time_step().omega_max / CONTACT_STEPS;
        if resolved < sim.dt() {
            sim.set_time_step(resolved);
        }
    }
}

/// Lowest gap between a sphere and the floor z = 0, m.
pub(crate) fn lowest_gap(sim: &Simulation) -> f64 {
    sim.particles
        .position
        .iter()
        .zip(&sim.particles.radius)
        .map(|(x, r)| x.z - r)
        .fold(f64::INFINITY, f64::min)
}
