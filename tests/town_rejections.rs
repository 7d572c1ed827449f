//! Each class of bad town file is rejected with one line naming the file and the field.

mod common;

use mjdrive::town::{Town, TownError};

fn reject(text: &str) -> String {
    match Town::from_toml(text, "bad", "towns/bad.toml") {
        Ok(_) => panic!("accepted a bad town:\n{text}"),
        Err(e) => {
            let msg = e.to_string();
            assert!(msg.starts_with("towns/bad.toml"), "message does not name the file: {msg}");
            assert!(!msg.contains('\n'), "message is not one line: {msg}");
            msg
        }
    }
}

fn edit(from: &str, to: &str) -> String {
    let t = common::loop_town();
    assert!(t.contains(from), "test setup: '{from}' not in the loop town");
    t.replacen(from, to, 1)
}

#[test]
fn the_loop_town_itself_is_accepted() {
    Town::from_toml(&common::loop_town(), "loop", "loop.toml").unwrap();
}

#[test]
fn unknown_key_is_named_with_its_line() {
    let msg = reject(&edit("seed = 3", "seed = 3\nlanes_per_side = 2"));
    assert!(msg.contains("unknown field `lanes_per_side`") && msg.contains(":3:"), "{msg}");
    let msg = reject(&edit("sidewalk_width = 3.0", "sidewalk_width = 3.0\nsidewalk_colour = 1"));
    assert!(msg.contains("unknown field `sidewalk_colour`"), "{msg}");
}

#[test]
fn malformed_toml_and_wrong_types() {
    assert!(reject(&edit("seed = 3", "seed = ")).contains(":2:"));
    let msg = reject(&edit("lane_width = 3.5", "lane_width = \"wide\""));
    assert!(msg.contains("lane_width") || msg.contains("invalid type"), "{msg}");
}

#[test]
fn disconnected_road_network() {
    let msg = reject(&edit(
        "{ from = \"s\", to = \"n\" },",
        "{ from = \"s\", to = \"n\" },\n  { from = \"x1\", to = \"x2\" }, { from = \"x2\", to = \"x3\" }, { from = \"x3\", to = \"x4\" }, { from = \
            \"x4\", to = \"x1\" },",
    )
    .replacen(
        "nodes = [",
        "nodes = [\n  { id = \"x1\", x = 500.0, y = 0.0 }, { id = \"x2\", x = 600.0, y = 0.0 }, { id = \"x3\", x = 600.0, y = 100.0 }, { id = \
            \"x4\", x = 500.0, y = 100.0 },",
        1,
    ));
    assert!(msg.contains("disconnected") && msg.contains("nodes["), "{msg}");
}

#[test]
fn crossing_and_overlapping_roads() {
    // A second north-south street crossing the loop's south road without a node.
    let crossing = edit(
        "{ id = \"n\", x = 100.0, y = 100.0 },",
        "{ id = \"n\", x = 100.0, y = 100.0 },\n  { id = \"p\", x = 130.0, y = -50.0 }, { \
        id = \"q\", x = 130.0, y = 50.0 }, { id = \"r\", x = 190.0, y = 50.0 }, { id = \"t\", x = 190.0, y = -50.0 },",
    )
    .replacen(
        "{ from = \"s\", to = \"n\" },",
        "{ from = \"s\", to = \"n\" },\n  { from = \"p\", to = \"q\" }, { from = \"q\", to = \"r\" }, { \
            from = \"r\", to = \"t\" }, { from = \"t\", to = \"p\" },",
        1,
    );
    let msg = reject(&crossing);
    assert!(msg.contains("roads[") && msg.contains("cross without a junction node"), "{msg}");
    // A road parallel to the south road, 8 m away: their sidewalks would overlap.
    let close = edit(
        "{ id = \"n\", x = 100.0, y = 100.0 },",
        "{ id = \"n\", x = 100.0, y = 100.0 },\n  { id = \"p\", x = 30.0, y = 8.0 }, { id = \
        \"q\", x = 70.0, y = 8.0 }, { id = \"r\", x = 70.0, y = 60.0 }, { id = \"t\", x = 30.0, y = 60.0 },",
    )
    .replacen(
        "{ from = \"s\", to = \"n\" },",
        "{ from = \"s\", to = \"n\" },\n  { from = \"p\", to = \"q\" }, { from = \"q\", to = \"r\" }, { \
            from = \"r\", to = \"t\" }, { from = \"t\", to = \"p\" },",
        1,
    );
    let msg = reject(&close);
    assert!(msg.contains("overlap") && msg.contains("8.0 m apart"), "{msg}");
    // The same road twice.
    let msg = reject(&edit("{ from = \"s\", to = \"n\" },", "{ from = \"s\", to = \"n\" }, { from = \"n\", to = \"s\" },"));
    assert!(msg.contains("overlap") || msg.contains("same direction"), "{msg}");
}

#[test]
fn lane_wider_than_road() {
    let msg = reject(&edit("lane_width = 3.5", "lane_width = 4.0"));
    assert!(msg.contains("road.lane_width") && msg.contains("wider than the 7 m road"), "{msg}");
}

#[test]
fn bad_topology_is_named_by_node() {
    // Dead end: a spur from the north-south street's midpoint would need a junction, so
    // instead drop one of the loop's roads, leaving two dead ends.
    let msg = reject(&edit("{ from = \"nw\", to = \"sw\" },", ""));
    assert!(msg.contains("dead end") && msg.contains("nodes["), "{msg}");
    let msg = reject(&edit("{ from = \"s\", to = \"n\" },", "{ from = \"s\", to = \"zz\" },"));
    assert!(msg.contains("roads[6].to") && msg.contains("unknown node 'zz'"), "{msg}");
    let msg = reject(&edit("{ id = \"se\", x = 200.0, y = 0.0 }", "{ id = \"se\", x = 200.0, y = 3.0 }"));
    assert!(msg.contains("not axis-aligned"), "{msg}");
    let msg = reject(&edit("{ id = \"se\", x = 200.0, y = 0.0 }", "{ id = \"sw\", x = 200.0, y = 0.0 }"));
    assert!(msg.contains("nodes[1].id") && msg.contains("already the id"), "{msg}");
}

#[test]
fn road_too_short_for_its_junctions() {
    let msg = reject(&edit("corner_radius = 12.0", "corner_radius = 95.0"));
    assert!(msg.contains("roads[") && msg.contains("need"), "{msg}");
}

#[test]
fn out_of_range_numbers() {
    let msg = reject(&edit("sidewalk_width = 3.0", "sidewalk_width = -3.0"));
    assert!(msg.contains("road.sidewalk_width") && msg.contains("positive"), "{msg}");
    let msg = reject(&edit("curb_height = 0.15", "curb_height = nan"));
    assert!(msg.contains("road.curb_height"), "{msg}");
    let msg = reject(&edit("building_height = [5.0, 10.0]", "building_height = [10.0, 5.0]"));
    assert!(msg.contains("style.building_height"), "{msg}");
    let msg = reject(&edit("ground = [0.3, 0.4, 0.2]", "ground = [30, 40, 20]"));
    assert!(msg.contains("style.ground"), "{msg}");
    let msg = reject(&edit("corner_radius = 12.0", "corner_radius = 5.0"));
    assert!(msg.contains("road.corner_radius"), "{msg}");
}

#[test]
fn unknown_town_name_lists_the_known_ones() {
    match Town::resolve("town9") {
        Err(e @ TownError::Unknown { .. }) => {
            let msg = e.to_string();
            assert!(msg.contains("town9") && msg.contains("town1") && msg.contains("town2"), "{msg}");
        }
        other => panic!("expected Unknown, got {other:?}"),
    }
}
