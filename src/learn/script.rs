//! TorchScript files, for the drivers and the depth estimator alike: a torch error in
//! one line, and the JSON config a module carries (a sidecar file or a method).

use crate::sensors::rig::ImageKinds;
use std::path::{Path, PathBuf};
use tch::CModule;

/// A torch error in one line: its first line (the rest is a C++ backtrace), and, when
/// the TorchScript interpreter reports an exception raised inside the module, the
/// module's own message ("RuntimeError: ..."), which comes after the script's traceback.
pub(crate) fn torch_msg(e: &tch::TchError) -> String {
    one_line_torch(&e.to_string())
}

fn one_line_torch(text: &str) -> String {
    let lines: Vec<&str> = text.lines().map(str::trim).filter(|l| !l.is_empty()).collect();
    let first = lines.first().copied().unwrap_or("unknown torch error");
    let raised =
        |l: &&&str| l.split_once(": ").is_some_and(|(k, _)| !k.contains(' ') && (k.ends_with("Error") || k.ends_with("Exception")));
    match lines.iter().skip(1).rev().find(raised) {
        Some(own) if text.contains("TorchScript interpreter") => format!("{first} {own}"),
        _ => first.to_string(),
    }
}

/// The JSON config of a TorchScript file: its sidecar (`model.pt` -> `model.json`), else
/// what a method `mjdrive_config() -> str` returns, else `default`. Errors name the file
/// at fault; `what` names the kind of config in them.
pub(crate) fn module_config<T: serde::de::DeserializeOwned>(
    path: &Path,
    module: &CModule,
    default: T,
    what: &str,
) -> Result<T, (PathBuf, String)> {
    let sidecar = path.with_extension("json");
    if sidecar.exists() {
        let text = std::fs::read_to_string(&sidecar).map_err(|e| (sidecar.clone(), e.to_string()))?;
        return serde_json::from_str(&text).map_err(|e| (sidecar.clone(), format!("not a {what}: {e}")));
    }
    match module.method_is::<tch::IValue>("mjdrive_config", &[]) {
        Ok(tch::IValue::String(s)) => serde_json::from_str(&s).map_err(|e| (path.to_path_buf(), format!("mjdrive_config(): {e}"))),
        Ok(_) => Err((path.to_path_buf(), "mjdrive_config() must return a JSON string".into())),
        Err(_) => Ok(default),
    }
}

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TsConfig {
    /// Channels, in order: rgb, active_depth, depth, seg.
    #[serde(default = "default_images")]
    pub images: Vec<String>,
    /// "uint8" or "float32".
    #[serde(default = "default_dtype")]
    pub dtype: String,
}

fn default_images() -> Vec<String> {
    vec!["rgb".into()]
}

fn default_dtype() -> String {
    "uint8".into()
}

impl Default for TsConfig {
    fn default() -> Self {
        TsConfig { images: default_images(), dtype: default_dtype() }
    }
}

impl TsConfig {
    pub fn channels(&self) -> i64 {
        self.images.iter().map(|k| if k == "rgb" { 3 } else { 1 }).sum()
    }

    pub fn kinds(&self) -> Result<ImageKinds, String> {
        if self.images.is_empty() {
            return Err("images: lists no image".into());
        }
        let k = ImageKinds::parse(&self.images.join(",")).map_err(|e| format!("images: {e}"))?;
        match self.dtype.as_str() {
            "uint8" if k.depth => Err("dtype uint8 cannot carry depth in metres: use float32 or active_depth".into()),
            "uint8" | "float32" => Ok(k),
            d => Err(format!("dtype: '{d}' is not uint8 or float32")),
        }
    }
}

#[cfg(test)]
mod msg_tests {
    #[test]
    fn a_torchscript_modules_own_exception_message_is_kept_in_the_one_line_error() {
        let text = "The following operation failed in the TorchScript interpreter.\nTraceback of TorchScript (most recent call last):\n  File \
            \"x.py\", line 3, in forward\n    raise RuntimeError(\"weights missing\")\nRuntimeError: weights missing\n";
        let m = super::one_line_torch(text);
        assert_eq!(m, "The following operation failed in the TorchScript interpreter. RuntimeError: weights missing");
        assert_eq!(super::one_line_torch("shape mismatch\n  frame #0: c10::Error"), "shape mismatch");
    }
}
