//! Offscreen rendering of RGB, metric depth and class segmentation through MuJoCo's
//! `mjr_*` calls on an OSMesa context. Multisampling is off; shadows are drawn where the
//! model's sun casts them (the sun weathers) and fog only when the weather has fog. Each
//! render culls the scene to what can reach a pixel (`Renderer::cull`,
//! docs/benchmark.md "Culling").
//!
//! The network view (`View::Network`) renders straight at the CIL crop's field of view:
//! the crop (rows 115-510 of 800x600) is anisotropically resized to 200x88, which a GL
//! projection cannot do, so we render 200x99 square pixels over the crop's frustum and
//! resample the rows to 88. `tests/sensors.rs` checks it against crop + resize of a
//! full 800x600 render.

use super::camera::{CROP_BOTTOM, CROP_TOP, CameraMount, FULL_H, FULL_W, NET_H, NET_W, crop_tangents};
use super::gl::{GlContext, GlError};
use super::seg::{SegClass, class_table};
use mujoco_rs::mujoco_c::{mjvGLCamera, mjvLight};
use mujoco_rs::prelude::*;
use mujoco_rs::wrappers::mj_model::traits::ModelType;

#[derive(Debug, thiserror::Error)]
pub enum SensorError {
    #[error(transparent)]
    Gl(#[from] GlError),
    #[error("image {width}x{height} is larger than the offscreen buffer {max_w}x{max_h}")]
    TooLarge { width: u32, height: u32, max_w: u32, max_h: u32 },
    #[error("camera {0} does not exist in the model")]
    NoCamera(usize),
    #[error("reading pixels failed: {0}")]
    Read(String),
    #[error(transparent)]
    Png(#[from] super::png::PngError),
}

/// Which images to produce.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Want {
    pub rgb: bool,
    pub depth: bool,
    pub seg: bool,
}

impl Want {
    pub const ALL: Want = Want { rgb: true, depth: true, seg: true };
    pub const RGBD: Want = Want { rgb: true, depth: true, seg: false };
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum View {
    /// The camera's own 4:3 view at any size (800x600 is the protocol's image).
    Full { width: u32, height: u32 },
    /// The 200x88 network input: the CIL crop of the full view.
    Network,
}

/// Row-major images, top row first. Empty vectors for what was not wanted.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Images {
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<u8>,
    /// Distance along the camera axis (m).
    pub depth: Vec<f32>,
    /// `SegClass` ids.
    pub seg: Vec<u8>,
}

/// Height of the square-pixel render behind the network view.
const NET_RENDER_H: u32 = 99;

pub struct Renderer {
    // Freed in `drop`, under the GL lock with this renderer's context current.
    ctx: std::mem::ManuallyDrop<MjrContext>,
    scene: MjvScene,
    opt: MjvOption,
    pert: MjvPerturb,
    classes: Vec<SegClass>,
    fog: bool,
    rgb_buf: Vec<u8>,
    depth_buf: Vec<f32>,
    /// Per geom: an rgba and emission that replace the model's in RGB (traffic lamps).
    colours: Vec<Option<([f32; 4], f32)>>,
    /// Hand MuJoCo only the geoms that can reach a pixel (`cull`); off only to measure.
    culling: bool,
    /// Scene geoms before and after culling, summed over renders (`benches/render.rs`
    /// and the culling test read it).
    pub geoms_seen: (u64, u64),
    // Dropped last: the GL context must outlive everything MuJoCo made in it.
    gl: GlContext,
}

impl Drop for Renderer {
    fn drop(&mut self) {
        // MuJoCo frees its GL objects in whatever context is current: make it ours.
        let g = super::gl::lock();
        let _ = self.gl.make_current(&g);
        // SAFETY: dropped once, here; never used after.
        unsafe { std::mem::ManuallyDrop::drop(&mut self.ctx) };
    }
}

/// What the world tells the renderer each frame: whether its weather has fog, and the
/// geoms whose colours change (traffic lamps: geom id, rgba, emission).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SceneState {
    pub fog: bool,
    pub colours: Vec<(usize, [f32; 4], f32)>,
}

impl Renderer {
    /// A renderer for `model` on this thread. `fog` enables the model's fog.
    pub fn new(model: &MjModel, fog: bool) -> Result<Renderer, SensorError> {
        let g = super::gl::lock();
        let gl = GlContext::new(&g)?;
        // SAFETY: the OSMesa context is current on this thread and lives in `self`,
        // dropped after the MuJoCo context.
        let mut ctx = unsafe { MjrContext::new(model) };
        ctx.offscreen();
        let scene = MjvScene::new(model, 20_000);
        let n = (FULL_W * FULL_H) as usize;
        drop(g);
        Ok(Renderer {
            ctx: std::mem::ManuallyDrop::new(ctx),
            scene,
            opt: {
                let mut o = MjvOption::default();
                o.geomgroup[super::EGO_GROUP as usize] = 0;
                o
            },
            pert: MjvPerturb::default(),
            classes: class_table(model),
            fog,
            rgb_buf: vec![0; 3 * n],
            depth_buf: vec![0.0; n],
            colours: vec![None; model.ffi().ngeom as usize],
            culling: true,
            geoms_seen: (0, 0),
            gl,
        })
    }

    /// A renderer whose sun shadow map is `size` texels a side in place of the model's
    /// `visual/quality/shadowsize` (`world::SHADOW_SIZE` in the sun weathers), for
    /// measuring what the shadow pass costs at each size (`cargo bench --bench render`).
    /// The context is made from a copy of the model; it keeps no pointer to it.
    pub fn with_shadow_size(model: &MjModel, fog: bool, size: u32) -> Result<Renderer, SensorError> {
        let mut m = model.clone();
        // SAFETY: one plain field of the copy, read when the context is made from it.
        unsafe { m.ffi_mut() }.vis.quality.shadowsize = size as i32;
        Renderer::new(&m, fog)
    }

    /// The half-width (m) of the box around the car that the sun's shadow map covers:
    /// the model's extent times `visual/map/shadowclip` (100 m x 0.175 in the composed
    /// worlds). The cull reads it too, so casters outside a smaller box are dropped.
    pub fn shadow_clip_m(&self) -> f32 {
        self.ctx.ffi().shadowClip
    }

    /// Sets what `shadow_clip_m` reads, for the next frames.
    pub fn set_shadow_clip_m(&mut self, metres: f32) {
        // SAFETY: a plain field of the context, read by each shadowed render.
        unsafe { self.ctx.ffi_mut() }.shadowClip = metres;
    }

    /// Colours for some geoms in the RGB images from now on: (geom id, rgba, emission).
    /// The world's lamp states go through here (`World::lamp_colours`).
    pub fn set_geom_colours(&mut self, colours: &[(usize, [f32; 4], f32)]) {
        for (g, rgba, e) in colours {
            if let Some(slot) = self.colours.get_mut(*g) {
                *slot = Some((*rgba, *e));
            }
        }
    }

    /// Whether to cull the scene to what the camera and the sun's shadow map can see
    /// (on by default; the images are the same either way, `tests/sensors.rs`).
    pub fn set_culling(&mut self, on: bool) {
        self.culling = on;
    }

    /// Fog and lamp colours from the world's state (`World::scene_state`).
    pub fn set_state(&mut self, s: &SceneState) {
        self.fog = s.fog;
        self.set_geom_colours(&s.colours);
    }

    pub fn render<M: ModelType>(
        &mut self,
        data: &mut MjData<M>,
        camera: usize,
        view: View,
        want: Want,
        mount: &CameraMount,
    ) -> Result<Images, SensorError> {
        // One render at a time in the process (see `sensors::gl::OSMESA`).
        let g = super::gl::lock();
        self.gl.make_current(&g)?;
        if camera >= data.model().ffi().ncam as usize {
            return Err(SensorError::NoCamera(camera));
        }
        let (w, h) = match view {
            View::Full { width, height } => (width, height),
            View::Network => (NET_W, NET_RENDER_H),
        };
        if w > FULL_W || h > FULL_H || w == 0 || h == 0 {
            return Err(SensorError::TooLarge { width: w, height: h, max_w: FULL_W, max_h: FULL_H });
        }
        let mut cam = MjvCamera::new_fixed(camera);
        self.scene.update(data, &self.opt, &self.pert, &mut cam);
        let (near, far) = {
            let c = &self.scene.ffi().camera[0];
            (c.frustum_near as f64, c.frustum_far as f64)
        };
        if view == View::Network {
            self.network_frustum(near, mount);
        }
        {
            // SAFETY: flags are plain bytes indexed by mjtRndFlag.
            let f = &mut unsafe { self.scene.ffi_mut() }.flags;
            // Shadows where the model has a shadow-casting light (the sun weathers).
            f[MjtRndFlag::mjRND_SHADOW as usize] = 1;
            f[MjtRndFlag::mjRND_REFLECTION as usize] = 0;
            f[MjtRndFlag::mjRND_FOG as usize] = self.fog as u8;
            f[MjtRndFlag::mjRND_SEGMENT as usize] = 0;
            f[MjtRndFlag::mjRND_IDCOLOR as usize] = 0;
        }
        // After the flags: whether the shadow map is drawn decides what it needs.
        self.cull(w, h);
        self.recolour();
        let vp = MjrRectangle { left: 0, bottom: 0, width: w as i32, height: h as i32 };
        let n = (w * h) as usize;
        let mut out = Images { width: w, height: h, ..Default::default() };
        if want.rgb || want.depth {
            self.scene.render(&vp, &self.ctx);
            self.ctx
                .read_pixels(Some(&mut self.rgb_buf[..3 * n]), Some(&mut self.depth_buf[..n]), &vp)
                .map_err(|e| SensorError::Read(e.to_string()))?;
            if want.rgb {
                out.rgb = flip_rows(&self.rgb_buf[..3 * n], w, h, 3);
            }
            if want.depth {
                // Window depth d in [0, 1] back to eye distance along the axis.
                let lin: Vec<f32> = self.depth_buf[..n].iter().map(|&d| (near * far / (far - d as f64 * (far - near))) as f32).collect();
                out.depth = flip_rows(&lin, w, h, 1);
            }
        }
        if want.seg {
            // Weather effects are not objects: redo the scene without them.
            let mut opt = self.opt.clone();
            opt.geomgroup[super::WEATHER_GROUP as usize] = 0;
            self.scene.update(data, &opt, &self.pert, &mut cam);
            if view == View::Network {
                self.network_frustum(near, mount);
            }
            {
                let f = &mut unsafe { self.scene.ffi_mut() }.flags;
                f[MjtRndFlag::mjRND_SEGMENT as usize] = 1;
                f[MjtRndFlag::mjRND_IDCOLOR as usize] = 1;
                f[MjtRndFlag::mjRND_FOG as usize] = 0;
                f[MjtRndFlag::mjRND_SHADOW as usize] = 0;
            }
            self.cull(w, h);
            self.scene.render(&vp, &self.ctx);
            self.ctx.read_pixels(Some(&mut self.rgb_buf[..3 * n]), None, &vp).map_err(|e| SensorError::Read(e.to_string()))?;
            let sc = self.scene.ffi();
            let ngeom = sc.ngeom as usize;
            // SAFETY: the scene holds `ngeom` geoms at `geoms`.
            let geoms = unsafe { std::slice::from_raw_parts(sc.geoms, ngeom) };
            let lut: Vec<u8> = geoms
                .iter()
                .map(|g| {
                    if g.objtype == MjtObj::mjOBJ_GEOM as i32 && g.objid >= 0 && (g.objid as usize) < self.classes.len() {
                        self.classes[g.objid as usize] as u8
                    } else {
                        SegClass::Other as u8
                    }
                })
                .collect();
            let ids: Vec<u8> = self.rgb_buf[..3 * n]
                .chunks_exact(3)
                .map(|p| {
                    let id = p[0] as usize | (p[1] as usize) << 8 | (p[2] as usize) << 16;
                    if id == 0 { SegClass::Other as u8 } else { lut.get(id - 1).copied().unwrap_or(SegClass::Other as u8) }
                })
                .collect();
            out.seg = flip_rows(&ids, w, h, 1);
        }
        if view == View::Network {
            out = resample_rows_to_crop(&out, mount);
        }
        Ok(out)
    }
}

impl Renderer {
    /// Drop the scene geoms that cannot reach a pixel of this `w` x `h` render, so that
    /// MuJoCo's passes (colour; with the sun also the shadow map and the shadowed
    /// colour pass) draw only what can be seen: a geom is kept when its bounding sphere
    /// meets the camera's frustum, or, when a light casts shadows, the box its shadow
    /// map covers (a caster outside the view can shade what is in it). Planes and
    /// anything without a bound are kept. The kept geoms keep their order, and their
    /// segmentation ids are renumbered to their new places, so every drawn pixel is
    /// what the whole scene gives.
    fn cull(&mut self, w: u32, h: u32) {
        // SAFETY: the scene holds `ngeom` initialised geoms at `geoms`; they are only
        // reordered within that range.
        let sc = unsafe { self.scene.ffi_mut() };
        let n = sc.ngeom as usize;
        self.geoms_seen.0 += n as u64;
        if !self.culling {
            self.geoms_seen.1 += n as u64;
            return;
        }
        let cam = View3::camera(&sc.camera[0], w, h);
        let shadow_on = sc.flags[MjtRndFlag::mjRND_SHADOW as usize] != 0 && self.ctx.ffi().shadowFBO != 0;
        let shadows: Vec<ShadowBox> = (0..sc.nlight as usize)
            .filter(|&i| shadow_on && sc.lights[i].castshadow != 0)
            .map(|i| ShadowBox::of(&sc.lights[i], self.ctx.ffi().shadowClip, &sc.camera[0]))
            .collect();
        let geoms = unsafe { std::slice::from_raw_parts_mut(sc.geoms, n) };
        let mut kept = 0;
        for i in 0..n {
            let g = &geoms[i];
            let r = g.modelrbound as f64;
            let keep = g.type_ == MjtGeom::mjGEOM_PLANE as i32
                || r.is_nan()
                || r <= 0.0
                || g.objtype != MjtObj::mjOBJ_GEOM as i32
                || cam.meets(g.pos, r)
                || shadows.iter().any(|s| s.meets(g.pos, r));
            if keep {
                if kept != i {
                    geoms[kept] = geoms[i].clone();
                }
                geoms[kept].segid = kept as i32;
                kept += 1;
            }
        }
        sc.ngeom = kept as i32;
        self.geoms_seen.1 += kept as u64;
    }

    fn recolour(&mut self) {
        // SAFETY: the scene holds `ngeom` initialised geoms at `geoms`; only colours change.
        let sc = unsafe { self.scene.ffi_mut() };
        let geoms = unsafe { std::slice::from_raw_parts_mut(sc.geoms, sc.ngeom as usize) };
        for g in geoms {
            if g.objtype == MjtObj::mjOBJ_GEOM as i32
                && let Some(Some((rgba, e))) = self.colours.get(g.objid as usize)
            {
                g.rgba = *rgba;
                g.emission = *e;
            }
        }
    }

    /// Square pixels over the CIL crop: half-width tan(hfov/2), vertical span to match
    /// the 99 rendered rows, centred on the crop. Applied after every scene update,
    /// which resets the projection.
    fn network_frustum(&mut self, near: f64, mount: &CameraMount) {
        let (r_top, span) = network_render_rows(mount);
        // SAFETY: only the projection of the two scene cameras is changed.
        let sc = unsafe { self.scene.ffi_mut() };
        for c in sc.camera.iter_mut() {
            c.frustum_top = (near * r_top) as f32;
            c.frustum_bottom = (near * (r_top - span)) as f32;
            c.frustum_center = 0.0;
        }
    }
}

/// A perspective camera's frustum as `mjr_render` sets it up (`setView`): the half
/// width is the scene's or, when that is 0, the viewport's aspect times the height.
struct View3 {
    pos: [f64; 3],
    axes: [[f64; 3]; 3],
    left: f64,
    right: f64,
    bottom: f64,
    top: f64,
    near: f64,
    far: f64,
}

/// Slack (m) on every bound test, far above f32 rounding at town scale.
const CULL_SLACK: f64 = 0.05;

fn v3(a: [f32; 3]) -> [f64; 3] {
    [a[0] as f64, a[1] as f64, a[2] as f64]
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

impl View3 {
    fn camera(c: &mjvGLCamera, w: u32, h: u32) -> View3 {
        let (fwd, up) = (v3(c.forward), v3(c.up));
        let (top, bottom) = (c.frustum_top as f64, c.frustum_bottom as f64);
        let half = if c.frustum_width != 0.0 { c.frustum_width as f64 } else { 0.5 * w as f64 / h as f64 * (top - bottom) };
        let centre = c.frustum_center as f64;
        View3 {
            pos: v3(c.pos),
            axes: [cross(fwd, up), up, fwd],
            left: centre - half,
            right: centre + half,
            bottom,
            top,
            near: c.frustum_near as f64,
            far: c.frustum_far as f64,
        }
    }

    /// Whether the sphere at `p` of radius `r` may meet the frustum (a plane test per
    /// side: conservative near the frustum's edges and corners, never wrong inside).
    fn meets(&self, p: [f32; 3], r: f64) -> bool {
        let d = sub(v3(p), self.pos);
        let (x, y, z) = (dot(d, self.axes[0]), dot(d, self.axes[1]), dot(d, self.axes[2]));
        let r = r + CULL_SLACK;
        let n = self.near;
        // Side planes through the eye: (edge, near) spans each one's direction.
        let out = |a: f64, edge: f64, sign: f64| sign * (a * n - edge * z) / (n * n + edge * edge).sqrt() > r;
        !(z < n - r
            || z > self.far + r
            || out(x, self.right, 1.0)
            || out(x, self.left, -1.0)
            || out(y, self.top, 1.0)
            || out(y, self.bottom, -1.0))
    }
}

/// The volume a directional light's shadow map covers (`mjr_render`: an orthographic
/// box of half side `shadowClip` about the light's axis, between the camera's near and
/// far distances along it), bounded by the cylinder around that box.
struct ShadowBox {
    pos: [f64; 3],
    dir: [f64; 3],
    radius: f64,
    near: f64,
    far: f64,
    /// A spot light's map is a cone: everything is kept (none of the weathers has one).
    spot: bool,
}

impl ShadowBox {
    fn of(l: &mjvLight, clip: f32, cam: &mjvGLCamera) -> ShadowBox {
        let dir = v3(l.dir);
        let len = dot(dir, dir).sqrt().max(1e-12);
        ShadowBox {
            pos: v3(l.pos),
            dir: [dir[0] / len, dir[1] / len, dir[2] / len],
            radius: clip as f64 * std::f64::consts::SQRT_2,
            near: cam.frustum_near as f64,
            far: cam.frustum_far as f64,
            spot: l.type_ != MjtLightType::mjLIGHT_DIRECTIONAL as i32,
        }
    }

    fn meets(&self, p: [f32; 3], r: f64) -> bool {
        if self.spot {
            return true;
        }
        let d = sub(v3(p), self.pos);
        let along = dot(d, self.dir);
        let across = (dot(d, d) - along * along).max(0.0).sqrt();
        let r = r + CULL_SLACK;
        along >= self.near - r && along <= self.far + r && across <= self.radius + r
    }
}

/// Top (tangent units, y up) and vertical span of the 200x99 square-pixel render behind
/// the network view, centred on the CIL crop.
fn network_render_rows(mount: &CameraMount) -> (f64, f64) {
    let (top, bottom) = crop_tangents(mount);
    let half_w = (mount.hfov_deg.to_radians() / 2.0).tan();
    let span = 2.0 * half_w * NET_RENDER_H as f64 / NET_W as f64;
    (0.5 * (top + bottom) + span / 2.0, span)
}

fn flip_rows<T: Copy>(src: &[T], w: u32, h: u32, ch: usize) -> Vec<T> {
    let row = w as usize * ch;
    let mut out = Vec::with_capacity(src.len());
    for y in (0..h as usize).rev() {
        out.extend_from_slice(&src[y * row..(y + 1) * row]);
    }
    out
}

/// From the 200x99 square-pixel render to the 200x88 network view: each output row's
/// centre, in tangent units of the crop, is sampled from the render (linear between rows
/// for RGB and depth, nearest for classes).
fn resample_rows_to_crop(img: &Images, mount: &CameraMount) -> Images {
    let (top, bottom) = crop_tangents(mount);
    let (r_top, span) = network_render_rows(mount);
    let src_h = img.height as usize;
    let w = img.width as usize;
    let rows: Vec<(usize, usize, f32)> = (0..NET_H as usize)
        .map(|r| {
            let t = top - (r as f64 + 0.5) * (top - bottom) / NET_H as f64;
            let s = ((r_top - t) / span * src_h as f64 - 0.5).clamp(0.0, (src_h - 1) as f64);
            let s0 = s.floor() as usize;
            let s1 = (s0 + 1).min(src_h - 1);
            (s0, s1, (s - s0 as f64) as f32)
        })
        .collect();
    let lerp_u8 = |src: &[u8], ch: usize| -> Vec<u8> {
        let mut out = Vec::with_capacity(NET_H as usize * w * ch);
        for &(a, b, f) in &rows {
            for i in 0..w * ch {
                let (p, q) = (src[a * w * ch + i] as f32, src[b * w * ch + i] as f32);
                out.push((p + (q - p) * f).round() as u8);
            }
        }
        out
    };
    let mut out = Images { width: img.width, height: NET_H, ..Default::default() };
    if !img.rgb.is_empty() {
        out.rgb = lerp_u8(&img.rgb, 3);
    }
    if !img.depth.is_empty() {
        for &(a, b, f) in &rows {
            for x in 0..w {
                let (p, q) = (img.depth[a * w + x], img.depth[b * w + x]);
                out.depth.push(p + (q - p) * f);
            }
        }
    }
    if !img.seg.is_empty() {
        for &(a, b, f) in &rows {
            let src = if f < 0.5 { a } else { b };
            out.seg.extend_from_slice(&img.seg[src * w..(src + 1) * w]);
        }
    }
    out
}

/// The reference network view: crop rows [115, 510) of a full 800x600 image and resize
/// to 200x88 bilinearly (sampling at pixel centres), as the CIL code does.
pub fn crop_and_resize(full: &Images) -> Images {
    assert_eq!((full.width, full.height), (FULL_W, FULL_H), "crop_and_resize needs an 800x600 image");
    let (w, h) = (FULL_W as usize, FULL_H as usize);
    let crop_h = (CROP_BOTTOM - CROP_TOP) as f64;
    let sample = |ox: usize, oy: usize| {
        let sx = ((ox as f64 + 0.5) * w as f64 / NET_W as f64 - 0.5).clamp(0.0, (w - 1) as f64);
        let sy = (CROP_TOP as f64 + (oy as f64 + 0.5) * crop_h / NET_H as f64 - 0.5).clamp(0.0, (h - 1) as f64);
        (sx, sy)
    };
    let mut out = Images { width: NET_W, height: NET_H, ..Default::default() };
    for oy in 0..NET_H as usize {
        for ox in 0..NET_W as usize {
            let (sx, sy) = sample(ox, oy);
            let (x0, y0) = (sx.floor() as usize, sy.floor() as usize);
            let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
            let (fx, fy) = (sx - x0 as f64, sy - y0 as f64);
            let bil = |get: &dyn Fn(usize, usize) -> f64| {
                let top = get(x0, y0) * (1.0 - fx) + get(x1, y0) * fx;
                let bot = get(x0, y1) * (1.0 - fx) + get(x1, y1) * fx;
                top * (1.0 - fy) + bot * fy
            };
            if !full.rgb.is_empty() {
                for c in 0..3 {
                    out.rgb.push(bil(&|x, y| full.rgb[(y * w + x) * 3 + c] as f64).round() as u8);
                }
            }
            if !full.depth.is_empty() {
                out.depth.push(bil(&|x, y| full.depth[y * w + x] as f64) as f32);
            }
            if !full.seg.is_empty() {
                out.seg.push(full.seg[sy.round() as usize * w + sx.round() as usize]);
            }
        }
    }
    out
}
