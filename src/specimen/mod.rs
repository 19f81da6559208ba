//! Specimens: packed modules, regular lattices, the module file, rotation and cutting to
//! standard shapes.

pub mod lattice;
pub mod packing;
pub mod module;
pub mod shapes;
