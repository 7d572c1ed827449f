//! The extension module links MuJoCo and libtorch through `mjdrive`; bake their
//! project-local folders (scripts/setup.sh) into its rpath, as the root build.rs does
//! for `bench`, so `import mjdrive` needs no LD_LIBRARY_PATH.
use std::path::PathBuf;

fn main() {
    let root = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").expect("cargo sets CARGO_MANIFEST_DIR")).join("..");
    let mujoco = std::env::var("MUJOCO_DYNAMIC_LINK_DIR").map(PathBuf::from).unwrap_or_else(|_| root.join(".deps/mujoco/lib"));
    let libtorch = std::env::var("LIBTORCH").map(PathBuf::from).unwrap_or_else(|_| root.join(".deps/libtorch"));
    for dir in [mujoco, libtorch.join("lib")] {
        let dir = std::fs::canonicalize(&dir).unwrap_or(dir);
        println!("cargo:rustc-link-arg=-Wl,-rpath,{}", dir.display());
    }
    println!("cargo:rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    println!("cargo:rerun-if-env-changed=LIBTORCH");
}
