//! One integration-test binary (links the crate once) with a module per layer.

#[path = "suite/breakage.rs"]
mod breakage;
#[path = "suite/calibration.rs"]
mod calibration;
#[path = "suite/cli.rs"]
mod cli;
#[path = "suite/cluster.rs"]
mod cluster;
#[path = "suite/contact.rs"]
mod contact;
#[path = "suite/drop.rs"]
mod drop;
#[path = "suite/energy.rs"]
mod energy;
#[path = "suite/friction.rs"]
mod friction;
#[path = "suite/fuzz.rs"]
mod fuzz;
#[path = "suite/kinds.rs"]
mod kinds;
#[path = "suite/lammps.rs"]
mod lammps;
#[path = "suite/lattice.rs"]
mod lattice;
#[path = "suite/oblique.rs"]
mod oblique;
#[path = "suite/particle_yield.rs"]
mod particle_yield;
#[path = "suite/plasticity.rs"]
mod plasticity;
#[path = "suite/rock.rs"]
mod rock;
#[path = "suite/run.rs"]
mod run;
#[path = "suite/shear.rs"]
mod shear;
#[path = "suite/specimen.rs"]
mod specimen;
#[path = "suite/tensile.rs"]
mod tensile;
#[path = "suite/util.rs"]
mod util;
#[path = "suite/volumetric.rs"]
mod volumetric;
