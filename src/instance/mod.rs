//! Inputs: MovingAI maps and scenarios, EPH test sets, generated instances.
