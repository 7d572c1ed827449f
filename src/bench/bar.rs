//! The expert's quality bar (issue 4): seeded random routes with full traffic; the
//! expert must reach the goal in time with no sidewalk or opposite-lane events and no
//! collision it caused. Episodes are independent, so they run on worker threads (one
//! world each); results come back in route order whatever the number of workers.

use crate::actors::TrafficCounts;
use crate::agents::expert::Expert;
use crate::agents::noise::{NoiseKind, Noiser, Noisy};
use crate::episode::metrics::{EventCounts, km_driven, moving_collisions};
use crate::episode::{self, EpisodeResult, EpisodeSpec};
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
    /// Why `bench collect` would drop this episode (None: it would keep it).
    pub dropped: Option<String>,
}

impl BarEpisode {
    /// Meets the bar: success, no lane or sidewalk events, no collision it caused.
    pub fn clean(&self) -> bool {
        self.result.success() && self.events.sidewalk == 0 && self.events.opposite_lane == 0 && self.caused_collisions == 0
    }
}

/// The bar: without noise, at least 98% of the episodes clean; with noise injected, at
/// least 80% of them kept by `bench collect`'s rule (so the noisy share of a dataset is
/// mostly kept and teaches recovery). Err says by how much it was missed.
pub fn verdict(eps: &[BarEpisode], noise: NoiseKind) -> Result<(), String> {
    let n = eps.len().max(1) as f64;
    if noise == NoiseKind::None {
        let clean = eps.iter().filter(|e| e.clean()).count();
        if (clean as f64) < 0.98 * n {
            return Err(format!("the expert met the bar in {clean} of {} episodes; 98% needed", eps.len()));
        }
    } else {
        let kept = eps.iter().filter(|e| e.dropped.is_none()).count();
        if (kept as f64) < 0.80 * n {
            return Err(format!("collect would keep {kept} of {} episodes with {} noise; 80% needed", eps.len(), noise.name()));
        }
    }
    Ok(())
}

/// Drives the expert on routes `routes` (each seeded by its number) of `town`, with
/// `noise` injected (seeded by the route number too).
pub fn run(
    town: Arc<Town>,
    weather: Weather,
    traffic: TrafficCounts,
    noise: NoiseKind,
    routes: &[u64],
    jobs: usize,
    progress: &(dyn Fn(usize) + Sync),
) -> Result<Vec<BarEpisode>, WorldError> {
    let mut out: Vec<Option<BarEpisode>> = vec![None; routes.len()];
    let mut finished = 0;
    super::pool::for_each(
        routes,
        jobs,
        || World::with_traffic(town.clone(), weather, vec![], traffic),
        |world, _, &route| {
            let r = crate::plan::random_route(&town, route, MIN_ROUTE);
            let spec = EpisodeSpec::new(r.start, r.goal, traffic, route);
            let mut agent = Noisy::new(Expert::new(), Noiser::new(noise, spec.seed));
            let result =
                episode::run(world, &mut agent, &spec, None, &crate::sensors::rig::Rig::none(), None).expect("random routes are routable");
            let dropped = crate::collect::drop_reason(&result.log, &result.ending);
            Ok(BarEpisode {
                route,
                km: km_driven(&result.log),
                events: EventCounts::of(&result.log),
                caused_collisions: moving_collisions(&result.log, 0.5),
                dropped,
                result,
            })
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

/// The bar's table: one line per episode.
pub fn table(eps: &[BarEpisode]) -> String {
    let mut s = String::from("route  ending      length_m  time_s  budget_s  sidewalk  opposite  coll(v/p/o)  caused  collect\n");
    for e in eps {
        let ending = match &e.result.ending {
            episode::Ending::Failed { reason } => format!("failed: {reason}"),
            x => format!("{x:?}").to_lowercase(),
        };
        let ev = &e.events;
        s.push_str(&format!(
            "{:5}  {:10}  {:8.0}  {:6.1}  {:8.0}  {:8}  {:8}  {:>11}  {:6}  {}\n",
            e.route,
            ending,
            e.result.route_length,
            e.result.duration,
            e.result.time_budget,
            ev.sidewalk,
            ev.opposite_lane,
            format!("{}/{}/{}", ev.collision_vehicles, ev.collision_pedestrians, ev.collision_other),
            e.caused_collisions,
            e.dropped.as_deref().map_or("kept".to_string(), |r| format!("dropped: {r}"))
        ));
    }
    s
}

/// The bar's summary: goals reached, clean and kept shares, km.
pub fn summary(town: &str, noise: NoiseKind, traffic: TrafficCounts, eps: &[BarEpisode]) -> String {
    let n = eps.len().max(1) as f64;
    let clean = eps.iter().filter(|e| e.clean()).count();
    let success = eps.iter().filter(|e| e.result.success()).count();
    let kept = eps.iter().filter(|e| e.dropped.is_none()).count();
    let km: f64 = eps.iter().map(|e| e.km).sum();
    format!(
        "{town}: noise {}: {success}/{} reached the goal, {clean} clean ({:.1}%), {kept} kept by collect's rule ({:.1}%), {km:.2} km; {} cars, {} \
            pedestrians",
        noise.name(),
        eps.len(),
        100.0 * clean as f64 / n,
        100.0 * kept as f64 / n,
        traffic.vehicles,
        traffic.pedestrians
    )
}
