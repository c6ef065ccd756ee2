//! Compiles the in-tree models of `generated/` (quadrotor, its motor-lag
//! variant, cart-pole) and writes their typed modules, through the same
//! helper a downstream crate uses. `--features regen` first regenerates
//! them from `codegen/models/` with the in-tree code generator.

fn main() {
    kestrel_build::Models::new("generated")
        .regenerate_from("codegen/models")
        .codegen_package("codegen")
        .compile()
        .unwrap_or_else(|e| e.exit());
}
