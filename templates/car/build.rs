fn main() {
    kestrel_build::Models::new("generated").regenerate_from("models").compile().unwrap_or_else(|e| e.exit());
}
