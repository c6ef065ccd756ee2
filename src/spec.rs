//! The benchmark specification (`data/benchmark/quadrotor.toml`).
