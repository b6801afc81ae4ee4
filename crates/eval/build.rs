//! Inline three.js into `loco-eval view` pages: copy the npm package's CommonJS build
//! (`viewer/node_modules`, installed by `npm ci --prefix viewer`) into OUT_DIR. Without
//! it an empty file is written and `loco-eval view` says how to install it.
use std::path::Path;

fn main() {
    let out = Path::new(&std::env::var("OUT_DIR").unwrap()).join("three.cjs");
    let manifest_dir = std::env::var("CARGO_MANIFEST_DIR").unwrap();
    let three = Path::new(&manifest_dir).join("../../viewer/node_modules/three/build/three.cjs");
    println!("cargo:rerun-if-changed={}", three.display());
    println!("cargo:rerun-if-changed={}", Path::new(&manifest_dir).join("../../viewer/package-lock.json").display());
    let text = std::fs::read_to_string(&three).unwrap_or_default();
    std::fs::write(&out, text).unwrap();
}
