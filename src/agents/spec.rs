//! The one registry of drivers: a typed spec parsed once from the command line
//! (`expert`, `reference`, `torchscript:FILE`, `cil:DIR`) and used by `drive`, `run` and
//! `collect`, and the options every learned driver takes.

use super::Agent;
pub use super::{AgentOptions, Device};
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
    /// A model folder of `bench train` (`agents::cil`); for an estimated-depth model,
    /// the depth model to use instead of the one it was trained with; and whether the
    /// released agent's `avoid_stopping` rule drives too (`learn::net::avoid_stopping`).
    Cil { dir: PathBuf, depth: Option<crate::learn::depth::DepthSource>, avoid_stopping: bool },
}

/// Joins a `cil:` driver and its depth model in the spec's text form (results record
/// the driver as this text): `cil:DIR[+avoid-stopping][+depth=SOURCE]`.
const DEPTH_SEP: &str = "+depth=";
const AVOID_STOPPING: &str = "+avoid-stopping";

#[derive(Debug, thiserror::Error)]
pub enum AgentSpecError {
    #[error("unknown agent '{0}' (known: expert, reference, torchscript:FILE, cil:DIR)")]
    Unknown(String),
    #[error("agent '{0}': the path is missing (torchscript:FILE, cil:DIR)")]
    NoPath(String),
    #[error("{0}")]
    Load(String),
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
                Some(("cil", p)) => {
                    let (head, depth) = match p.split_once(DEPTH_SEP) {
                        Some((head, d)) => (head, Some(d.parse().map_err(|e: String| AgentSpecError::Load(format!("agent '{s}': {e}")))?)),
                        None => (p, None),
                    };
                    let (dir, avoid_stopping) = head.strip_suffix(AVOID_STOPPING).map_or((head, false), |d| (d, true));
                    if dir.is_empty() {
                        return Err(AgentSpecError::NoPath(s.into()));
                    }
                    Ok(AgentSpec::Cil { dir: PathBuf::from(dir), depth, avoid_stopping })
                }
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
            AgentSpec::Cil { dir, depth, avoid_stopping } => {
                write!(f, "cil:{}{}", dir.display(), if *avoid_stopping { AVOID_STOPPING } else { "" })?;
                match depth {
                    Some(d) => write!(f, "{DEPTH_SEP}{d}"),
                    None => Ok(()),
                }
            }
        }
    }
}

impl AgentSpec {
    /// Builds the driver (once per worker: learned drivers load their model here).
    pub fn build(&self, opts: &AgentOptions) -> Result<Box<dyn Agent>, AgentSpecError> {
        Ok(match self {
            AgentSpec::Expert => Box::new(super::expert::Expert::new()),
            AgentSpec::Reference => Box::new(super::reference::Reference::new()),
            AgentSpec::TorchScript(p) => {
                Box::new(super::torchscript::TorchScriptAgent::load(p, opts).map_err(|e| AgentSpecError::Load(e.to_string()))?)
            }
            AgentSpec::Cil { dir, depth, avoid_stopping } => Box::new(
                super::cil::CilAgent::load(self.to_string(), dir, depth.as_ref(), *avoid_stopping, opts)
                    .map_err(|e| AgentSpecError::Load(e.to_string()))?,
            ),
        })
    }

    pub fn is_learned(&self) -> bool {
        matches!(self, AgentSpec::TorchScript(_) | AgentSpec::Cil { .. })
    }

    /// The spec with `--depth-model` applied: only a `cil:` driver takes one (whether
    /// its model estimates depth is checked when it loads).
    pub fn with_depth_model(self, depth: Option<crate::learn::depth::DepthSource>) -> Result<AgentSpec, AgentSpecError> {
        match (self, depth) {
            (s, None) => Ok(s),
            (AgentSpec::Cil { dir, avoid_stopping, .. }, Some(d)) => Ok(AgentSpec::Cil { dir, depth: Some(d), avoid_stopping }),
            (s, Some(_)) => {
                Err(AgentSpecError::Load(format!("--depth-model: agent '{s}' takes none (a cil: driver of an est-d or est-ef model does)")))
            }
        }
    }

    /// The spec with `--avoid-stopping` applied: only a `cil:` driver has the speed
    /// branch the rule reads (a TorchScript module returns its action alone).
    pub fn with_avoid_stopping(self, on: bool) -> Result<AgentSpec, AgentSpecError> {
        match (self, on) {
            (s, false) => Ok(s),
            (AgentSpec::Cil { dir, depth, .. }, true) => Ok(AgentSpec::Cil { dir, depth, avoid_stopping: true }),
            (s, true) => {
                Err(AgentSpecError::Load(format!("--avoid-stopping: agent '{s}' has no speed branch to read (a cil: driver has)")))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn specs_parse_once_and_print_back() {
        for s in [
            "expert",
            "reference",
            "torchscript:models/m.pt",
            "cil:models/ef",
            "cil:models/est-ef+depth=torchscript:their.pt",
            "cil:models/est-d+depth=models/depth",
            "cil:models/ef+avoid-stopping",
            "cil:models/est-d+avoid-stopping+depth=models/depth",
        ] {
            assert_eq!(s.parse::<AgentSpec>().unwrap().to_string(), s);
        }
        let AgentSpec::Cil { dir, avoid_stopping, .. } = "cil:models/ef+avoid-stopping".parse().unwrap() else { panic!("not cil") };
        assert_eq!((dir, avoid_stopping), (PathBuf::from("models/ef"), true));
        assert!("cil:+avoid-stopping".parse::<AgentSpec>().unwrap_err().to_string().contains("path is missing"));
        assert!(AgentSpec::TorchScript("m.pt".into()).with_avoid_stopping(true).unwrap_err().to_string().contains("no speed branch"));
        assert!("cil".parse::<AgentSpec>().unwrap_err().to_string().contains("unknown agent 'cil'"));
        assert!("torchscript:".parse::<AgentSpec>().unwrap_err().to_string().contains("path is missing"));
    }
}
