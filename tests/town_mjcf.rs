//! The towns' MJCF compiles in MuJoCo 3.17 and behaves as solid ground: a box dropped on
//! the road lands on the road, one dropped on a sidewalk lands on the curb-high slab,
//! one dropped on a building lands on its roof.

use mjdrive::sim;
use mjdrive::town::Town;
use mjdrive::town::geom::V2;
use mjdrive::town::mjcf::STATIC_AFFINITY;

const HALF: f64 = 0.25;

fn with_probes(t: &Town, probes: &[(V2, f64)]) -> String {
    let parts = t.mjcf_parts();
    let mut bodies = String::new();
    for (i, (p, z)) in probes.iter().enumerate() {
        bodies += &format!(
            "    <body name=\"probe{i}\" pos=\"{} {} {z}\"><freejoint/><geom type=\"box\" size=\"{HALF} {HALF} {HALF}\" mass=\"10\" \
                contype=\"{STATIC_AFFINITY}\" conaffinity=\"0\"/></body>\n",
            p.x, p.y
        );
    }
    format!(
        "<mujoco><option timestep=\"0.005\"/><asset>\n{}</asset><worldbody>\n{}{}</worldbody></mujoco>",
        parts.assets, parts.worldbody, bodies
    )
}

#[test]
fn town_mjcf_compiles_with_the_geoms_it_reports() {
    sim::check_version().unwrap();
    for name in ["town1", "town2"] {
        let t = Town::resolve(name).unwrap();
        let (xml, geoms, files) = t.to_mjcf();
        let files: Vec<(&str, &[u8])> = files.iter().map(|(n, b)| (n.as_str(), b.as_slice())).collect();
        let m = sim::compile_with_files(&xml, &files, name).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(m.ffi().ngeom as usize, geoms, "{name}");
        assert_eq!(t.stats().geoms, geoms);
    }
}

#[test]
fn dropped_boxes_rest_on_road_sidewalk_and_roof() {
    for name in ["town1", "town2"] {
        let t = Town::resolve(name).unwrap();
        let r = &t.network.roads[1];
        let hw = t.spec.road.road_width / 2.0;
        let mid = (r.s0 + r.s1) * 0.5;
        let on_road = mid + r.dir.right() * (t.spec.road.lane_width / 2.0);
        let on_walk = mid + r.dir.right() * (hw + t.spec.road.sidewalk_width / 2.0);
        let b = &t.props.buildings[0];
        let xml = with_probes(&t, &[(on_road, 1.0), (on_walk, 1.0), (b.centre, b.height + 1.0)]);
        let files: Vec<(String, Vec<u8>)> = t.mjcf_parts().files;
        let files: Vec<(&str, &[u8])> = files.iter().map(|(n, b)| (n.as_str(), b.as_slice())).collect();
        let model = sim::compile_with_files(&xml, &files, name).unwrap_or_else(|e| panic!("{e}"));
        let mut data = model.make_data();
        for _ in 0..400 {
            data.step();
        }
        let qpos = data.qpos();
        let z: Vec<f64> = (0..3).map(|i| qpos[7 * i + 2]).collect();
        let ch = t.spec.road.curb_height;
        assert!((z[0] - HALF).abs() < 0.01, "{name}: box on the road rests at z = {}", z[0]);
        assert!((z[1] - (ch + HALF)).abs() < 0.01, "{name}: box on the sidewalk rests at z = {}", z[1]);
        assert!((z[2] - (b.height + HALF)).abs() < 0.01, "{name}: box on the roof rests at z = {}", z[2]);
        assert!(qpos.iter().all(|v| v.is_finite()));
    }
}
