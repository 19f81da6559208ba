//! Calibrated models leaving demcal: an experiment's specimen and test written as input for
//! another engine (LAMMPS's BPM package, [`lammps`]), and the properties of the curve such a
//! run writes, extracted as demcal extracts its own.
//!
//! This layer sits beside the run layer: it builds the specimen and the engine exactly as a
//! run does and writes the engine's own numbers (rest lengths, stiffnesses, dashpots, masses,
//! the time step), so nothing is computed twice. Settings without a counterpart in the
//! target engine are refused by name, never exported wrong. Nothing below this layer knows
//! of it.

pub mod lammps;
