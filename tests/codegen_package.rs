//! The Python package's CasADi pin is stated twice (the pip dependency and
//! `kestrel_codegen.CASADI_VERSION`, which the generate command checks);
//! they must agree, and every committed manifest must carry that version.

use std::path::Path;

fn read(path: &str) -> String {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(path);
    std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The text between `prefix` and the next `"` on the first line containing `prefix`.
fn quoted_after(text: &str, prefix: &str) -> String {
    let start = text.find(prefix).unwrap_or_else(|| panic!("`{prefix}` not found")) + prefix.len();
    text[start..start + text[start..].find('"').expect("closing quote")].to_owned()
}

#[test]
fn the_casadi_pin_is_the_same_everywhere() {
    let pyproject = quoted_after(&read("codegen/pyproject.toml"), "\"casadi==");
    let package = quoted_after(&read("codegen/kestrel_codegen/__init__.py"), "CASADI_VERSION = \"");
    assert_eq!(pyproject, package, "codegen/pyproject.toml and kestrel_codegen.CASADI_VERSION disagree");
    for manifest in [
        "generated/quadrotor/manifest.json",
        "generated/cartpole/manifest.json",
        "templates/car/generated/car/manifest.json",
    ] {
        let version = quoted_after(&read(manifest), "\"casadi_version\": \"");
        assert_eq!(version, package, "{manifest} was generated with CasADi {version}");
    }
}
