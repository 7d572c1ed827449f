//! The one registry of drivers: a typed spec parsed once from the command line
//! (`expert`, `reference`, `torchscript:FILE`, `cil:DIR`) and used by `drive`, `run` and
//! `collect`, and the options every learned driver takes.

use super::Agent;
use std::path::PathBuf;

#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AgentSpec {
    /// The privileged autopilot.
    Expert,
    /// The deliberately imperfect reference driver (`agents::reference`).
    Reference,
    /// Any TorchScript module with the documented signature (`agents::torchscript`).
    TorchScript(PathBuf),
    /// A model folder of `bench train` (`agents::cil`), and for an estimated-depth
    /// model the depth model to use instead of the one it was trained with.
    Cil(PathBuf, Option<crate::learn::depth::DepthSource>),
}

/// Joins a `cil:` driver and its depth model in the spec's text form (results record
/// the driver as this text).
const DEPTH_SEP: &str = "+depth=";

#[derive(Debug, thiserror::Error)]
pub enum AgentSpecError {
    #[error("unknown agent '{0}' (known: expert, reference, torchscript:FILE, cil:DIR)")]
    Unknown(String),
    #[error("agent '{0}': the path is missing (torchscript:FILE, cil:DIR)")]
    NoPath(String),
    #[error("{0}")]
    Load(String),
}

/// Where and how learned drivers run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct AgentOptions {
    pub device: Device,
    /// Torch intra-op threads per worker (each worker also renders; 1 keeps them from
    /// fighting over the cores).
    pub torch_threads: usize,
}

impl Default for AgentOptions {
    fn default() -> Self {
        AgentOptions { device: Device::Cpu, torch_threads: 1 }
    }
}

/// `--device`: cpu, cuda (the first GPU; needs a CUDA libtorch), or auto (cuda when
/// available).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Device {
    Cpu,
    Cuda,
    Auto,
}

impl Device {
    pub fn tch(self) -> tch::Device {
        match self {
            Device::Cpu => tch::Device::Cpu,
            Device::Cuda => tch::Device::Cuda(0),
            Device::Auto => tch::Device::cuda_if_available(),
        }
    }
}

impl std::str::FromStr for AgentSpec {
    type Err = AgentSpecError;
    fn from_str(s: &str) -> Result<AgentSpec, AgentSpecError> {
        match s {
            "expert" => Ok(AgentSpec::Expert),
            "reference" => Ok(AgentSpec::Reference),
            _ => match s.split_once(':') {
                Some(("torchscript" | "cil", "")) => Err(AgentSpecError::NoPath(s.into())),
                Some(("torchscript", p)) => Ok(AgentSpec::TorchScript(PathBuf::from(p))),
                Some(("cil", p)) => match p.split_once(DEPTH_SEP) {
                    Some((dir, depth)) => Ok(AgentSpec::Cil(PathBuf::from(dir), Some(depth.parse().map_err(|e: String| AgentSpecError::Load(format!("agent '{s}': {e}")))?))),
                    None => Ok(AgentSpec::Cil(PathBuf::from(p), None)),
                },
                _ => Err(AgentSpecError::Unknown(s.into())),
            },
        }
    }
}

impl std::fmt::Display for AgentSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            AgentSpec::Expert => write!(f, "expert"),
            AgentSpec::Reference => write!(f, "reference"),
            AgentSpec::TorchScript(p) => write!(f, "torchscript:{}", p.display()),
            AgentSpec::Cil(p, None) => write!(f, "cil:{}", p.display()),
            AgentSpec::Cil(p, Some(d)) => write!(f, "cil:{}{DEPTH_SEP}{d}", p.display()),
        }
    }
}

impl AgentSpec {
    /// Builds the driver (once per worker: learned drivers load their model here).
    pub fn build(&self, opts: &AgentOptions) -> Result<Box<dyn Agent>, AgentSpecError> {
        Ok(match self {
            AgentSpec::Expert => Box::new(super::expert::Expert::new()),
            AgentSpec::Reference => Box::new(super::reference::Reference::new()),
            AgentSpec::TorchScript(p) => Box::new(super::torchscript::TorchScriptAgent::load(p, opts).map_err(|e| AgentSpecError::Load(e.to_string()))?),
            AgentSpec::Cil(p, d) => Box::new(super::cil::CilAgent::load(p, d.as_ref(), opts).map_err(|e| AgentSpecError::Load(e.to_string()))?),
        })
    }

    pub fn is_learned(&self) -> bool {
        matches!(self, AgentSpec::TorchScript(_) | AgentSpec::Cil(..))
    }

    /// The spec with `--depth-model` applied: only a `cil:` driver takes one (whether
    /// its model estimates depth is checked when it loads).
    pub fn with_depth_model(self, depth: Option<crate::learn::depth::DepthSource>) -> Result<AgentSpec, AgentSpecError> {
        match (self, depth) {
            (s, None) => Ok(s),
            (AgentSpec::Cil(p, _), Some(d)) => Ok(AgentSpec::Cil(p, Some(d))),
            (s, Some(_)) => Err(AgentSpecError::Load(format!("--depth-model: agent '{s}' takes none (a cil: driver of an est-d or est-ef model does)"))),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn specs_parse_once_and_print_back() {
        for s in ["expert", "reference", "torchscript:models/m.pt", "cil:models/ef", "cil:models/est-ef+depth=torchscript:their.pt", "cil:models/est-d+depth=models/depth"] {
            assert_eq!(s.parse::<AgentSpec>().unwrap().to_string(), s);
        }
        assert!("cil".parse::<AgentSpec>().unwrap_err().to_string().contains("unknown agent 'cil'"));
        assert!("torchscript:".parse::<AgentSpec>().unwrap_err().to_string().contains("path is missing"));
    }
}
