//! The expert's quality bar (issue 4): seeded random routes with full traffic; the
//! expert must reach the goal in time with no sidewalk or opposite-lane events and no
//! collision it caused. Episodes are independent, so they run on worker threads (one
//! world each); results come back in route order whatever the number of workers.

use super::episode::{self, EpisodeResult, EpisodeSpec};
use super::metrics::{EventCounts, km_driven, moving_collisions};
use crate::actors::TrafficCounts;
use crate::agents::expert::Expert;
use crate::town::Town;
use crate::world::{Weather, World, WorldError};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};

/// Shortest random route the bar drives (m).
pub const MIN_ROUTE: f64 = 100.0;

#[derive(Debug, Clone, serde::Serialize)]
pub struct BarEpisode {
    pub route: u64,
    pub result: EpisodeResult,
    pub km: f64,
    pub events: EventCounts,
    /// Collision events while the ego was moving.
    pub caused_collisions: u32,
}

impl BarEpisode {
    /// Meets the bar: success, no lane or sidewalk events, no collision it caused.
    pub fn clean(&self) -> bool {
        self.result.success() && self.events.sidewalk == 0 && self.events.opposite_lane == 0 && self.caused_collisions == 0
    }
}

/// Drives the expert on routes `routes` (each seeded by its number) of `town`.
pub fn run(town: Arc<Town>, weather: Weather, traffic: TrafficCounts, routes: &[u64], jobs: usize, progress: &(dyn Fn(usize) + Sync)) -> Result<Vec<BarEpisode>, WorldError> {
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let out: Mutex<Vec<Option<BarEpisode>>> = Mutex::new(vec![None; routes.len()]);
    let err: Mutex<Option<WorldError>> = Mutex::new(None);
    std::thread::scope(|sc| {
        for _ in 0..jobs.max(1).min(routes.len().max(1)) {
            sc.spawn(|| {
                let mut world = match World::with_traffic(town.clone(), weather, vec![], traffic) {
                    Ok(w) => w,
                    Err(e) => {
                        err.lock().expect("no worker panics").get_or_insert(e);
                        return;
                    }
                };
                loop {
                    let k = next.fetch_add(1, Ordering::SeqCst);
                    if k >= routes.len() {
                        break;
                    }
                    let route = routes[k];
                    let r = crate::plan::random_route(&town, route, MIN_ROUTE);
                    let spec = EpisodeSpec::new(r.start, r.goal, traffic, route);
                    let mut agent = Expert::new();
                    let result = episode::run(&mut world, &mut agent, &spec, None, None).expect("random routes are routable");
                    let ep = BarEpisode { route, km: km_driven(&result.log), events: EventCounts::of(&result.log), caused_collisions: moving_collisions(&result.log, 0.5), result };
                    out.lock().expect("no worker panics")[k] = Some(ep);
                    progress(done.fetch_add(1, Ordering::SeqCst) + 1);
                }
            });
        }
    });
    if let Some(e) = err.into_inner().expect("no worker panics") {
        return Err(e);
    }
    Ok(out.into_inner().expect("no worker panics").into_iter().map(|e| e.expect("every route ran")).collect())
}
