//! Everything in the world besides the ego car: traffic lights, NPC vehicles and
//! pedestrians. Each is advanced by the world once per control step, before the physics,
//! from its own seeded RNG; the world then moves their (kinematic) bodies smoothly over
//! the physics substeps.

pub mod body;
pub mod lights;
pub mod vehicles;
pub mod walkers;

use crate::rng::Rng;
use crate::town::Town;
use crate::town::geom::Pose2;
use crate::town::geom::{V2, v2};
use crate::town::network::{LaneKind, Network};
pub use body::Body2;
pub use lights::{LightState, Lights};
use std::fmt::Write;
pub use vehicles::Npc;
pub use walkers::{WalkGraph, Walker};

/// How many vehicles and pedestrians (a world's capacity, or an episode's counts).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrafficCounts {
    pub vehicles: usize,
    pub pedestrians: usize,
}

impl TrafficCounts {
    pub const NONE: TrafficCounts = TrafficCounts { vehicles: 0, pedestrians: 0 };
}

pub struct Actors {
    pub capacity: TrafficCounts,
    pub lights: Lights,
    pub npcs: Vec<Npc>,
    pub walkers: Vec<Walker>,
    pub walk: WalkGraph,
    pub conflicts: Vec<Vec<usize>>,
    /// The town's parked cars, as bodies: obstacles for the NPCs and the expert alike.
    pub parked: Vec<Body2>,
}

/// Spawned cars keep this far apart (m), and this far from the ego's start.
pub const SPAWN_GAP: f64 = 12.0;
const SPAWN_EGO_GAP: f64 = 30.0;
const SPAWN_WALKER_EGO_GAP: f64 = 10.0;

/// Sidewalk (m of walk graph) per pedestrian at most: a crowd denser than this is not
/// a town's traffic, and its bodies only slow the model down.
pub const SIDEWALK_PER_PEDESTRIAN: f64 = 2.0;

/// What a town can hold: the cars that fit on its road lanes at the spawn gap (a
/// greedy packing along every lane, the most that `Actors::spawn`'s rule admits, since
/// packing a line greedily is optimal), and a pedestrian per
/// `SIDEWALK_PER_PEDESTRIAN` m of sidewalk. A world asked for more is refused before
/// its model is built.
pub fn town_capacity(town: &Town) -> TrafficCounts {
    let net = &town.network;
    let mut cars: Vec<V2> = vec![];
    for l in net.lanes.iter().filter(|l| matches!(l.kind, LaneKind::Road { .. }) && l.length > 10.0) {
        let (lo, hi) = (vehicles::NPC_HALF_LEN + 1.0, l.length - vehicles::NPC_HALF_LEN - 1.0);
        let mut s = lo;
        while s <= hi {
            let (p, _) = crate::town::geom::point_at(&l.pts, s);
            if cars.iter().all(|c| c.dist(p) >= SPAWN_GAP) {
                cars.push(p);
                s += SPAWN_GAP;
            } else {
                s += 1.0;
            }
        }
    }
    let sidewalk: f64 = WalkGraph::build(net).edges.iter().filter(|e| !e.crossing).map(|e| e.length).sum();
    TrafficCounts { vehicles: cars.len(), pedestrians: (sidewalk / SIDEWALK_PER_PEDESTRIAN) as usize }
}

impl Actors {
    pub fn new(town: &Town, capacity: TrafficCounts) -> Actors {
        let net = &town.network;
        let parked = town.props.parked.iter().map(|p| Body2::car(p.pos, p.yaw, 0.0)).collect();
        Actors {
            capacity,
            lights: Lights::new(town, 0),
            npcs: vec![],
            walkers: vec![],
            walk: WalkGraph::build(net),
            conflicts: vehicles::conflicts(net),
            parked,
        }
    }

    /// Places `counts` actors (at most the capacity) from `seed`, away from the ego
    /// start, and draws the light phases. Returns the counts actually placed.
    pub fn spawn(&mut self, town: &Town, seed: u64, counts: TrafficCounts, ego: Pose2) -> TrafficCounts {
        let net = &town.network;
        self.lights = Lights::new(town, seed);
        self.npcs.clear();
        self.walkers.clear();
        let ego = crate::town::geom::v2(ego.x, ego.y);
        let mut rng = Rng::new(seed, 0x73_7061_776e);
        let lanes: Vec<usize> =
            (0..net.lanes.len()).filter(|&l| matches!(net.lanes[l].kind, LaneKind::Road { .. }) && net.lanes[l].length > 10.0).collect();
        let want = counts.vehicles.min(self.capacity.vehicles);
        let mut tries = 0;
        while self.npcs.len() < want && tries < 5000 && !lanes.is_empty() {
            tries += 1;
            let lane = lanes[rng.below(lanes.len())];
            let s = rng.uniform(vehicles::NPC_HALF_LEN + 1.0, net.lanes[lane].length - vehicles::NPC_HALF_LEN - 1.0);
            let (p, _) = crate::town::geom::point_at(&net.lanes[lane].pts, s);
            if p.dist(ego) < SPAWN_EGO_GAP || self.npcs.iter().any(|n| n.body.pos.dist(p) < SPAWN_GAP) {
                continue;
            }
            let i = self.npcs.len() as u64;
            self.npcs.push(Npc::new(net, lane, s, seed, i));
        }
        let want = counts.pedestrians.min(self.capacity.pedestrians);
        let mut tries = 0;
        while self.walkers.len() < want && tries < 5000 && !self.walk.edges.is_empty() {
            tries += 1;
            let w = Walker::new(&self.walk, &mut rng, seed, self.walkers.len() as u64);
            if w.body.pos.dist(ego) < SPAWN_WALKER_EGO_GAP {
                continue;
            }
            self.walkers.push(w);
        }
        TrafficCounts { vehicles: self.npcs.len(), pedestrians: self.walkers.len() }
    }

    /// Staged scenes (tests, demos): a parked car at a lane position, if there is room.
    pub fn stage_parked_car(&mut self, net: &Network, lane: usize, s: f64) -> bool {
        if self.npcs.len() >= self.capacity.vehicles {
            return false;
        }
        let mut n = Npc::new(net, lane, s, 0, self.npcs.len() as u64);
        n.hit = true;
        self.npcs.push(n);
        true
    }

    /// Staged scenes: a pedestrian standing still at `pos`, if there is room.
    pub fn stage_standing_walker(&mut self, pos: V2, yaw: f64) -> bool {
        if self.walkers.len() >= self.capacity.pedestrians {
            return false;
        }
        self.walkers.push(Walker::standing(&self.walk, pos, yaw));
        true
    }

    /// Connectors that cars are on or have claimed: (car index, lane); the ego is car
    /// `npcs.len()`.
    pub fn taken(&self, net: &Network, ego_taken: &[usize]) -> Vec<(usize, usize)> {
        let mut t = Vec::new();
        for (i, n) in self.npcs.iter().enumerate() {
            if let Some(c) = n.on_connector(net) {
                t.push((i, c));
            }
            if let Some(c) = n.claim {
                t.push((i, c));
            }
        }
        t.extend(ego_taken.iter().map(|&c| (self.npcs.len(), c)));
        t
    }

    /// The rest of every crossing a walker is on.
    pub fn crossings(&self) -> Vec<(V2, V2)> {
        self.walkers.iter().filter_map(|w| w.crossing_rest(&self.walk)).collect()
    }

    /// Advances everything by `dt` seconds; `time` is the simulated time at the start
    /// of the step. `ego_taken`: the connectors the ego car is on or has claimed.
    pub fn step(&mut self, net: &Network, time: f64, ego: Body2, ego_taken: &[usize], dt: f64) {
        let mut cars: Vec<Body2> = self.npcs.iter().map(|n| n.body).collect();
        cars.push(ego);
        cars.extend_from_slice(&self.parked);
        let walkers: Vec<Body2> = self.walkers.iter().map(|w| w.body).collect();
        let crossings = self.crossings();
        let mut taken = self.taken(net, ego_taken);
        let scene = vehicles::Scene {
            net,
            lights: &self.lights,
            time,
            cars: &cars,
            walkers: &walkers,
            crossings: &crossings,
            conflicts: &self.conflicts,
        };
        for (i, n) in self.npcs.iter_mut().enumerate() {
            n.step(&scene, i, &mut taken, dt);
        }
        let mut cars: Vec<Body2> = self.npcs.iter().map(|n| n.body).collect();
        cars.push(ego);
        for w in &mut self.walkers {
            w.step(&self.walk, &cars, dt);
        }
    }
}

/// Body names of actor slot `i`.
pub fn npc_body(i: usize) -> String {
    format!("npc_{i}")
}
pub fn ped_body(i: usize) -> String {
    format!("ped_{i}")
}

/// Where unused actor bodies wait: under the ground, out of every camera's view.
pub const PARKED_Z: f64 = -30.0;

/// Shapes of the actors, in their body frame (x forward, z up): one mesh per look, so a
/// car or a walker is one or two draw calls (llvmpipe pays per draw call).
fn actor_meshes() -> String {
    use crate::town::geom::{ConvexPoly, V2};
    use crate::town::mjcf::{Mesh, car_mesh};
    let rect = |x: f64, y: f64, hx: f64, hy: f64| ConvexPoly::rect(v2(x, y), V2::from_angle(0.0), hx, hy);
    let (mut shell, mut wheels) = (Mesh::default(), Mesh::default());
    car_mesh(&mut shell, &mut wheels, v2(0.0, 0.0), V2::from_angle(0.0));
    let mut figure = Mesh::default();
    figure.prism(&rect(0.0, 0.0, 0.12, 0.18), 0.0, 0.88);
    figure.prism(&rect(0.0, 0.0, 0.14, 0.24), 0.88, 1.48);
    figure.prism(&rect(0.0, 0.0, 0.1, 0.1), 1.5, 1.74);
    let mut s = String::new();
    shell.write_asset(&mut s, "npc_shell");
    wheels.write_asset(&mut s, "npc_wheels");
    figure.write_asset(&mut s, "ped_figure");
    s
}

/// Mesh assets and mocap bodies for `capacity` actors (assets, worldbody). Colours come
/// from the slot index, so a model is the same for every episode; geom names carry the
/// segmentation class. Collision shapes are hidden (group 3); meshes are drawn.
pub fn actors_mjcf(capacity: TrafficCounts) -> (String, String) {
    use crate::town::mjcf::{CAR_BOXES, CAR_PAINT};
    const CLOTHES: [[f64; 3]; 6] =
        [[0.2, 0.2, 0.5], [0.5, 0.1, 0.1], [0.15, 0.15, 0.15], [0.6, 0.55, 0.4], [0.1, 0.4, 0.3], [0.7, 0.7, 0.7]];
    let rgb = |c: [f64; 3]| format!("{:.2} {:.2} {:.2} 1", c[0], c[1], c[2]);
    // Collide with the ego chassis (contype 3 conaffinity 2), never with the town.
    let col = "contype=\"2\" conaffinity=\"2\"";
    let vis = "contype=\"0\" conaffinity=\"0\"";
    let mut s = String::new();
    for i in 0..capacity.vehicles {
        let n = npc_body(i);
        let _ = writeln!(s, "    <body name=\"{n}\" mocap=\"true\" pos=\"{} 0 {PARKED_Z}\">", 6.0 * i as f64);
        for (part, (c, h)) in ["body", "cabin"].iter().zip(CAR_BOXES) {
            let _ = writeln!(
                s,
                "      <geom name=\"{n}_{part}\" type=\"box\" pos=\"{} {} {}\" size=\"{} {} {}\" group=\"3\" {col}/>",
                c[0], c[1], c[2], h[0], h[1], h[2]
            );
        }
        let _ = writeln!(
            s,
            "      <geom name=\"{n}_shell\" type=\"mesh\" mesh=\"npc_shell\" rgba=\"{}\" {vis}/>",
            rgb(CAR_PAINT[i % CAR_PAINT.len()])
        );
        let _ = writeln!(s, "      <geom name=\"{n}_wheels\" type=\"mesh\" mesh=\"npc_wheels\" rgba=\"0.05 0.05 0.05 1\" {vis}/>");
        s.push_str("    </body>\n");
    }
    for i in 0..capacity.pedestrians {
        let n = ped_body(i);
        let _ = writeln!(s, "    <body name=\"{n}\" mocap=\"true\" pos=\"{} 10 {PARKED_Z}\">", 2.0 * i as f64);
        let _ = writeln!(s, "      <geom name=\"{n}_body\" type=\"capsule\" fromto=\"0 0 0.45 0 0 1.3\" size=\"0.22\" group=\"3\" {col}/>");
        let _ = writeln!(
            s,
            "      <geom name=\"{n}_figure\" type=\"mesh\" mesh=\"ped_figure\" rgba=\"{}\" {vis}/>",
            rgb(CLOTHES[i % CLOTHES.len()])
        );
        s.push_str("    </body>\n");
    }
    let assets = if capacity.vehicles + capacity.pedestrians > 0 { actor_meshes() } else { String::new() };
    (assets, s)
}
