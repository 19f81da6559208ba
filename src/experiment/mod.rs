//! Virtual material tests on the engine: sensors, the tensile test, property extraction.
//! This layer knows nothing of optimisers or databases.

pub mod drop;
pub mod properties;
pub mod sensors;
pub mod shear;
pub mod tensile;
pub mod vtk;
