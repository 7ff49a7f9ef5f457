//! Paths, metrics and the independent validator.
