//! Learning: the CIL networks of the paper (protocol sections 8 and 9) in tch. The
//! variants are data (`Variant`: which inputs feed which perception tower, and where the
//! towers are fused), built by one network definition (`net`).

pub mod data;
pub mod net;
pub mod train;

/// Tests in this crate run on parallel threads of one process, and torch's random
/// generator (weight init, dropout) is global: tests that draw from it take this lock,
/// so a seeded training run is not disturbed by another test's draws.
#[cfg(test)]
pub(crate) static TORCH_RNG: std::sync::Mutex<()> = std::sync::Mutex::new(());

#[cfg(test)]
pub(crate) fn torch_rng() -> std::sync::MutexGuard<'static, ()> {
    TORCH_RNG.lock().unwrap_or_else(|p| p.into_inner())
}
