//! Specimens: packed modules, regular lattices, the module file, rotation and cutting to
//! standard shapes.

pub mod lattice;
pub mod module;
pub mod packing;
pub mod shapes;
