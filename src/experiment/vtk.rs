//! ParaView frames: legacy VTK polydata with the spheres as points (radius, velocity, broken
//! bonds per sphere, and under the particle yield rule its accumulated and net plastic
//! strains) and
//! the intact bonds as lines (axial force, tension positive).

use crate::dem::Simulation;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Where and how often to write frames.
#[derive(Clone, Debug, PartialEq)]
pub struct Frames {
    /// Folder for `frame-<step>.vtk` files.
    pub dir: PathBuf,
    /// Write a frame every this many steps.
    pub every: u64,
}

/// Write a frame after `step` when `frames` asks for one. A frame that cannot be written
/// is logged; it does not stop the test.
pub fn write_if_due(frames: Option<&Frames>, sim: &Simulation, step: u64) {
    if let Some(f) = frames.filter(|f| f.due(step)) {
        if let Err(e) = f.write(sim) {
            tracing::warn!("VTK frame: {e}");
        }
    }
}

impl Frames {
    /// Whether the step just done gets a frame.
    pub fn due(&self, step: u64) -> bool {
        self.every > 0 && step % self.every == 0
    }

    /// Whether the next step gets a frame (its per-bond forces must be recorded).
    pub fn due_next(&self, step: u64) -> bool {
        self.due(step + 1)
    }

    /// Write the frame of the current state.
    pub fn write(&self, sim: &Simulation) -> std::io::Result<()> {
        std::fs::create_dir_all(&self.dir)?;
        write_frame(
            sim,
            &self.dir.join(format!("frame-{:09}.vtk", sim.step_count())),
        )
    }
}

/// Write one frame (ASCII legacy VTK, readable by ParaView).
pub fn write_frame(sim: &Simulation, path: &Path) -> std::io::Result<()> {
    let p = &sim.particles;
    let b = &sim.bonds;
    let n = p.len();
    let mut broken = vec![0u32; n];
    let mut lines = Vec::new();
    for k in 0..b.len() {
        let [i, j] = b.pair(k);
        if b.is_intact(k) {
            let d = (p.position[i] - p.position[j]).normalize_or_zero();
            // Axial force: the force on the first sphere along the pair direction, pulling
            // it towards the second in tension.
            lines.push((i, j, -b.force(k).force.dot(d)));
        } else {
            broken[i] += 1;
            broken[j] += 1;
        }
    }
    let mut s = String::with_capacity(100 * n + 40 * lines.len());
    let _ = writeln!(
        s,
        "# vtk DataFile Version 3.0\ndemcal step {} time {:e} s\nASCII\nDATASET POLYDATA",
        sim.step_count(),
        sim.time()
    );
    let _ = writeln!(s, "POINTS {n} double");
    for x in &p.position {
        let _ = writeln!(s, "{:e} {:e} {:e}", x.x, x.y, x.z);
    }
    let _ = writeln!(s, "LINES {} {}", lines.len(), 3 * lines.len());
    for (i, j, _) in &lines {
        let _ = writeln!(s, "2 {i} {j}");
    }
    let _ = writeln!(
        s,
        "POINT_DATA {n}\nSCALARS radius double 1\nLOOKUP_TABLE default"
    );
    for r in &p.radius {
        let _ = writeln!(s, "{r:e}");
    }
    let _ = writeln!(s, "VECTORS velocity double");
    for v in &p.velocity {
        let _ = writeln!(s, "{:e} {:e} {:e}", v.x, v.y, v.z);
    }
    let _ = writeln!(s, "SCALARS broken_bonds int 1\nLOOKUP_TABLE default");
    for c in &broken {
        let _ = writeln!(s, "{c}");
    }
    // The particle yield rule's accumulated and net plastic strains, where that rule runs.
    let state = &b.particle_yield;
    for (name, values) in [
        ("plastic_strain", &state.accumulated),
        ("net_plastic_strain", &state.net_plastic),
    ] {
        if values.len() == n {
            let _ = writeln!(s, "SCALARS {name} double 1\nLOOKUP_TABLE default");
            for a in values {
                let _ = writeln!(s, "{a:e}");
            }
        }
    }
    let _ = writeln!(
        s,
        "CELL_DATA {}\nSCALARS bond_force double 1\nLOOKUP_TABLE default",
        lines.len()
    );
    for (_, _, f) in &lines {
        let _ = writeln!(s, "{f:e}");
    }
    std::fs::write(path, s)
}
