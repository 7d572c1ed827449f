//! A headless OpenGL context from Mesa's OSMesa (llvmpipe): no display, no GPU. MuJoCo
//! renders into its own offscreen framebuffer inside this context.
//!
//! A GL context is current on one thread only, so `GlContext` is neither `Send` nor
//! `Sync`: each worker thread makes its own.

use std::ffi::c_void;
use std::marker::PhantomData;

#[link(name = "OSMesa")]
unsafe extern "C" {
    fn OSMesaCreateContextExt(format: u32, depth_bits: i32, stencil_bits: i32, accum_bits: i32, sharelist: *mut c_void) -> *mut c_void;
    fn OSMesaMakeCurrent(ctx: *mut c_void, buffer: *mut c_void, kind: u32, width: i32, height: i32) -> u8;
    fn OSMesaDestroyContext(ctx: *mut c_void);
}

const OSMESA_RGBA: u32 = 0x1908;

/// All GL work of the process goes through this lock. OSMesa's llvmpipe keeps one screen
/// for every context, and with two threads rendering at once a flush in one context
/// walked another's freed scene list (`lp_scene_is_resource_referenced` in Debian 12's
/// Mesa 22.3: a segfault every few to 20 minutes of a two-worker `bench run`). Renders are
/// therefore serialised; llvmpipe still rasterises each on all cores, and workers still
/// overlap physics, active depth and inference with each other's rendering.
static OSMESA: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Holds the process's GL lock (see `OSMESA`).
pub type GlGuard = std::sync::MutexGuard<'static, ()>;

pub fn lock() -> GlGuard {
    OSMESA.lock().unwrap_or_else(|p| p.into_inner())
}

thread_local! {
    /// The context current on this thread (made current only when another one is).
    static CURRENT: std::cell::Cell<usize> = const { std::cell::Cell::new(0) };
}
const GL_UNSIGNED_BYTE: u32 = 0x1401;

#[derive(Debug, thiserror::Error)]
pub enum GlError {
    #[error("OSMesa could not create a GL context (is libosmesa6 installed? run scripts/setup.sh)")]
    Create,
    #[error("OSMesa could not make its GL context current")]
    MakeCurrent,
}

pub struct GlContext {
    ctx: *mut c_void,
    // The default framebuffer OSMesa draws into; MuJoCo uses its own FBO, so it stays small.
    buffer: Vec<u8>,
    _not_send: PhantomData<*const ()>,
}

const BUF_W: usize = 64;
const BUF_H: usize = 64;

impl GlContext {
    /// A new context, current on this thread; the caller holds the GL lock.
    pub fn new(_lock: &GlGuard) -> Result<GlContext, GlError> {
        let (w, h) = (BUF_W, BUF_H);
        let mut buffer = vec![0u8; 4 * w * h];
        // SAFETY: plain C calls; the buffer outlives the context (both owned by self).
        unsafe {
            let ctx = OSMesaCreateContextExt(OSMESA_RGBA, 24, 8, 0, std::ptr::null_mut());
            if ctx.is_null() {
                return Err(GlError::Create);
            }
            if OSMesaMakeCurrent(ctx, buffer.as_mut_ptr().cast(), GL_UNSIGNED_BYTE, w as i32, h as i32) == 0 {
                OSMesaDestroyContext(ctx);
                return Err(GlError::MakeCurrent);
            }
            CURRENT.with(|c| c.set(ctx as usize));
            Ok(GlContext { ctx, buffer, _not_send: PhantomData })
        }
    }

    /// Makes this context current on the calling thread. A thread may own several
    /// contexts (a worker with worlds for several weathers); each render makes its own
    /// current first, so it never draws through another's.
    /// The caller holds the GL lock.
    pub fn make_current(&mut self, _lock: &GlGuard) -> Result<(), GlError> {
        if CURRENT.with(|c| c.get()) == self.ctx as usize {
            return Ok(());
        }
        // SAFETY: ctx and buffer are alive and owned by self; same thread (not Send).
        let ok = unsafe { OSMesaMakeCurrent(self.ctx, self.buffer.as_mut_ptr().cast(), GL_UNSIGNED_BYTE, BUF_W as i32, BUF_H as i32) };
        if ok == 0 {
            return Err(GlError::MakeCurrent);
        }
        CURRENT.with(|c| c.set(self.ctx as usize));
        Ok(())
    }
}

impl Drop for GlContext {
    fn drop(&mut self) {
        let _g = lock();
        CURRENT.with(|c| {
            if c.get() == self.ctx as usize {
                c.set(0);
            }
        });
        // SAFETY: ctx came from OSMesaCreateContextExt and is destroyed once.
        unsafe { OSMesaDestroyContext(self.ctx) };
    }
}
