//! MJCF emission. Static geometry is split by what it must do:
//! - drawn only (road surface, markings, sidewalk tops, kerbs, crowns, lamps): merged
//!   into a few meshes, `contype = conaffinity = 0`, so they cost one draw call each and
//!   nothing in collision;
//! - collided only (the sidewalk blocks the wheels climb): boxes or convex prisms in
//!   group 3, which the renderer hides;
//! - both (ground plane, buildings, trunks, poles).
//!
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
use super::spec::{Rgb, TreeKind};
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
    /// Files the assets name (the PNG textures of `town::textures`): serve them from the
    /// model's virtual file system (`sim::compile_with_files`) or write them next to it.
    pub files: Vec<(String, Vec<u8>)>,
}

/// Paint colours of cars: NPC slot `i` and parked car of paint `i` take `CAR_PAINT[i % 8]`.
pub const CAR_PAINT: [[f64; 3]; super::props::PAINTS] = [
    [0.7, 0.1, 0.1],
    [0.85, 0.85, 0.85],
    [0.1, 0.1, 0.12],
    [0.2, 0.35, 0.2],
    [0.8, 0.6, 0.1],
    [0.35, 0.35, 0.4],
    [0.15, 0.2, 0.5],
    [0.5, 0.3, 0.2],
];

/// A car's collision boxes in its body frame (x forward, z up): centre, half sizes.
pub const CAR_BOXES: [([f64; 3], [f64; 3]); 2] = [([0.0, 0.0, 0.62], [2.2, 0.9, 0.3]), ([-0.25, 0.0, 1.17], [1.2, 0.8, 0.27])];

/// The drawn car (body shell and wheels) that NPCs and parked cars share, centred at
/// `c` and facing `dir`.
pub(crate) fn car_mesh(shell: &mut Mesh, wheels: &mut Mesh, c: V2, dir: V2) {
    let n = dir.left();
    let rect = |x: f64, y: f64, hx: f64, hy: f64| ConvexPoly::rect(c + dir * x + n * y, dir, hx, hy);
    shell.prism(&rect(0.0, 0.0, 2.2, 0.9), 0.32, 0.92);
    shell.prism(&rect(-0.25, 0.0, 1.2, 0.8), 0.92, 1.44);
    for (x, y) in [(1.4, 0.82), (1.4, -0.82), (-1.4, 0.82), (-1.4, -0.82)] {
        wheels.prism(&rect(x, y, 0.33, 0.1), 0.01, 0.67);
    }
}

/// A triangle mesh written as an MJCF `<mesh>` asset (also used for the actors' bodies).
#[derive(Default)]
pub(crate) struct Mesh {
    verts: Vec<[f64; 3]>,
    /// Texture coordinates, one per vertex, or empty.
    uv: Vec<[f64; 2]>,
    faces: Vec<[usize; 3]>,
}

impl Mesh {
    /// Adds the closed prism over convex polygon `p` from z0 to z1, outward faces.
    pub(crate) fn prism(&mut self, p: &ConvexPoly, z0: f64, z1: f64) {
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

    /// `prism` with texture coordinates from world x, y times `per_m` (textures that
    /// tile the ground plane: asphalt, paving).
    pub(crate) fn prism_uv(&mut self, p: &ConvexPoly, z0: f64, z1: f64, per_m: f64) {
        let base = self.verts.len();
        self.prism(p, z0, z1);
        for v in &self.verts[base..] {
            self.uv.push([v[0] * per_m, v[1] * per_m]);
        }
    }

    /// A textured box: walls with texture coordinates in metres x `repeat`, so the
    /// facade pattern keeps its scale on every building, the first storey (one tile,
    /// 1 / `repeat` m) into `ground` and the rest into `self`; the roof takes one plain
    /// wall texel of the tile.
    fn textured_box(&mut self, ground: &mut Mesh, c: V2, dir: V2, half_len: f64, half_depth: f64, height: f64, repeat: f64) {
        let n = dir.left();
        let corners = [
            c - dir * half_len - n * half_depth,
            c + dir * half_len - n * half_depth,
            c + dir * half_len + n * half_depth,
            c - dir * half_len + n * half_depth,
        ];
        let storey = (1.0 / repeat).min(height);
        for i in 0..4 {
            let (a, b) = (corners[i], corners[(i + 1) % 4]);
            let l = a.dist(b);
            for (mesh, z0, z1) in [(&mut *ground, 0.0, storey), (&mut *self, storey, height)] {
                if z1 <= z0 {
                    continue;
                }
                let base = mesh.verts.len();
                for (p, s, z) in [(a, 0.0, z0), (b, l, z0), (b, l, z1), (a, 0.0, z1)] {
                    mesh.verts.push([p.x, p.y, z]);
                    // v grows downwards in the tile images: storey tops at v = 0.
                    mesh.uv.push([s * repeat, -z * repeat]);
                }
                mesh.faces.push([base, base + 1, base + 2]);
                mesh.faces.push([base, base + 2, base + 3]);
            }
        }
        for (z, up) in [(height, true), (0.0, false)] {
            let base = self.verts.len();
            for p in &corners {
                self.verts.push([p.x, p.y, z]);
                self.uv.push([0.03, 0.5]);
            }
            if up {
                self.faces.push([base, base + 1, base + 2]);
                self.faces.push([base, base + 2, base + 3]);
            } else {
                self.faces.push([base, base + 2, base + 1]);
                self.faces.push([base, base + 3, base + 2]);
            }
        }
    }

    /// A closed low-poly ellipsoid (for tree crowns and bushes).
    fn ellipsoid(&mut self, c: [f64; 3], r: [f64; 3]) {
        const SLICES: usize = 8;
        const STACKS: usize = 5;
        let base = self.verts.len();
        self.verts.push([c[0], c[1], c[2] + r[2]]);
        for i in 1..STACKS {
            let phi = std::f64::consts::PI * i as f64 / STACKS as f64;
            for j in 0..SLICES {
                let th = std::f64::consts::TAU * j as f64 / SLICES as f64;
                self.verts.push([c[0] + r[0] * phi.sin() * th.cos(), c[1] + r[1] * phi.sin() * th.sin(), c[2] + r[2] * phi.cos()]);
            }
        }
        let bottom = self.verts.len();
        self.verts.push([c[0], c[1], c[2] - r[2]]);
        // Foliage texture coordinates from the world position (`textures::FOLIAGE_M` tiles).
        for v in &self.verts[base..] {
            self.uv.push([(v[0] + v[1]) / super::textures::FOLIAGE_M, v[2] / super::textures::FOLIAGE_M]);
        }
        let ring = |i: usize, j: usize| base + 1 + (i - 1) * SLICES + j % SLICES;
        for j in 0..SLICES {
            self.faces.push([base, ring(1, j), ring(1, j + 1)]);
            self.faces.push([bottom, ring(STACKS - 1, j + 1), ring(STACKS - 1, j)]);
        }
        for i in 1..STACKS - 1 {
            for j in 0..SLICES {
                self.faces.push([ring(i, j), ring(i + 1, j), ring(i + 1, j + 1)]);
                self.faces.push([ring(i, j), ring(i + 1, j + 1), ring(i, j + 1)]);
            }
        }
    }

    fn is_empty(&self) -> bool {
        self.faces.is_empty()
    }

    pub(crate) fn write_asset(&self, out: &mut String, name: &str) {
        let _ = write!(out, "    <mesh name=\"{name}\" vertex=\"");
        for (k, v) in self.verts.iter().enumerate() {
            let sep = if k == 0 { "" } else { " " };
            let _ = write!(out, "{sep}{} {} {}", f(v[0]), f(v[1]), f(v[2]));
        }
        if !self.uv.is_empty() {
            out.push_str("\" texcoord=\"");
            for (k, t) in self.uv.iter().enumerate() {
                let sep = if k == 0 { "" } else { " " };
                let _ = write!(out, "{sep}{} {}", f(t[0]), f(t[1]));
            }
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
/// Attributes of a hidden static collision primitive (group 3, accepts contacts only).
fn hidden() -> String {
    format!("contype=\"0\" conaffinity=\"{STATIC_AFFINITY}\" group=\"{COLLISION_GROUP}\"")
}

/// A regular octagon of radius `r` around `c` (poles, trunks, hydrants).
fn octagon(c: V2, r: f64) -> ConvexPoly {
    ConvexPoly::new((0..8).map(|k| c + V2::from_angle(k as f64 * std::f64::consts::FRAC_PI_4) * r).collect())
}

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
    /// Drawn-only merged meshes, one geom each (empty ones are left out):
    /// (geom and mesh name, mesh, material).
    fn drawn_meshes<'m>(&mut self, meshes: impl IntoIterator<Item = (String, &'m Mesh, String)>) {
        for (name, mesh, mat) in meshes {
            if mesh.is_empty() {
                continue;
            }
            mesh.write_asset(&mut self.assets, &name);
            self.geom(&format!("name=\"{name}\" type=\"mesh\" mesh=\"{name}\" material=\"{mat}\" contype=\"0\" conaffinity=\"0\""));
        }
    }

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
            ("lot", st.road),
        ];
        let wet = wet.clamp(0.0, 1.0);
        let textures = super::textures::town_textures(st, self.spec.seed, wet);
        for t in &textures {
            let _ = writeln!(e.assets, "    <texture name=\"{}\" type=\"2d\" file=\"{}\"/>", t.name, t.file);
        }
        // The ground is a plane: texture repeats per metre (`texuniform`).
        let grass = format!(" texture=\"tex_grass\" texuniform=\"true\" texrepeat=\"{0} {0}\"", f(1.0 / super::textures::GRASS_M));
        for (name, c) in solid {
            let soaked = matches!(name, "road" | "sidewalk" | "curb" | "ground" | "lot");
            let (c, spec, shine) = if soaked {
                let k = 1.0 - 0.4 * wet;
                ([c[0] * k, c[1] * k, c[2] * k], 0.1 + 0.6 * wet, 0.2 + 0.7 * wet)
            } else {
                (c, 0.1, 0.2)
            };
            // Textured surfaces carry their colour in the texture; the material's rgba
            // (which multiplies it) keeps only the darkening of wetness.
            let (tex, c) = match name {
                "road" => (" texture=\"tex_asphalt\"", [1.0 - 0.4 * wet; 3]),
                // Parking strips: the road's asphalt, a shade paler.
                "lot" => (" texture=\"tex_asphalt\"", [1.0 - 0.4 * wet, 0.98 - 0.4 * wet, 0.95 - 0.4 * wet]),
                "sidewalk" => (" texture=\"tex_paving\"", [1.0 - 0.4 * wet; 3]),
                "ground" => (&*grass, [1.0 - 0.4 * wet; 3]),
                "foliage" => (" texture=\"tex_foliage\"", [1.0; 3]),
                "trunk" => (" texture=\"tex_bark\"", [1.0; 3]),
                _ => ("", c),
            };
            let _ = writeln!(
                e.assets,
                "    <material name=\"{name}\"{tex} rgba=\"{} 1\" specular=\"{}\" shininess=\"{}\"/>",
                rgb(c),
                f(spec),
                f(shine)
            );
        }
        for k in 0..st.facades.len() {
            for part in ["", "_ground"] {
                let _ = writeln!(
                    e.assets,
                    "    <material name=\"facade{k}{part}\" texture=\"tex_facade{k}{part}\" texrepeat=\"1 1\" specular=\"0.05\"/>"
                );
            }
        }
        let files: Vec<(String, Vec<u8>)> = textures.into_iter().map(|t| (t.file, t.png)).collect();

        // Ground: the only surface the wheels roll on.
        let b = self.bounds();
        let c = V2 { x: 0.5 * (b.min.x + b.max.x), y: 0.5 * (b.min.y + b.max.y) };
        e.geom(&format!(
            "name=\"ground\" type=\"plane\" pos=\"{} {} 0\" size=\"{} {} 50\" material=\"ground\" contype=\"0\" conaffinity=\"{STATIC_AFFINITY}\"",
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
                super::network::PieceKind::Sidewalk => walk.prism_uv(&p.poly, 0.0, ch, 1.0 / super::textures::PAVING_M),
                _ => road.prism_uv(&p.poly, 0.0, ROAD_TOP, 1.0 / super::textures::ASPHALT_M),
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
        let hidden = hidden();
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
        self.emit_furniture(&mut e, &self.props);
        MjcfParts { assets: e.assets, worldbody: e.body, geoms: e.geoms, files }
    }

    /// Furniture is drawn as a few merged meshes (one per facade material, one for all
    /// crowns, trunks, poles, housings): on llvmpipe each drawn geom costs a draw call, and
    /// hundreds of them dominate the frame time. What must collide (buildings, trunks,
    /// bushes, poles) also gets a hidden primitive in the collision group. Lamps stay
    /// separate geoms because the light cycles recolour them one by one.
    fn emit_props(&self, e: &mut Emitter, props: &Props) {
        let hidden = hidden();
        let drawn = "contype=\"0\" conaffinity=\"0\"";
        let st = &self.spec.style;
        let mut facades: Vec<Mesh> = st.facades.iter().map(|_| Mesh::default()).collect();
        let mut grounds: Vec<Mesh> = st.facades.iter().map(|_| Mesh::default()).collect();
        for (i, bd) in props.buildings.iter().enumerate() {
            facades[bd.facade].textured_box(
                &mut grounds[bd.facade],
                bd.centre,
                bd.dir,
                bd.half_len,
                bd.half_depth,
                bd.height,
                st.facades[bd.facade].repeat,
            );
            e.geom(&format!(
                "name=\"bldg_{i}\" type=\"box\" pos=\"{} {} {}\" size=\"{} {} {}\" quat=\"{}\" {hidden}",
                f(bd.centre.x),
                f(bd.centre.y),
                f(bd.height / 2.0),
                f(bd.half_len),
                f(bd.half_depth),
                f(bd.height / 2.0),
                yaw_quat(bd.dir.angle())
            ));
        }
        let kind = st.vegetation.kind;
        let mut crowns = Mesh::default();
        let mut trunks = Mesh::default();
        for (i, t) in props.trees.iter().enumerate() {
            let (x, y, h) = (t.pos.x, t.pos.y, t.height);
            if t.bush {
                crowns.ellipsoid([x, y, h / 2.0], [1.0, 1.0, h / 2.0]);
                e.geom(&format!(
                    "name=\"bush_{i}\" type=\"ellipsoid\" pos=\"{} {} {}\" size=\"1 1 {}\" {hidden}",
                    f(x),
                    f(y),
                    f(h / 2.0),
                    f(h / 2.0)
                ));
                continue;
            }
            // Texture coordinates from x, y only: the bark streaks run up the trunk.
            trunks.prism_uv(&octagon(t.pos, 0.15), 0.0, h * 0.6, 1.0 / super::textures::BARK_M);
            e.geom(&format!(
                "name=\"tree_{i}_trunk\" type=\"cylinder\" pos=\"{} {} {}\" size=\"0.15 {}\" {hidden}",
                f(x),
                f(y),
                f(h * 0.3),
                f(h * 0.3)
            ));
            match kind {
                TreeKind::Round => crowns.ellipsoid([x, y, h * 0.7], [h * 0.3; 3]),
                TreeKind::Conifer => crowns.ellipsoid([x, y, h * 0.58], [h * 0.16, h * 0.16, h * 0.42]),
            }
        }
        let ph = self.spec.lights.pole_height;
        let mut poles = Mesh::default();
        let mut housings = Mesh::default();
        for (k, tl) in props.lights.iter().enumerate() {
            poles.prism(&octagon(tl.pos, 0.1), 0.0, ph);
            e.geom(&format!(
                "name=\"tl{k}_pole\" type=\"cylinder\" pos=\"{} {} {}\" size=\"0.1 {}\" {hidden}",
                f(tl.pos.x),
                f(tl.pos.y),
                f(ph / 2.0),
                f(ph / 2.0)
            ));
            let head = tl.pos + tl.facing * 0.2;
            housings.prism(&ConvexPoly::rect(head, tl.facing, 0.17, 0.17), ph - 1.0, ph);
            let lamp = head + tl.facing * 0.17;
            for (j, colour) in ["red", "yellow", "green"].iter().enumerate() {
                e.geom(&format!(
                    "name=\"tl{k}_{colour}\" type=\"box\" pos=\"{} {} {}\" size=\"0.02 0.11 0.11\" quat=\"{}\" material=\"lamp_{colour}\" {drawn}",
                    f(lamp.x),
                    f(lamp.y),
                    f(ph - 0.18 - 0.3 * j as f64),
                    yaw_quat(tl.facing.angle())
                ));
            }
        }
        let mut merged: Vec<(String, &Mesh, String)> = facades
            .iter()
            .enumerate()
            .map(|(k, m)| (format!("bldg_facade{k}"), m, format!("facade{k}")))
            .chain(grounds.iter().enumerate().map(|(k, m)| (format!("bldg_ground{k}"), m, format!("facade{k}_ground"))))
            .collect();
        merged.push(("tree_crowns".into(), &crowns, "foliage".into()));
        merged.push(("tree_trunks".into(), &trunks, "trunk".into()));
        merged.push(("tl_poles".into(), &poles, "tl_pole".into()));
        merged.push(("tl_housings".into(), &housings, "tl_housing".into()));
        e.drawn_meshes(merged);
    }

    /// Lamps, kerb items, boundaries and parked cars: merged drawn meshes by material, and
    /// a hidden collision primitive for each solid thing. Names carry the class: `furn_`
    /// and `park_` are "other" (parked cars are scenery, not traffic).
    fn emit_furniture(&self, e: &mut Emitter, props: &Props) {
        let hidden = hidden();
        let mut merged: Vec<(String, Mesh, String)> = vec![];
        if let Some(fu) = &self.spec.furniture {
            let boundary_tex = if fu.boundary == super::spec::BoundaryKind::Hedge { " texture=\"tex_foliage\"" } else { "" };
            let _ = writeln!(
                e.assets,
                "    <material name=\"furn_boundary\"{boundary_tex} rgba=\"{} 1\" specular=\"0.05\"/>",
                rgb(fu.boundary_colour)
            );
            let _ = writeln!(e.assets, "    <material name=\"furn_lamp\" rgba=\"{} 1\" specular=\"0.3\" shininess=\"0.5\"/>", rgb(fu.lamp));
            e.assets.push_str("    <material name=\"furn_lamp_head\" rgba=\"0.92 0.9 0.8 1\" emission=\"0.4\"/>\n");
            e.assets.push_str("    <material name=\"furn_bin\" rgba=\"0.12 0.3 0.16 1\" specular=\"0.2\"/>\n");
            e.assets.push_str("    <material name=\"furn_hydrant\" rgba=\"0.72 0.1 0.08 1\" specular=\"0.3\"/>\n");
            self.emit_sidewalk_furniture(e, props, fu, &mut merged);
        }
        if !props.parked.is_empty() {
            for (k, c) in CAR_PAINT.iter().enumerate() {
                let _ =
                    writeln!(e.assets, "    <material name=\"park_paint{k}\" rgba=\"{} 1\" specular=\"0.5\" shininess=\"0.6\"/>", rgb(*c));
            }
            e.assets.push_str("    <material name=\"park_tyre\" rgba=\"0.05 0.05 0.05 1\"/>\n");
        }
        let mut strips = Mesh::default();
        for p in &props.parking_strips {
            strips.prism_uv(p, 0.0, ROAD_TOP, 1.0 / super::textures::ASPHALT_M);
        }
        let mut shells: Vec<Mesh> = CAR_PAINT.iter().map(|_| Mesh::default()).collect();
        let mut tyres = Mesh::default();
        for (i, p) in props.parked.iter().enumerate() {
            let dir = V2::from_angle(p.yaw);
            car_mesh(&mut shells[p.paint % CAR_PAINT.len()], &mut tyres, p.pos, dir);
            for (part, (c, size)) in ["body", "cabin"].iter().zip(CAR_BOXES) {
                let at = p.pos + dir * c[0] + dir.left() * c[1];
                e.geom(&format!(
                    "name=\"park_{i}_{part}\" type=\"box\" pos=\"{} {} {}\" size=\"{} {} {}\" quat=\"{}\" {hidden}",
                    f(at.x),
                    f(at.y),
                    f(c[2]),
                    f(size[0]),
                    f(size[1]),
                    f(size[2]),
                    yaw_quat(p.yaw)
                ));
            }
        }
        merged.push(("park_strips".into(), strips, "lot".into()));
        merged.push(("park_tyres".into(), tyres, "park_tyre".into()));
        merged.extend(shells.into_iter().enumerate().map(|(k, m)| (format!("park_shells{k}"), m, format!("park_paint{k}"))));
        e.drawn_meshes(merged.iter().map(|(n, m, mat)| (n.clone(), m, mat.clone())));
    }

    /// Lamps, bins, hydrants and boundaries: collision primitives now, drawn meshes into
    /// `merged`.
    fn emit_sidewalk_furniture(
        &self,
        e: &mut Emitter,
        props: &Props,
        fu: &super::spec::FurnitureSpec,
        merged: &mut Vec<(String, Mesh, String)>,
    ) {
        let hidden = hidden();
        let h = fu.lamp_height;
        let (mut lamps, mut heads) = (Mesh::default(), Mesh::default());
        for (i, l) in props.lamps.iter().enumerate() {
            lamps.prism(&octagon(l.pos, 0.08), 0.0, h);
            lamps.prism(&ConvexPoly::rect(l.pos + l.arm * 0.8, l.arm, 0.8, 0.04), h - 0.12, h - 0.04);
            heads.prism(&ConvexPoly::rect(l.pos + l.arm * 1.5, l.arm, 0.3, 0.14), h - 0.22, h - 0.08);
            e.geom(&format!(
                "name=\"furn_lamp{i}\" type=\"cylinder\" pos=\"{} {} {}\" size=\"0.08 {}\" {hidden}",
                f(l.pos.x),
                f(l.pos.y),
                f(h / 2.0),
                f(h / 2.0)
            ));
        }
        let (mut bins, mut hydrants) = (Mesh::default(), Mesh::default());
        for (i, k) in props.kerb_items.iter().enumerate() {
            let (x, y) = (f(k.pos.x), f(k.pos.y));
            match k.kind {
                super::props::KerbKind::Bin => {
                    let [hl, hw] = super::props::BIN_HALF;
                    bins.prism(&ConvexPoly::rect(k.pos, k.dir, hl, hw), 0.0, 1.0);
                    e.geom(&format!(
                        "name=\"furn_bin{i}\" type=\"box\" pos=\"{x} {y} 0.5\" size=\"{hl} {hw} 0.5\" quat=\"{}\" {hidden}",
                        yaw_quat(k.dir.angle())
                    ));
                }
                super::props::KerbKind::Hydrant => {
                    hydrants.prism(&octagon(k.pos, super::props::HYDRANT_R), 0.0, 0.6);
                    hydrants.prism(&octagon(k.pos, 0.09), 0.6, 0.78);
                    hydrants.prism(&ConvexPoly::rect(k.pos, k.dir, 0.22, 0.05), 0.38, 0.48);
                    e.geom(&format!(
                        "name=\"furn_hydrant{i}\" type=\"cylinder\" pos=\"{x} {y} 0.39\" size=\"{} 0.39\" {hidden}",
                        super::props::HYDRANT_R
                    ));
                }
            }
        }
        let mut bounds = Mesh::default();
        let bh = fu.boundary_height;
        for (i, b) in props.boundaries.iter().enumerate() {
            match fu.boundary {
                super::spec::BoundaryKind::Fence => {
                    // Posts about every 2 m and two rails: see-through, as a fence is.
                    let posts = b.half_len.ceil() as usize;
                    for k in 0..=posts {
                        let c = b.centre + b.dir * (-b.half_len + 2.0 * b.half_len * k as f64 / posts as f64);
                        bounds.prism(&ConvexPoly::rect(c, b.dir, 0.05, 0.05), 0.0, bh);
                    }
                    for z in [0.35 * bh, 0.85 * bh] {
                        bounds.prism(&ConvexPoly::rect(b.centre, b.dir, b.half_len, 0.03), z - 0.05, z + 0.05);
                    }
                }
                _ => bounds.prism_uv(&b.poly, 0.0, bh, 1.0 / super::textures::FOLIAGE_M),
            }
            e.geom(&format!(
                "name=\"furn_boundary{i}\" type=\"box\" pos=\"{} {} {}\" size=\"{} 0.15 {}\" quat=\"{}\" {hidden}",
                f(b.centre.x),
                f(b.centre.y),
                f(bh / 2.0),
                f(b.half_len),
                f(bh / 2.0),
                yaw_quat(b.dir.angle())
            ));
        }
        merged.push(("furn_lamps".into(), lamps, "furn_lamp".into()));
        merged.push(("furn_lamp_heads".into(), heads, "furn_lamp_head".into()));
        merged.push(("furn_bins".into(), bins, "furn_bin".into()));
        merged.push(("furn_hydrants".into(), hydrants, "furn_hydrant".into()));
        merged.push(("furn_boundaries".into(), bounds, "furn_boundary".into()));
    }

    /// A complete standalone model of the town (what `bench town mjcf` writes), its geom
    /// count, and the texture files it names (to be written next to it).
    pub fn to_mjcf(&self) -> (String, usize, Vec<(String, Vec<u8>)>) {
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
        (s, parts.geoms, parts.files)
    }
}
