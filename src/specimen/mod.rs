//! Specimens: packed modules, regular lattices, the module file, rotation and cutting to
//! standard shapes, and the recipe that chains them.

pub mod lattice;
pub mod module;
pub mod packing;
pub mod recipe;
pub mod shapes;
