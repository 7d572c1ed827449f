//! The MuJoCo boundary: the version check and model compilation with errors that say
//! what failed instead of panicking inside the bindings.

use mujoco_rs::prelude::*;
use mujoco_rs::wrappers::mj_auxiliary::MjVfs;

/// The only MuJoCo release this crate is built and tested against.
pub const MUJOCO_VERSION: &str = "3.17.0";

#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("MuJoCo {found} is loaded but mjdrive needs exactly {MUJOCO_VERSION} (run scripts/setup.sh)")]
    Version { found: String },
    #[error("MuJoCo rejected the model {model}: {msg}")]
    Compile { model: String, msg: String },
}

/// Fails unless the loaded libmujoco is exactly `MUJOCO_VERSION`.
pub fn check_version() -> Result<(), SimError> {
    let found = mujoco_rs::mujoco_version();
    if found == MUJOCO_VERSION { Ok(()) } else { Err(SimError::Version { found: found.to_string() }) }
}

/// Compiles MJCF text; `what` names the model in errors.
pub fn compile(xml: &str, what: &str) -> Result<MjModel, SimError> {
    check_version()?;
    MjModel::from_xml_string(xml).map_err(|e| SimError::Compile { model: what.to_string(), msg: e.to_string().replace('\n', " ") })
}

/// Compiles MJCF text that `<include>`s or names other files (included MJCF, PNG
/// textures), given as (name, bytes) pairs served from a virtual file system.
pub fn compile_with_files(xml: &str, files: &[(&str, &[u8])], what: &str) -> Result<MjModel, SimError> {
    check_version()?;
    let err = |e: &dyn std::fmt::Display| SimError::Compile { model: what.to_string(), msg: e.to_string().replace('\n', " ") };
    let mut vfs = MjVfs::new();
    vfs.add_from_buffer("main.xml", xml.as_bytes()).map_err(|e| err(&e))?;
    for (name, bytes) in files {
        vfs.add_from_buffer(name, bytes).map_err(|e| err(&e))?;
    }
    MjModel::from_xml_vfs("main.xml", &vfs).map_err(|e| err(&e))
}
