//! Bakes the project-local library folders (filled by scripts/setup.sh) into the rpath of
//! every binary and test, so `bench` runs with no LD_LIBRARY_PATH.
use std::path::PathBuf;

fn main() {
    let root = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").expect("cargo sets CARGO_MANIFEST_DIR"));
    let mujoco_lib = std::env::var("MUJOCO_DYNAMIC_LINK_DIR").map(PathBuf::from).unwrap_or_else(|_| root.join(".deps/mujoco/lib"));
    if !mujoco_lib.join("libmujoco.so").exists() {
        panic!("MuJoCo 3.17.0 not found in {}: run scripts/setup.sh first", mujoco_lib.display());
    }
    println!("cargo:rustc-link-arg=-Wl,-rpath,{}", mujoco_lib.display());
    // libtorch for tch (scripts/setup.sh), or a user's own LIBTORCH (a CUDA build, say).
    let libtorch = std::env::var("LIBTORCH").map(PathBuf::from).unwrap_or_else(|_| root.join(".deps/libtorch"));
    if !libtorch.join("lib").exists() {
        panic!("libtorch not found in {}: run scripts/setup.sh first, or point LIBTORCH at a libtorch 2.15.0", libtorch.display());
    }
    println!("cargo:rustc-link-arg=-Wl,-rpath,{}", libtorch.join("lib").display());
    let torch_version = std::fs::read_to_string(libtorch.join("build-version"))
        .map(|v| v.trim().to_string())
        .unwrap_or_else(|_| "unknown (no build-version file)".into());
    println!("cargo:rustc-env=MJDRIVE_LIBTORCH_VERSION={torch_version}");
    println!("cargo:rerun-if-changed={}", libtorch.join("build-version").display());
    // Provenance: the git revision the binary was built from ("-dirty" with local edits).
    let git = |args: &[&str]| {
        std::process::Command::new("git")
            .args(args)
            .current_dir(&root)
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
    };
    let rev = git(&["rev-parse", "HEAD"]).unwrap_or_else(|| "unknown".into());
    let dirty = git(&["status", "--porcelain", "--untracked-files=no"]).is_some_and(|s| !s.is_empty());
    println!("cargo:rustc-env=MJDRIVE_GIT_REV={rev}{}", if dirty { "-dirty" } else { "" });
    for f in [".git/HEAD", ".git/index"] {
        if root.join(f).exists() {
            println!("cargo:rerun-if-changed={}", root.join(f).display());
        }
    }
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    println!("cargo:rerun-if-env-changed=LIBTORCH");
}
