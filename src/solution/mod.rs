//! Paths, metrics and the independent validator.

pub mod validate;
