//! Time-parameterised reference trajectories.
