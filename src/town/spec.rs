//! The town file schema (`towns/*.toml`). Parsing rejects unknown keys; `validate` rejects
//! values that parse but cannot make a town. Geometry-level checks (dead ends, crossings,
//! roads too short for their junctions) live in `network`, which owns the geometry.

use serde::Deserialize;

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TownSpec {
    /// Human-readable name ("Town 1").
    pub name: String,
    /// Seed for the procedural furniture (building sizes, trees). Roads are not random.
    pub seed: u64,
    pub road: RoadSpec,
    pub nodes: Vec<NodeSpec>,
    pub roads: Vec<RoadEdgeSpec>,
    pub style: StyleSpec,
    #[serde(default)]
    pub lights: LightsSpec,
    /// Street lamps, kerbside bins and hydrants, boundary walls and parked cars; a town
    /// without the table has none.
    pub furniture: Option<FurnitureSpec>,
}

/// Cross-section of every road of the town.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RoadSpec {
    /// Width of one driving lane (m). Lane centrelines sit lane_width / 2 off the road centre.
    pub lane_width: f64,
    /// Kerb-to-kerb width (m); at least two lanes.
    pub road_width: f64,
    pub sidewalk_width: f64,
    pub curb_height: f64,
    /// Radius of the road centreline through a corner (a node with two perpendicular roads).
    pub corner_radius: f64,
    /// Radius of the kerb fillets at the corners of a T-junction.
    pub junction_radius: f64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NodeSpec {
    pub id: String,
    pub x: f64,
    pub y: f64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RoadEdgeSpec {
    pub from: String,
    pub to: String,
}

/// RGB in 0..1.
pub type Rgb = [f64; 3];

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StyleSpec {
    pub ground: Rgb,
    pub road: Rgb,
    pub sidewalk: Rgb,
    pub curb: Rgb,
    pub centre_line: Rgb,
    pub edge_line: Rgb,
    pub facades: Vec<FacadeSpec>,
    /// Building footprint along the street, depth, and height ranges (m).
    pub building_width: [f64; 2],
    pub building_depth: [f64; 2],
    pub building_height: [f64; 2],
    /// Gap between sidewalk and facade (m).
    pub setback: f64,
    /// Probability that a gap between buildings holds vegetation instead of nothing.
    pub vegetation_density: f64,
    pub vegetation: VegetationSpec,
}

/// A facade material: MuJoCo builtin 2D texture drawn over the building walls.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FacadeSpec {
    /// "checker" (rows of windows) or "flat" (plain wall with edge marks).
    pub pattern: FacadePattern,
    pub wall: Rgb,
    pub window: Rgb,
    /// Texture repeats per metre of wall.
    pub repeat: f64,
}

#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum FacadePattern {
    Checker,
    Flat,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VegetationSpec {
    /// "round" broadleaf trees or "conifer" (tall narrow crowns).
    pub kind: TreeKind,
    pub trunk: Rgb,
    pub foliage: Rgb,
    pub height: [f64; 2],
    /// Share of vegetation that is low bushes rather than trees.
    pub bush_share: f64,
}

#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum TreeKind {
    Round,
    Conifer,
}

/// Where traffic lights go: one per approach of every T-junction when enabled.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LightsSpec {
    pub enabled: bool,
    /// Pole height (m).
    pub pole_height: f64,
    /// Distance of the pole before the junction zone, along the approach (m).
    pub setback: f64,
    /// Signal cycle (s): each junction gives green to its through road, then to its
    /// stem; each green is followed by yellow, then all-red clearance.
    #[serde(default = "default_green")]
    pub green: f64,
    #[serde(default = "default_yellow")]
    pub yellow: f64,
    #[serde(default = "default_all_red")]
    pub all_red: f64,
}

fn default_green() -> f64 {
    10.0
}
fn default_yellow() -> f64 {
    3.0
}
fn default_all_red() -> f64 {
    2.0
}

impl Default for LightsSpec {
    fn default() -> Self {
        LightsSpec {
            enabled: true,
            pole_height: 4.0,
            setback: 1.0,
            green: default_green(),
            yellow: default_yellow(),
            all_red: default_all_red(),
        }
    }
}

/// Street furniture along the sidewalks, all placed from the town's seed.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FurnitureSpec {
    /// Distance between street lamps along each side of a street (m); the two sides are
    /// staggered by half of it.
    pub lamp_spacing: f64,
    pub lamp_height: f64,
    pub lamp: Rgb,
    /// Bins and fire hydrants at the kerb, per 100 m of sidewalk.
    pub kerb_items: f64,
    /// What closes some gaps between buildings, at their front line.
    pub boundary: BoundaryKind,
    pub boundary_height: f64,
    pub boundary_colour: Rgb,
    /// Share of the gaps between buildings that get a boundary (those without a tree).
    pub boundary_share: f64,
    /// Streets with a row of parked cars on a paved strip between the sidewalk and the
    /// buildings of one side.
    #[serde(default)]
    pub parking: Vec<ParkingSpec>,
}

#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum BoundaryKind {
    Wall,
    Fence,
    Hedge,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ParkingSpec {
    /// The road, by its two node ids, as in `roads`.
    pub from: String,
    pub to: String,
    /// Which side, looking from `from` to `to`.
    pub side: Side,
    /// Share of the bays that hold a car.
    pub occupancy: f64,
}

#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum Side {
    Left,
    Right,
}

/// A value check that failed: the dotted path of the field and what is wrong with it.
#[derive(Debug, Clone, PartialEq)]
pub struct FieldError {
    pub field: String,
    pub msg: String,
}

fn fe(field: impl Into<String>, msg: impl Into<String>) -> FieldError {
    FieldError { field: field.into(), msg: msg.into() }
}

fn positive(field: &str, v: f64) -> Result<(), FieldError> {
    if v.is_finite() && v > 0.0 { Ok(()) } else { Err(fe(field, format!("must be a positive number, got {v}"))) }
}

fn range(field: &str, r: [f64; 2]) -> Result<(), FieldError> {
    if r[0].is_finite() && r[1].is_finite() && r[0] > 0.0 && r[0] <= r[1] {
        Ok(())
    } else {
        Err(fe(field, format!("must be [min, max] with 0 < min <= max, got [{}, {}]", r[0], r[1])))
    }
}

fn unit(field: &str, v: f64) -> Result<(), FieldError> {
    if (0.0..=1.0).contains(&v) { Ok(()) } else { Err(fe(field, format!("must be in [0, 1], got {v}"))) }
}

fn rgb(field: &str, c: Rgb) -> Result<(), FieldError> {
    if c.iter().all(|v| (0.0..=1.0).contains(v)) {
        Ok(())
    } else {
        Err(fe(field, format!("colour components must be in [0, 1], got {c:?}")))
    }
}

impl TownSpec {
    /// Checks every value that is wrong on its own or against the road cross-section.
    pub fn validate(&self) -> Result<(), FieldError> {
        let r = &self.road;
        positive("road.lane_width", r.lane_width)?;
        positive("road.road_width", r.road_width)?;
        positive("road.sidewalk_width", r.sidewalk_width)?;
        positive("road.curb_height", r.curb_height)?;
        positive("road.corner_radius", r.corner_radius)?;
        positive("road.junction_radius", r.junction_radius)?;
        if 2.0 * r.lane_width > r.road_width + 1e-9 {
            return Err(fe(
                "road.lane_width",
                format!("two {} m lanes are wider than the {} m road (road.road_width)", r.lane_width, r.road_width),
            ));
        }
        if r.curb_height > 0.5 {
            return Err(fe("road.curb_height", format!("{} m is not a curb (at most 0.5 m)", r.curb_height)));
        }
        let hw = r.road_width / 2.0;
        if r.corner_radius < hw + r.sidewalk_width {
            return Err(fe(
                "road.corner_radius",
                format!(
                    "{} m is tighter than half the road plus the sidewalk ({} m): the inner sidewalk would fold",
                    r.corner_radius,
                    hw + r.sidewalk_width
                ),
            ));
        }
        if r.junction_radius < r.sidewalk_width {
            return Err(fe(
                "road.junction_radius",
                format!("{} m is smaller than the sidewalk width ({} m)", r.junction_radius, r.sidewalk_width),
            ));
        }
        if self.nodes.is_empty() {
            return Err(fe("nodes", "the town has no nodes"));
        }
        if self.roads.is_empty() {
            return Err(fe("roads", "the town has no roads"));
        }
        for (i, n) in self.nodes.iter().enumerate() {
            if !(n.x.is_finite() && n.y.is_finite()) {
                return Err(fe(format!("nodes[{i}]"), format!("node '{}' has a non-finite position", n.id)));
            }
            if let Some(j) = self.nodes[..i].iter().position(|m| m.id == n.id) {
                return Err(fe(format!("nodes[{i}].id"), format!("'{}' is already the id of nodes[{j}]", n.id)));
            }
        }
        let s = &self.style;
        for (name, c) in [
            ("style.ground", s.ground),
            ("style.road", s.road),
            ("style.sidewalk", s.sidewalk),
            ("style.curb", s.curb),
            ("style.centre_line", s.centre_line),
            ("style.edge_line", s.edge_line),
            ("style.vegetation.trunk", s.vegetation.trunk),
            ("style.vegetation.foliage", s.vegetation.foliage),
        ] {
            rgb(name, c)?;
        }
        if s.facades.is_empty() {
            return Err(fe("style.facades", "at least one facade is needed"));
        }
        for (i, f) in s.facades.iter().enumerate() {
            rgb(&format!("style.facades[{i}].wall"), f.wall)?;
            rgb(&format!("style.facades[{i}].window"), f.window)?;
            positive(&format!("style.facades[{i}].repeat"), f.repeat)?;
        }
        range("style.building_width", s.building_width)?;
        range("style.building_depth", s.building_depth)?;
        range("style.building_height", s.building_height)?;
        range("style.vegetation.height", s.vegetation.height)?;
        if !(s.setback.is_finite() && s.setback >= 0.0) {
            return Err(fe("style.setback", format!("must be >= 0, got {}", s.setback)));
        }
        unit("style.vegetation_density", s.vegetation_density)?;
        unit("style.vegetation.bush_share", s.vegetation.bush_share)?;
        if self.lights.enabled {
            positive("lights.pole_height", self.lights.pole_height)?;
            positive("lights.green", self.lights.green)?;
            positive("lights.yellow", self.lights.yellow)?;
            if !(self.lights.all_red.is_finite() && self.lights.all_red >= 0.0) {
                return Err(fe("lights.all_red", format!("must be >= 0, got {}", self.lights.all_red)));
            }
            if !(self.lights.setback.is_finite() && self.lights.setback >= 0.0) {
                return Err(fe("lights.setback", format!("must be >= 0, got {}", self.lights.setback)));
            }
        }
        if let Some(fu) = &self.furniture {
            positive("furniture.lamp_spacing", fu.lamp_spacing)?;
            positive("furniture.lamp_height", fu.lamp_height)?;
            positive("furniture.boundary_height", fu.boundary_height)?;
            rgb("furniture.lamp", fu.lamp)?;
            rgb("furniture.boundary_colour", fu.boundary_colour)?;
            unit("furniture.boundary_share", fu.boundary_share)?;
            if !(fu.kerb_items.is_finite() && fu.kerb_items >= 0.0) {
                return Err(fe("furniture.kerb_items", format!("must be >= 0, got {}", fu.kerb_items)));
            }
            for (i, p) in fu.parking.iter().enumerate() {
                unit(&format!("furniture.parking[{i}].occupancy"), p.occupancy)?;
                let joins = |r: &RoadEdgeSpec| (r.from == p.from && r.to == p.to) || (r.from == p.to && r.to == p.from);
                if !self.roads.iter().any(joins) {
                    return Err(fe(format!("furniture.parking[{i}]"), format!("no road joins '{}' and '{}'", p.from, p.to)));
                }
            }
        }
        Ok(())
    }
}
