//! Inference strategies.
