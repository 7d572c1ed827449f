use mjdrive::*;
use std::sync::Arc;
fn main() {
    let route: u64 = std::env::args().nth(2).unwrap().parse().unwrap();
    let town = Arc::new(town::Town::resolve(&std::env::args().nth(1).unwrap()).unwrap());
    let traffic = actors::TrafficCounts { vehicles: if town.name == "town2" { 15 } else { 20 }, pedestrians: 50 };
    let mut world = world::World::with_traffic(town.clone(), world::Weather::by_id(1).unwrap(), vec![], traffic).unwrap();
    let r = plan::random_route(&town, route, 100.0);
    let spec = bench::episode::EpisodeSpec { start: r.start, goal: r.goal, traffic, seed: route };
    let mut agent = agents::expert::Expert::new();
    let at: u64 = std::env::args().nth(3).unwrap().parse().unwrap();
    let mut n = 0u64;
    let mut sink = |rec: &bench::episode::FrameRecord, _: Option<&[sensors::render::Images]>| { n = rec.frame; };
    let _ = &mut sink;
    // manual loop
    let net = town.network.clone();
    world.reset_episode(spec.start.pose(&net), spec.seed, traffic);
    let mut tr = plan::RouteTracker::new(r.clone());
    use agents::Agent;
    for f in 0..at {
        let m = world.measurements();
        tr.update(&net, town::geom::v2(m.pos[0], m.pos[1]), m.yaw);
        let cmd = tr.command(&net, 2.0);
        let obs = agents::Observation { measurements: &m, command: cmd, images: None, world: &world, route: &tr };
        let c = agent.act(&obs);
        if std::env::var("TRACE").is_ok() { println!("T {},{},{}", m.frame, m.pos[0], m.forward_speed); }
        world.set_ego_claims(agent.claims());
        if f + 1 == at {
            println!("frame {f} ego {:?} v {:.2} target {:.2} claims {:?} lanes ahead {:?}", world.ego_body().pos, m.forward_speed, agent.target_speed, agent.claims(), tr.ahead(&net, 30.0));
            let taken = world.actors.taken(&net, &[]);
            println!("taken {:?}", taken);
            for (i, npc) in world.actors.npcs.iter().enumerate() {
                if npc.body.pos.dist(world.ego_body().pos) < 40.0 { println!("npc {i} pos {:?} v {:.2} path {:?} s {:.1} claim {:?} hit {}", npc.body.pos, npc.speed, &npc.path[..2], npc.s, npc.claim, npc.hit); }
            }
            for (i, w) in world.actors.walkers.iter().enumerate() {
                if w.body.pos.dist(world.ego_body().pos) < 25.0 { println!("walker {i} pos {:?} v {:.2} crossing {} waiting {:?}", w.body.pos, w.body.speed, w.crossing(&world.actors.walk), w.waiting); }
            }
            for l in [65usize, 66] { println!("lane {l} {:?} prev {:?} conflicts {:?}", net.lanes[l].kind, net.lanes[l].prev, world.actors.conflicts[l]); }
            for l in tr.ahead(&net, 30.0) { println!("lane {} {:?} conflicts {:?}", l.0, net.lanes[l.0].kind, world.actors.conflicts[l.0]); }
        }
        let _ = world.step(c);
        n += 1;
    }
}
#[allow(dead_code)]
fn unused() {}
