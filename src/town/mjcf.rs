//! MJCF emission. Static geometry is split by what it must do:
//! - drawn only (road surface, markings, sidewalk tops, kerbs, crowns, lamps): merged
//!   into a few meshes, `contype = conaffinity = 0`, so they cost one draw call each and
//!   nothing in collision;
//! - collided only (the sidewalk blocks the wheels climb): boxes or convex prisms in
//!   group 3, which the renderer hides;
//! - both (ground plane, buildings, trunks, poles).
//! Static geoms only accept contacts (`contype = 0`, `conaffinity = STATIC_AFFINITY`),
//! so the broad phase never pairs two of them; moving bodies set `contype` to match.
//!
//! Geom names carry their semantic class as a prefix (`road_`, `mark_`, `walk_`,
//! `curb_`, `bldg_`, `tree_`, `bush_`, `tl`, `ground`), which the segmentation camera
//! maps to the paper's five classes.

use super::Town;
use super::geom::{ConvexPoly, V2};
use super::network::MarkingKind;
use super::props::Props;
use super::spec::{FacadePattern, Rgb, TreeKind};
use std::fmt::Write;

/// Contact bit that static geometry accepts; a moving geom collides with the town when
/// its `contype` has this bit.
pub const STATIC_AFFINITY: u32 = 1;
/// Geom group of collision-only geometry (hidden by MuJoCo's default visual options).
pub const COLLISION_GROUP: u32 = 3;
/// Heights (m) of the drawn road surface and markings above the collision ground plane:
/// enough to avoid depth fighting at 100 m with znear = 0.1 m.
pub const ROAD_TOP: f64 = 0.01;
pub const MARK_TOP: f64 = 0.02;

/// The town's share of a model: assets and worldbody children, plus how many geoms.
#[derive(Debug, Clone)]
pub struct MjcfParts {
    pub assets: String,
    pub worldbody: String,
    pub geoms: usize,
}

#[derive(Default)]
struct Mesh {
    verts: Vec<[f64; 3]>,
    faces: Vec<[usize; 3]>,
}

impl Mesh {
    /// Adds the closed prism over convex polygon `p` from z0 to z1, outward faces.
    fn prism(&mut self, p: &ConvexPoly, z0: f64, z1: f64) {
        let n = p.pts.len();
        let base = self.verts.len();
        for z in [z0, z1] {
            for q in &p.pts {
                self.verts.push([q.x, q.y, z]);
            }
        }
        for i in 1..n - 1 {
            self.faces.push([base + n, base + n + i, base + n + i + 1]);
            self.faces.push([base, base + i + 1, base + i]);
        }
        for i in 0..n {
            let j = (i + 1) % n;
            self.faces.push([base + i, base + j, base + n + j]);
            self.faces.push([base + i, base + n + j, base + n + i]);
        }
    }

    fn write_asset(&self, out: &mut String, name: &str) {
        let _ = write!(out, "    <mesh name=\"{name}\" vertex=\"");
        for (k, v) in self.verts.iter().enumerate() {
            let sep = if k == 0 { "" } else { " " };
            let _ = write!(out, "{sep}{} {} {}", f(v[0]), f(v[1]), f(v[2]));
        }
        out.push_str("\" face=\"");
        for (k, t) in self.faces.iter().enumerate() {
            let sep = if k == 0 { "" } else { " " };
            let _ = write!(out, "{sep}{} {} {}", t[0], t[1], t[2]);
        }
        out.push_str("\"/>\n");
    }
}

/// Fixed-precision number: millimetres, and no "-0".
fn f(x: f64) -> String {
    let s = format!("{:.3}", x);
    let t = s.trim_end_matches('0').trim_end_matches('.');
    if t == "-0" || t.is_empty() { "0".to_string() } else { t.to_string() }
}

fn rgb(c: Rgb) -> String {
    format!("{} {} {}", f(c[0]), f(c[1]), f(c[2]))
}

fn yaw_quat(yaw: f64) -> String {
    format!("{} 0 0 {}", f((yaw / 2.0).cos()), f((yaw / 2.0).sin()))
}

/// Box parameters when `p` is a rectangle: centre, half sizes, yaw.
fn as_rect(p: &ConvexPoly) -> Option<(V2, f64, f64, f64)> {
    if p.pts.len() != 4 {
        return None;
    }
    let e: Vec<V2> = (0..4).map(|i| p.pts[(i + 1) % 4] - p.pts[i]).collect();
    let square = (0..4).all(|i| e[i].dot(e[(i + 1) % 4]).abs() < 1e-6 * e[i].len() * e[(i + 1) % 4].len());
    square.then(|| (p.centroid(), e[0].len() / 2.0, e[1].len() / 2.0, e[0].angle()))
}

struct Emitter {
    assets: String,
    body: String,
    geoms: usize,
}

impl Emitter {
    fn geom(&mut self, attrs: &str) {
        let _ = writeln!(self.body, "    <geom {attrs}/>");
        self.geoms += 1;
    }
}

impl Town {
    pub fn mjcf_parts(&self) -> MjcfParts {
        self.mjcf_parts_wet(0.0)
    }

    /// The town's MJCF with the road and sidewalks looking `wet` (0 dry .. 1 soaked):
    /// darker and glossier. Only materials change; geometry and physics do not.
    pub fn mjcf_parts_wet(&self, wet: f64) -> MjcfParts {
        let net = &self.network;
        let st = &self.spec.style;
        let ch = net.road.curb_height;
        let mut e = Emitter { assets: String::new(), body: String::new(), geoms: 0 };

        // Materials.
        let solid = [
            ("ground", st.ground),
            ("road", st.road),
            ("sidewalk", st.sidewalk),
            ("curb", st.curb),
            ("centre_line", st.centre_line),
            ("edge_line", st.edge_line),
            ("trunk", st.vegetation.trunk),
            ("foliage", st.vegetation.foliage),
            ("tl_pole", [0.18, 0.18, 0.2]),
            ("tl_housing", [0.05, 0.05, 0.05]),
            ("lamp_red", [0.35, 0.05, 0.05]),
            ("lamp_yellow", [0.35, 0.3, 0.05]),
            ("lamp_green", [0.05, 0.3, 0.08]),
        ];
        let wet = wet.clamp(0.0, 1.0);
        for (name, c) in solid {
            let soaked = matches!(name, "road" | "sidewalk" | "curb" | "ground");
            let (c, spec, shine) = if soaked {
                let k = 1.0 - 0.4 * wet;
                ([c[0] * k, c[1] * k, c[2] * k], 0.1 + 0.6 * wet, 0.2 + 0.7 * wet)
            } else {
                (c, 0.1, 0.2)
            };
            let _ = writeln!(
                e.assets,
                "    <material name=\"{name}\" rgba=\"{} 1\" specular=\"{}\" shininess=\"{}\"/>",
                rgb(c),
                f(spec),
                f(shine)
            );
        }
        for (k, fa) in st.facades.iter().enumerate() {
            match fa.pattern {
                FacadePattern::Checker => {
                    let _ = writeln!(
                        e.assets,
                        "    <texture name=\"facade{k}\" type=\"2d\" builtin=\"checker\" rgb1=\"{}\" rgb2=\"{}\" width=\"64\" height=\"64\"/>",
                        rgb(fa.wall),
                        rgb(fa.window)
                    );
                }
                FacadePattern::Flat => {
                    let _ = writeln!(
                        e.assets,
                        "    <texture name=\"facade{k}\" type=\"2d\" builtin=\"flat\" mark=\"edge\" rgb1=\"{}\" markrgb=\"{}\" width=\"64\" height=\"64\"/>",
                        rgb(fa.wall),
                        rgb(fa.window)
                    );
                }
            }
            let _ = writeln!(
                e.assets,
                "    <material name=\"facade{k}\" texture=\"facade{k}\" texrepeat=\"{r} {r}\" texuniform=\"true\" specular=\"0.05\"/>",
                r = f(fa.repeat)
            );
        }

        // Ground: the only surface the wheels roll on.
        let b = self.bounds();
        let c = V2 { x: 0.5 * (b.min.x + b.max.x), y: 0.5 * (b.min.y + b.max.y) };
        e.geom(&format!(
            "name=\"ground\" type=\"plane\" pos=\"{} {} 0\" size=\"{} {} 1\" material=\"ground\" contype=\"0\" conaffinity=\"{STATIC_AFFINITY}\"",
            f(c.x),
            f(c.y),
            f(0.5 * (b.max.x - b.min.x)),
            f(0.5 * (b.max.y - b.min.y))
        ));

        // Drawn-only merged meshes.
        let mut road = Mesh::default();
        let mut walk = Mesh::default();
        for p in &net.pieces {
            match p.kind {
                super::network::PieceKind::Sidewalk => walk.prism(&p.poly, 0.0, ch),
                _ => road.prism(&p.poly, 0.0, ROAD_TOP),
            }
        }
        let mut centre = Mesh::default();
        let mut edge = Mesh::default();
        for m in &net.markings {
            match m.kind {
                MarkingKind::Centre => centre.prism(&m.poly, 0.0, MARK_TOP),
                MarkingKind::Edge => edge.prism(&m.poly, 0.0, MARK_TOP),
            }
        }
        let mut curb = Mesh::default();
        for p in &net.curbs {
            curb.prism(p, 0.0, ch + 0.005);
        }
        for (name, mesh, mat) in [
            ("road_surface", &road, "road"),
            ("walk_surface", &walk, "sidewalk"),
            ("curb_stones", &curb, "curb"),
            ("mark_centre", &centre, "centre_line"),
            ("mark_edge", &edge, "edge_line"),
        ] {
            mesh.write_asset(&mut e.assets, name);
            e.geom(&format!("name=\"{name}\" type=\"mesh\" mesh=\"{name}\" material=\"{mat}\" contype=\"0\" conaffinity=\"0\""));
        }

        // Collision-only sidewalk blocks.
        let hidden = format!("contype=\"0\" conaffinity=\"{STATIC_AFFINITY}\" group=\"{COLLISION_GROUP}\"");
        for (i, p) in net.pieces.iter().filter(|p| p.kind == super::network::PieceKind::Sidewalk).enumerate() {
            if let Some((c, hx, hy, yaw)) = as_rect(&p.poly) {
                e.geom(&format!(
                    "name=\"walk_col{i}\" type=\"box\" pos=\"{} {} {}\" size=\"{} {} {}\" quat=\"{}\" {hidden}",
                    f(c.x),
                    f(c.y),
                    f(ch / 2.0),
                    f(hx),
                    f(hy),
                    f(ch / 2.0),
                    yaw_quat(yaw)
                ));
            } else {
                let mut m = Mesh::default();
                m.prism(&p.poly, 0.0, ch);
                m.write_asset(&mut e.assets, &format!("walk_col{i}"));
                e.geom(&format!("name=\"walk_col{i}\" type=\"mesh\" mesh=\"walk_col{i}\" {hidden}"));
            }
        }

        self.emit_props(&mut e, &self.props);
        MjcfParts { assets: e.assets, worldbody: e.body, geoms: e.geoms }
    }

    fn emit_props(&self, e: &mut Emitter, props: &Props) {
        let solid = format!("contype=\"0\" conaffinity=\"{STATIC_AFFINITY}\"");
        let drawn = "contype=\"0\" conaffinity=\"0\"";
        for (i, bd) in props.buildings.iter().enumerate() {
            e.geom(&format!(
                "name=\"bldg_{i}\" type=\"box\" pos=\"{} {} {}\" size=\"{} {} {}\" quat=\"{}\" material=\"facade{}\" {solid}",
                f(bd.centre.x),
                f(bd.centre.y),
                f(bd.height / 2.0),
                f(bd.half_len),
                f(bd.half_depth),
                f(bd.height / 2.0),
                yaw_quat(bd.dir.angle()),
                bd.facade
            ));
        }
        let kind = self.spec.style.vegetation.kind;
        for (i, t) in props.trees.iter().enumerate() {
            let (x, y, h) = (f(t.pos.x), f(t.pos.y), t.height);
            if t.bush {
                e.geom(&format!(
                    "name=\"bush_{i}\" type=\"ellipsoid\" pos=\"{x} {y} {}\" size=\"1 1 {}\" material=\"foliage\" {solid}",
                    f(h / 2.0),
                    f(h / 2.0)
                ));
                continue;
            }
            e.geom(&format!(
                "name=\"tree_{i}_trunk\" type=\"cylinder\" pos=\"{x} {y} {}\" size=\"0.15 {}\" material=\"trunk\" {solid}",
                f(h * 0.3),
                f(h * 0.3)
            ));
            let crown = match kind {
                TreeKind::Round => format!("type=\"sphere\" pos=\"{x} {y} {}\" size=\"{}\"", f(h * 0.7), f(h * 0.3)),
                TreeKind::Conifer => {
                    format!("type=\"ellipsoid\" pos=\"{x} {y} {}\" size=\"{r} {r} {}\"", f(h * 0.58), f(h * 0.42), r = f(h * 0.16))
                }
            };
            e.geom(&format!("name=\"tree_{i}_crown\" {crown} material=\"foliage\" {drawn}"));
        }
        let ph = self.spec.lights.pole_height;
        for (k, tl) in props.lights.iter().enumerate() {
            let (x, y) = (tl.pos.x, tl.pos.y);
            e.geom(&format!(
                "name=\"tl{k}_pole\" type=\"cylinder\" pos=\"{} {} {}\" size=\"0.1 {}\" material=\"tl_pole\" {solid}",
                f(x),
                f(y),
                f(ph / 2.0),
                f(ph / 2.0)
            ));
            let head = V2 { x, y } + tl.facing * 0.2;
            e.geom(&format!(
                "name=\"tl{k}_housing\" type=\"box\" pos=\"{} {} {}\" size=\"0.17 0.17 0.5\" quat=\"{}\" material=\"tl_housing\" {drawn}",
                f(head.x),
                f(head.y),
                f(ph - 0.5),
                yaw_quat(tl.facing.angle())
            ));
            let lamp = head + tl.facing * 0.17;
            for (j, colour) in ["red", "yellow", "green"].iter().enumerate() {
                e.geom(&format!(
                    "name=\"tl{k}_{colour}\" type=\"sphere\" pos=\"{} {} {}\" size=\"0.12\" material=\"lamp_{colour}\" {drawn}",
                    f(lamp.x),
                    f(lamp.y),
                    f(ph - 0.18 - 0.3 * j as f64)
                ));
            }
        }
    }

    /// A complete standalone model of the town (what `bench town mjcf` writes).
    pub fn to_mjcf(&self) -> (String, usize) {
        let parts = self.mjcf_parts();
        let mut s = String::new();
        let _ = writeln!(s, "<mujoco model=\"{}\">", self.name);
        s.push_str("  <compiler angle=\"radian\"/>\n");
        s.push_str("  <option timestep=\"0.005\"/>\n");
        s.push_str("  <asset>\n");
        s.push_str(&parts.assets);
        s.push_str("  </asset>\n  <worldbody>\n");
        s.push_str("    <light name=\"sun\" directional=\"true\" pos=\"0 0 200\" dir=\"0.3 0.2 -1\" castshadow=\"false\"/>\n");
        s.push_str(&parts.worldbody);
        s.push_str("  </worldbody>\n</mujoco>\n");
        (s, parts.geoms)
    }
}
