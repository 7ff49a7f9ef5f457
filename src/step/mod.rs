//! One environment step.
