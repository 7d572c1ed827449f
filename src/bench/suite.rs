//! The benchmark suite definition (`configs/corl2017.toml`): tasks, conditions, traffic,
//! the time-budget rule, and for each town 25 fixed start/goal pairs per task.
//!
//! Pairs are generated once by `generate_pairs` (seeded, documented in the file) and
//! committed. Everything that decides a score is fingerprinted: each town's pair list
//! (`pairs_hash`), and the rest (`scoring_hash`: success radius, budget rule, tasks,
//! conditions with their towns and weathers, traffic per town, and the metric rules of
//! this build). Loading a file whose values do not match its fingerprints fails, so a
//! score can only change together with a new suite version.

use crate::actors::TrafficCounts;
use crate::plan::{self, LanePos, Route};
use crate::rng::Rng;
use crate::town::Town;
use crate::town::geom::v2;
use crate::town::network::{LaneKind, Network, NodeKind, Turn};
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, serde::Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Task {
    Straight,
    OneTurn,
    Navigation,
    NavigationDynamic,
}

impl Task {
    pub const ALL: [Task; 4] = [Task::Straight, Task::OneTurn, Task::Navigation, Task::NavigationDynamic];

    pub fn name(self) -> &'static str {
        match self {
            Task::Straight => "straight",
            Task::OneTurn => "one-turn",
            Task::Navigation => "navigation",
            Task::NavigationDynamic => "navigation-dynamic",
        }
    }

    pub fn parse(s: &str) -> Option<Task> {
        Task::ALL.into_iter().find(|t| t.name() == s)
    }

    /// The task whose pairs this one drives (the two navigation tasks share theirs).
    pub fn pair_task(self) -> Task {
        if self == Task::NavigationDynamic { Task::Navigation } else { self }
    }

    pub fn has_traffic(self) -> bool {
        self == Task::NavigationDynamic
    }
}

/// A start or goal as written in the suite file: x, y (m) and heading (degrees).
pub type PoseSpec = [f64; 3];

#[derive(Debug, Clone, PartialEq, serde::Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PairSpec {
    pub start: PoseSpec,
    pub goal: PoseSpec,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TownPairs {
    /// Fingerprint of the pair lists below (see `pairs_fingerprint`).
    pub pairs_hash: String,
    pub straight: Vec<PairSpec>,
    pub one_turn: Vec<PairSpec>,
    pub navigation: Vec<PairSpec>,
}

impl TownPairs {
    pub fn for_task(&self, t: Task) -> &[PairSpec] {
        match t.pair_task() {
            Task::Straight => &self.straight,
            Task::OneTurn => &self.one_turn,
            _ => &self.navigation,
        }
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConditionSpec {
    pub name: String,
    pub town: String,
    pub weathers: Vec<u32>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Suite {
    /// Changes whenever anything that affects results changes (pairs, rules).
    pub version: String,
    /// Fingerprint of every scoring value outside the pairs (see `scoring_fingerprint`).
    pub scoring_hash: String,
    pub success_radius: f64,
    /// Time budget: the route driven at this speed (km/h), plus this many seconds.
    pub budget_speed_kmh: f64,
    pub budget_extra_s: f64,
    pub tasks: Vec<Task>,
    pub conditions: Vec<ConditionSpec>,
    /// Traffic of the dynamic task, per town.
    pub traffic: BTreeMap<String, TrafficCounts>,
    pub towns: BTreeMap<String, TownPairs>,
    #[serde(skip)]
    pub source: PathBuf,
}

#[derive(Debug, thiserror::Error)]
pub enum SuiteError {
    #[error("{file}: {msg}")]
    Io { file: String, msg: String },
    #[error("{file}: {msg}")]
    Parse { file: String, msg: String },
    #[error("{file}: {field}: {msg}")]
    Invalid { file: String, field: String, msg: String },
    #[error("unknown condition '{name}' (known: {known}, all)")]
    UnknownCondition { name: String, known: String },
    #[error("unknown task '{name}' (known: straight, one-turn, navigation, navigation-dynamic)")]
    UnknownTask { name: String },
}

/// FNV-1a over the pairs' canonical text: stable across platforms and Rust versions.
pub fn pairs_fingerprint(p: &TownPairs) -> String {
    let mut text = String::new();
    for (name, list) in [("straight", &p.straight), ("one_turn", &p.one_turn), ("navigation", &p.navigation)] {
        text.push_str(&format!("{name}:"));
        for q in list {
            text.push_str(&format!("{:?}{:?};", q.start, q.goal));
        }
    }
    let h = crate::store::fnv(&text);
    format!("{h:016x}")
}

/// The values a score depends on, besides the pairs, as canonical text: the success
/// radius, the budget rule, the tasks, each condition's town and weathers, the traffic per
/// town, and the event rules of `bench::metrics` (thresholds and recount semantics).
pub fn scoring_text(s: &Suite) -> String {
    let mut t = format!("success_radius={:?};budget={:?}kmh+{:?}s;tasks=", s.success_radius, s.budget_speed_kmh, s.budget_extra_s);
    for task in &s.tasks {
        t.push_str(task.name());
        t.push(',');
    }
    t.push_str(";conditions=");
    for c in &s.conditions {
        t.push_str(&format!("{}@{}{:?},", c.name, c.town, c.weathers));
    }
    t.push_str(";traffic=");
    for (town, tc) in &s.traffic {
        t.push_str(&format!("{town}:{}v{}p,", tc.vehicles, tc.pedestrians));
    }
    t.push_str(";metrics=");
    t.push_str(&crate::episode::metrics::rules_text());
    t
}

pub fn scoring_fingerprint(s: &Suite) -> String {
    format!("{:016x}", crate::store::fnv(&scoring_text(s)))
}

impl Suite {
    /// One fingerprint over everything that scores: the scoring values and every town's
    /// pairs. Runs record it (`run.json`'s `suite_hash`); reports compare it.
    pub fn fingerprint(&self) -> String {
        let mut t = scoring_text(self);
        for (name, p) in &self.towns {
            t.push_str(&format!(";{name}:{}", pairs_fingerprint(p)));
        }
        format!("{:016x}", crate::store::fnv(&t))
    }
}

pub fn suites_dir() -> PathBuf {
    std::env::var_os("MJDRIVE_CONFIGS").map(PathBuf::from).unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("configs"))
}

impl Suite {
    /// A suite by name (`corl2017` is `configs/corl2017.toml`) or path.
    pub fn resolve(name_or_path: &str) -> Result<Suite, SuiteError> {
        let p = Path::new(name_or_path);
        let path = if p.extension().is_some() || p.components().count() > 1 {
            p.to_path_buf()
        } else {
            suites_dir().join(format!("{name_or_path}.toml"))
        };
        let file = path.display().to_string();
        let text = std::fs::read_to_string(&path).map_err(|e| SuiteError::Io { file: file.clone(), msg: e.to_string() })?;
        let mut s: Suite =
            toml::from_str(&text).map_err(|e| SuiteError::Parse { file: file.clone(), msg: crate::store::toml_error(&text, &e) })?;
        s.source = path;
        s.validate()?;
        Ok(s)
    }

    fn invalid(&self, field: impl Into<String>, msg: impl Into<String>) -> SuiteError {
        SuiteError::Invalid { file: self.source.display().to_string(), field: field.into(), msg: msg.into() }
    }

    fn validate(&self) -> Result<(), SuiteError> {
        if !(self.success_radius.is_finite() && self.success_radius > 0.0) {
            return Err(self.invalid("success_radius", format!("must be > 0, got {}", self.success_radius)));
        }
        if !(self.budget_speed_kmh.is_finite() && self.budget_speed_kmh > 0.0) {
            return Err(self.invalid("budget_speed_kmh", format!("must be > 0, got {}", self.budget_speed_kmh)));
        }
        if !(self.budget_extra_s.is_finite() && self.budget_extra_s >= 0.0) {
            return Err(self.invalid("budget_extra_s", format!("must be >= 0, got {}", self.budget_extra_s)));
        }
        for (i, c) in self.conditions.iter().enumerate() {
            if c.weathers.is_empty() {
                return Err(self.invalid(format!("conditions[{i}].weathers"), "is empty"));
            }
            for w in &c.weathers {
                crate::world::Weather::by_id(*w).map_err(|e| self.invalid(format!("conditions[{i}].weathers"), e.to_string()))?;
            }
            if !self.towns.contains_key(&c.town) {
                return Err(self.invalid(format!("conditions[{i}].town"), format!("no pairs for town '{}' in [towns]", c.town)));
            }
            if !self.traffic.contains_key(&c.town) {
                return Err(self.invalid(format!("conditions[{i}].town"), format!("no traffic for town '{}' in [traffic]", c.town)));
            }
        }
        let h = scoring_fingerprint(self);
        if h != self.scoring_hash {
            return Err(self.invalid(
                "scoring_hash",
                format!(
                    "the scoring values changed (fingerprint {h}, file says {}): one of success_radius, budget_speed_kmh, budget_extra_s, tasks, \
                        conditions (towns, weathers), traffic, or this build's metric rules; a changed score needs a new suite version and \
                        scoring_hash = \"{h}\"",
                    self.scoring_hash
                ),
            ));
        }
        for (name, p) in &self.towns {
            let h = pairs_fingerprint(p);
            if h != p.pairs_hash {
                return Err(self.invalid(
                    format!("towns.{name}.pairs_hash"),
                    format!(
                        "the pairs changed (fingerprint {h}, file says {}); changed pairs need a new suite version and hash",
                        p.pairs_hash
                    ),
                ));
            }
            for t in [Task::Straight, Task::OneTurn, Task::Navigation] {
                if p.for_task(t).is_empty() {
                    return Err(self.invalid(format!("towns.{name}.{}", t.name().replace('-', "_")), "has no pairs"));
                }
            }
        }
        Ok(())
    }

    pub fn condition(&self, name: &str) -> Result<&ConditionSpec, SuiteError> {
        self.conditions.iter().find(|c| c.name == name).ok_or_else(|| SuiteError::UnknownCondition {
            name: name.into(),
            known: self.conditions.iter().map(|c| c.name.as_str()).collect::<Vec<_>>().join(", "),
        })
    }

    /// The dynamic-task traffic of a town (protocol section 5: Town 1 20 cars and 50
    /// pedestrians, Town 2 15 and 50); towns the suite does not list get Town 1's.
    pub fn dynamic_traffic(&self, town: &str) -> TrafficCounts {
        self.traffic.get(town).or_else(|| self.traffic.get("town1")).copied().unwrap_or(TrafficCounts { vehicles: 20, pedestrians: 50 })
    }

    pub fn time_budget(&self, route_length: f64) -> f64 {
        route_length / (self.budget_speed_kmh / 3.6) + self.budget_extra_s
    }
}

/// Checks that every pair of every town routes and fits its task; one line per town.
pub fn check_pairs(s: &Suite) -> Result<Vec<String>, SuiteError> {
    let mut out = Vec::new();
    for (town, pairs) in &s.towns {
        let t = Town::resolve(town).map_err(|e| s.invalid(format!("towns.{town}"), e.to_string()))?;
        for task in [Task::Straight, Task::OneTurn, Task::Navigation] {
            for (i, p) in pairs.for_task(task).iter().enumerate() {
                let field = format!("towns.{town}.{} pair {i}", task.name().replace('-', "_"));
                let r = pair_route(&t.network, p).map_err(|e| s.invalid(field.clone(), e))?;
                if !fits(&t.network, task, &r) {
                    return Err(s.invalid(field, format!("does not fit its task ({:.0} m, turns {:?})", r.length, turns(&t.network, &r))));
                }
            }
        }
        out.push(format!(
            "{town}: {} straight, {} one-turn, {} navigation pairs fit their tasks",
            pairs.straight.len(),
            pairs.one_turn.len(),
            pairs.navigation.len()
        ));
    }
    Ok(out)
}

/// What a route does: its turn connectors, and how many of them are at T-junctions.
pub fn turns(net: &Network, r: &Route) -> (usize, usize) {
    let mut all = 0;
    let mut at_t = 0;
    for &l in &r.lanes {
        if let LaneKind::Connector { node, turn: Turn::Left | Turn::Right, .. } = net.lanes[l].kind {
            all += 1;
            if net.nodes[node].kind == NodeKind::TJunction {
                at_t += 1;
            }
        }
    }
    (all, at_t)
}

/// Whether a route fits a task's definition:
/// - straight: no turn at all (junctions crossed straight on), 50-250 m;
/// - one turn: exactly one turn, at a T-junction, 50-300 m;
/// - navigation: at least two T-junction turns, 250-1500 m.
pub fn fits(net: &Network, task: Task, r: &Route) -> bool {
    let (all, at_t) = turns(net, r);
    match task.pair_task() {
        Task::Straight => all == 0 && (50.0..=250.0).contains(&r.length),
        Task::OneTurn => all == 1 && at_t == 1 && (50.0..=300.0).contains(&r.length),
        _ => at_t >= 2 && (250.0..=1500.0).contains(&r.length),
    }
}

/// A pose spec back on the lane graph: the lane position it names (within 5 cm).
pub fn lane_pos(net: &Network, p: &PoseSpec) -> Option<LanePos> {
    let (lp, d) = plan::locate(net, v2(p[0], p[1]), p[2].to_radians())?;
    (d < 0.05).then_some(lp)
}

/// The route of a pair, or why it has none.
pub fn pair_route(net: &Network, p: &PairSpec) -> Result<Route, String> {
    let a = lane_pos(net, &p.start).ok_or_else(|| format!("start {:?} is not on a lane centreline", p.start))?;
    let b = lane_pos(net, &p.goal).ok_or_else(|| format!("goal {:?} is not on a lane centreline", p.goal))?;
    plan::route(net, a, b).map_err(|e| e.to_string())
}

fn pose_spec(net: &Network, lp: LanePos) -> PoseSpec {
    let p = lp.pose(net);
    let r = |x: f64, k: f64| (x * k).round() / k;
    [r(p.x, 100.0), r(p.y, 100.0), r(p.yaw.to_degrees(), 100.0)]
}

/// Two pairs drive the same episode route for scoring purposes: both starts and both
/// goals within 5 m.
pub fn near_pair(a: &PairSpec, b: &PairSpec) -> bool {
    let near = |p: [f64; 3], q: [f64; 3]| (p[0] - q[0]).hypot(p[1] - q[1]) < 5.0;
    near(a.start, b.start) && near(a.goal, b.goal)
}

/// The documented procedure that made the committed pairs: draw seeded random start and
/// goal positions on road lanes (5 m from lane ends), keep those whose route fits the
/// task and whose rounded poses locate back to the same route, until `n` per task. With
/// `avoid`, none near (`near_pair`) one of its pairs of the same task (validation pairs
/// kept apart from a benchmark's).
pub fn generate_pairs(town: &Town, seed: u64, n: usize, avoid: Option<&TownPairs>) -> TownPairs {
    let net = &town.network;
    let mut lists: Vec<Vec<PairSpec>> = vec![];
    for (k, task) in [Task::Straight, Task::OneTurn, Task::Navigation].into_iter().enumerate() {
        let mut rng = Rng::new(seed, k as u64);
        let mut out: Vec<PairSpec> = vec![];
        let mut tries = 0;
        while out.len() < n && tries < 200_000 {
            tries += 1;
            let a = plan::random_lane_pos(net, &mut rng, 5.0);
            let b = plan::random_lane_pos(net, &mut rng, 5.0);
            let Ok(r) = plan::route(net, a, b) else { continue };
            if !fits(net, task, &r) {
                continue;
            }
            let p = PairSpec { start: pose_spec(net, a), goal: pose_spec(net, b) };
            if avoid.is_some_and(|other| other.for_task(task).iter().any(|q| near_pair(q, &p))) {
                continue;
            }
            if out.contains(&p) || pair_route(net, &p).map(|q| q.lanes != r.lanes).unwrap_or(true) {
                continue;
            }
            out.push(p);
        }
        lists.push(out);
    }
    let mut p = TownPairs {
        pairs_hash: String::new(),
        navigation: lists.pop().unwrap_or_default(),
        one_turn: lists.pop().unwrap_or_default(),
        straight: lists.pop().unwrap_or_default(),
    };
    p.pairs_hash = pairs_fingerprint(&p);
    p
}

/// The `[towns.NAME]` TOML block of a pair set.
pub fn pairs_toml(name: &str, p: &TownPairs) -> String {
    let mut s = format!("[towns.{name}]\npairs_hash = \"{}\"\n", p.pairs_hash);
    for (key, list) in [("straight", &p.straight), ("one_turn", &p.one_turn), ("navigation", &p.navigation)] {
        s.push_str(&format!("{key} = [\n"));
        for q in list {
            s.push_str(&format!(
                "  {{ start = [{:?}, {:?}, {:?}], goal = [{:?}, {:?}, {:?}] }},\n",
                q.start[0], q.start[1], q.start[2], q.goal[0], q.goal[1], q.goal[2]
            ));
        }
        s.push_str("]\n");
    }
    s
}
