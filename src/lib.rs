//! demcal: calibration of bonded-sphere discrete element models of solid materials.
//!
//! Layers, each using only those listed before it (see `docs/ARCHITECTURE.md`): [`util`]
//! (small shared helpers), [`dem`] (the engine), [`specimen`] (packing, lattices, module
//! files, cutting), [`output`] (run folders, CSV, plots), [`experiment`] (virtual tests),
//! [`run`] (experiment files to typed results), [`export`] (experiments as input for other
//! engines: LAMMPS), [`store`] (the trial database),
//! [`calibration`] (targets, parameters, studies, optimisers, orchestrator, report) and
//! [`bench`](mod@bench); the command line is `main.rs`.
//!
//! The thesis cited by section (§) throughout is Aidi 2009 (diploma thesis, Ruhr-Universität
//! Bochum with Fraunhofer UMSICHT).
#![warn(missing_docs)]

pub mod bench;
pub mod calibration;
pub mod dem;
pub mod experiment;
pub mod export;
pub mod output;
pub mod run;
pub mod specimen;
pub mod store;
pub mod util;
