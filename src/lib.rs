//! demcal: calibration of bonded-sphere discrete element models of solid materials.
//!
//! Layers, each using only those listed before it: [`dem`] (the engine), [`specimen`]
//! (packing, lattices, module files, cutting), [`experiment`] (virtual tests), [`run`]
//! (experiment files to results), [`calibration`] and [`store`] (the calibration service),
//! and the command-line front end in `main.rs`.
#![warn(missing_docs)]

pub mod bench;
pub mod calibration;
pub mod dem;
pub mod experiment;
pub mod run;
pub mod specimen;
pub mod store;
pub mod util;
