//! Towns: the file schema, the road network and its exact geometry, the map queries,
//! the street furniture, and the MJCF and bird-view picture made from them.
//!
//! `Town::load` is the one way in: it parses, validates and builds, and every failure
//! names the file and the field at fault.

pub mod draw;
pub mod geom;
pub mod map;
pub mod mjcf;
pub mod network;
pub mod props;
pub mod query;
pub mod spec;
pub mod textures;

use geom::Aabb;
use network::Network;
use props::Props;
use spec::TownSpec;
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum TownError {
    /// The cause is kept as text, not as an error source: callers print the source chain,
    /// and a source here would print it twice.
    #[error("{file}: cannot read: {msg}")]
    Io { file: String, msg: String },
    #[error("{file}:{line}:{col}: {msg}")]
    Parse { file: String, line: usize, col: usize, msg: String },
    #[error("{file}: {field}: {msg}")]
    Invalid { file: String, field: String, msg: String },
    #[error("unknown town '{name}': {path} does not exist (towns in {dir}: {known})")]
    Unknown { name: String, path: String, dir: String, known: String },
}

#[derive(Debug, Clone)]
pub struct Town {
    /// Short name: the file stem ("town1").
    pub name: String,
    /// Where it was loaded from (for messages and provenance).
    pub source: String,
    pub spec: TownSpec,
    pub network: Network,
    pub props: Props,
}

/// Summary figures (`bench town stats`).
#[derive(Debug, Clone, serde::Serialize)]
pub struct TownStats {
    pub name: String,
    pub road_km: f64,
    pub lane_km: f64,
    pub junctions: usize,
    pub t_junctions: usize,
    pub corners: usize,
    pub roads: usize,
    pub lanes: usize,
    pub traffic_lights: usize,
    pub buildings: usize,
    pub trees: usize,
    pub lamps: usize,
    /// Bins and hydrants.
    pub kerb_items: usize,
    /// Walls, fences or hedges between buildings.
    pub boundaries: usize,
    pub parked_cars: usize,
    pub geoms: usize,
}

/// The folder of the shipped town files: `MJDRIVE_TOWNS` if set, else `towns/` in the
/// crate this binary was built from.
pub fn towns_dir() -> PathBuf {
    std::env::var_os("MJDRIVE_TOWNS").map(PathBuf::from).unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("towns"))
}

impl Town {
    /// A town by name (`town1` -> `<towns_dir>/town1.toml`) or by path to a `.toml` file.
    pub fn resolve(name_or_path: &str) -> Result<Town, TownError> {
        let p = Path::new(name_or_path);
        if name_or_path.ends_with(".toml") || p.components().count() > 1 {
            return Town::load(p);
        }
        let dir = towns_dir();
        let path = dir.join(format!("{name_or_path}.toml"));
        if !path.exists() {
            let mut known: Vec<String> = std::fs::read_dir(&dir)
                .map(|rd| {
                    rd.filter_map(|e| e.ok())
                        .filter_map(|e| e.file_name().to_str().and_then(|s| s.strip_suffix(".toml")).map(str::to_string))
                        .collect()
                })
                .unwrap_or_default();
            known.sort();
            return Err(TownError::Unknown {
                name: name_or_path.to_string(),
                path: path.display().to_string(),
                dir: dir.display().to_string(),
                known: if known.is_empty() { "none".into() } else { known.join(", ") },
            });
        }
        Town::load(&path)
    }

    pub fn load(path: &Path) -> Result<Town, TownError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| TownError::Io { file: file.clone(), msg: e.to_string() })?;
        let name = path.file_stem().and_then(|s| s.to_str()).unwrap_or("town").to_string();
        Town::from_toml(&text, &name, &file)
    }

    /// Parses and builds a town from TOML text; `file` names it in errors.
    pub fn from_toml(text: &str, name: &str, file: &str) -> Result<Town, TownError> {
        let spec: TownSpec = toml::from_str(text).map_err(|e| {
            let (line, col) = e.span().map(|s| crate::store::line_col(text, s.start)).unwrap_or((0, 0));
            TownError::Parse { file: file.to_string(), line, col, msg: e.message().replace('\n', " ") }
        })?;
        let invalid = |fe: spec::FieldError| TownError::Invalid { file: file.to_string(), field: fe.field, msg: fe.msg };
        spec.validate().map_err(invalid)?;
        let network = Network::build(&spec).map_err(invalid)?;
        let props = Props::place(&spec, &network);
        Ok(Town { name: name.to_string(), source: file.to_string(), spec, network, props })
    }

    /// Everything the town covers: streets and furniture, plus a margin of open ground.
    pub fn bounds(&self) -> Aabb {
        let mut b = self.network.bounds;
        for bd in &self.props.buildings {
            b = b.union(bd.poly.aabb());
        }
        b.grow(30.0)
    }

    pub fn stats(&self) -> TownStats {
        let n = &self.network;
        TownStats {
            name: self.name.clone(),
            road_km: n.road_length() / 1000.0,
            lane_km: n.lane_length() / 1000.0,
            junctions: n.junctions.len(),
            t_junctions: n.t_junctions(),
            corners: n.corners(),
            roads: n.roads.len(),
            lanes: n.lanes.len(),
            traffic_lights: self.props.lights.len(),
            buildings: self.props.buildings.len(),
            trees: self.props.trees.len(),
            lamps: self.props.lamps.len(),
            kerb_items: self.props.kerb_items.len(),
            boundaries: self.props.boundaries.len(),
            parked_cars: self.props.parked.len(),
            geoms: self.mjcf_parts().geoms,
        }
    }
}
