//! The reference driver: a deliberately imperfect, deterministic driver for regression
//! tests of success rates. It is the expert's controller (lights, cars, walkers, speed)
//! on a route of its own: from wherever it is, it always takes a lane's first successor
//! and never looks at the command or the goal. It reaches goals that lie along that
//! path and misses the others, so its success rates sit strictly between 0 and 100%
//! and move when anything about driving, planning or scoring moves.

use super::expert::Expert;
use super::{Agent, AgentError, Observation};
use crate::plan::{LanePos, Route, RouteTracker};
use crate::town::network::Network;
use crate::world::Control;

/// Length of the path it plans ahead (m); re-planned when it runs short.
const PATH: f64 = 2_000.0;

#[derive(Debug, Clone, Default)]
pub struct Reference {
    expert: Expert,
    tracker: Option<RouteTracker>,
}

impl Reference {
    pub fn new() -> Reference {
        Reference::default()
    }

    /// From `start`, first successors only, until `PATH` metres.
    fn path(net: &Network, start: LanePos) -> Route {
        let mut lanes = vec![start.lane];
        let mut length = net.lanes[start.lane].length - start.s;
        while length < PATH {
            let Some(&n) = net.lanes[*lanes.last().expect("one lane")].next.first() else { break };
            lanes.push(n);
            length += net.lanes[n].length;
        }
        let last = *lanes.last().expect("one lane");
        Route { goal: LanePos { lane: last, s: net.lanes[last].length }, start, lanes, length }
    }
}

impl Agent for Reference {
    fn name(&self) -> String {
        "reference".into()
    }
    fn privileged(&self) -> bool {
        true
    }
    fn reset(&mut self) {
        self.expert.reset();
        self.tracker = None;
    }
    fn act(&mut self, obs: &Observation) -> Result<Control, AgentError> {
        let p =
            obs.privileged.as_ref().ok_or_else(|| AgentError("the reference driver is privileged: the episode gave it no world".into()))?;
        let net = &p.world.town.network;
        let m = obs.measurements;
        let pos = crate::town::geom::v2(m.pos[0], m.pos[1]);
        let short = self.tracker.as_ref().is_none_or(|t| t.remaining(net) < PATH / 4.0);
        if short {
            let start = self
                .tracker
                .as_ref()
                .map(|t| LanePos { lane: t.route.lanes[t.idx], s: t.s })
                .or_else(|| crate::plan::locate(net, pos, m.yaw).map(|(lp, _)| lp));
            let Some(start) = start else { return Ok(Control { steer: 0.0, throttle: 0.0, brake: 1.0 }) };
            self.tracker = Some(RouteTracker::new(Reference::path(net, start)));
        }
        let t = self.tracker.as_mut().expect("just planned");
        t.update(net, pos, m.yaw);
        Ok(self.expert.drive(obs, p.world, t))
    }
}
