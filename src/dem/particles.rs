//! Particles in structure-of-arrays form. Forces are not stored per particle: each
//! interaction keeps its own force slot, and `Simulation::net_load` sums them on demand.

use glam::DVec3;

/// Motion group of a particle: 0 is free, any other value a kinematic group whose velocity
/// is prescribed (clamps; thesis §4.3.1: forces on clamp particles do not move them).
pub type Group = u16;

/// The free group.
pub const FREE: Group = 0;

/// Spheres as parallel arrays (index = particle id). Masses and inertias are inertial values
/// (after density scaling).
#[derive(Clone, Debug, Default)]
pub struct Particles {
    /// Centre positions, m.
    pub position: Vec<DVec3>,
    /// Velocities, m/s (at half steps of the leapfrog scheme while running).
    pub velocity: Vec<DVec3>,
    /// Angular velocities, rad/s.
    pub angular_velocity: Vec<DVec3>,
    /// Radii, m.
    pub radius: Vec<f64>,
    /// Inertial masses, kg.
    pub mass: Vec<f64>,
    /// Moments of inertia, kg·m² (solid sphere, 2/5 m r²).
    pub inertia: Vec<f64>,
    /// Motion group (0 free, ≥ 1 kinematic).
    pub group: Vec<Group>,
}

impl Particles {
    /// Solid spheres of the given density (kg/m³) at rest.
    pub fn from_spheres(positions: &[DVec3], radii: &[f64], density: f64) -> Self {
        assert_eq!(positions.len(), radii.len());
        let n = positions.len();
        let mass: Vec<f64> = radii
            .iter()
            .map(|r| density * 4.0 / 3.0 * std::f64::consts::PI * r * r * r)
            .collect();
        let inertia = mass
            .iter()
            .zip(radii)
            .map(|(m, r)| 0.4 * m * r * r)
            .collect();
        Self {
            position: positions.to_vec(),
            velocity: vec![DVec3::ZERO; n],
            angular_velocity: vec![DVec3::ZERO; n],
            radius: radii.to_vec(),
            mass,
            inertia,
            group: vec![FREE; n],
        }
    }

    /// Number of particles.
    pub fn len(&self) -> usize {
        self.position.len()
    }

    /// True when there are no particles.
    pub fn is_empty(&self) -> bool {
        self.position.is_empty()
    }

    /// Arithmetic mean radius, m.
    pub fn mean_radius(&self) -> f64 {
        if self.is_empty() {
            return 0.0;
        }
        self.radius.iter().sum::<f64>() / self.len() as f64
    }

    /// Reorder all arrays by `order` (new index k holds old particle `order[k]`).
    pub fn permute(&mut self, order: &[usize]) {
        fn apply<T: Copy>(v: &mut Vec<T>, order: &[usize]) {
            let old = std::mem::take(v);
            *v = order.iter().map(|&i| old[i]).collect();
        }
        apply(&mut self.position, order);
        apply(&mut self.velocity, order);
        apply(&mut self.angular_velocity, order);
        apply(&mut self.radius, order);
        apply(&mut self.mass, order);
        apply(&mut self.inertia, order);
        apply(&mut self.group, order);
    }

    /// Bytes held per particle by these arrays.
    pub const BYTES_PER_PARTICLE: usize = 3 * 24 + 3 * 8 + 2;
}
