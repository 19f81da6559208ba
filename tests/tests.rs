//! One integration-test binary (links the crate once) with a module per layer.

#[path = "suite/contact.rs"]
mod contact;
#[path = "suite/util.rs"]
mod util;
