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
use std::sync::Arc;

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
    let mut out: Vec<Option<BarEpisode>> = vec![None; routes.len()];
    let mut finished = 0;
    super::pool::for_each(
        routes,
        jobs,
        || World::with_traffic(town.clone(), weather, vec![], traffic),
        |world, _, &route| {
            let r = crate::plan::random_route(&town, route, MIN_ROUTE);
            let spec = EpisodeSpec::new(r.start, r.goal, traffic, route);
            let result = episode::run(world, &mut Expert::new(), &spec, None, None).expect("random routes are routable");
            Ok(BarEpisode { route, km: km_driven(&result.log), events: EventCounts::of(&result.log), caused_collisions: moving_collisions(&result.log, 0.5), result })
        },
        |k, ep| {
            out[k] = Some(ep);
            finished += 1;
            progress(finished);
            Ok(())
        },
    )?;
    Ok(out.into_iter().map(|e| e.expect("every route ran")).collect())
}
