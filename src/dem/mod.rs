//! The DEM engine: particles, bonds, contacts, walls, neighbour search, time step and
//! integrator. It knows nothing of experiments, files or async code.

pub mod bonds;
pub mod contacts;
pub mod incidence;

pub mod neighbours;
pub mod params;
pub mod particles;
pub mod sim;
pub mod timestep;
pub mod walls;

pub use bonds::{Bonds, PlasticState, INTACT};
pub use contacts::Contacts;
pub use params::{
    BondParams, BondPlasticity, BondStrength, ContactLaw, ContactParams, SimParams, YieldRule,
    YieldStress,
};
pub use particles::{Group, Particles, FREE};
pub use sim::{Diverged, Divergence, Energy, PassTimes, Simulation, StepInfo};
pub use timestep::TimeStepReport;
pub use walls::{Wall, WallContact};
