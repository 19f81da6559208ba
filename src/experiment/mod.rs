//! Virtual material tests on the engine: sensors; tensile, shear, drop and oblique impact
//! tests; property extraction.
//! This layer knows nothing of optimisers or databases.

pub mod drop;
pub mod oblique;
pub mod properties;
pub mod sensors;
pub mod shear;
pub mod tensile;
pub mod vtk;
