//! A small worker pool: `jobs` threads take items in order, each with its own state
//! (worlds, a renderer, a driver: things that are not `Send` and are costly to build).
//! The first error stops the pool; results do not depend on which worker ran what.

use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

/// Runs `work(state, index, item)` for every item; `init` builds one state per worker.
/// `done(index, result)` is called, under a lock, as each item finishes. Returns the
/// first error, if any.
pub fn for_each<T: Sync, S, R, E: Send>(
    items: &[T],
    jobs: usize,
    init: impl Fn() -> Result<S, E> + Sync,
    work: impl Fn(&mut S, usize, &T) -> Result<R, E> + Sync,
    done: impl FnMut(usize, R) -> Result<(), E> + Send,
) -> Result<(), E> {
    let next = AtomicUsize::new(0);
    let failure: Mutex<Option<E>> = Mutex::new(None);
    let done = Mutex::new(done);
    let fail = |e: E| {
        failure.lock().expect("no worker panicked").get_or_insert(e);
    };
    std::thread::scope(|sc| {
        for _ in 0..jobs.max(1).min(items.len().max(1)) {
            sc.spawn(|| {
                let mut state = match init() {
                    Ok(s) => s,
                    Err(e) => return fail(e),
                };
                loop {
                    if failure.lock().expect("no worker panicked").is_some() {
                        return;
                    }
                    let k = next.fetch_add(1, Ordering::SeqCst);
                    let Some(item) = items.get(k) else { return };
                    let r = match work(&mut state, k, item) {
                        Ok(r) => r,
                        Err(e) => return fail(e),
                    };
                    if let Err(e) = (done.lock().expect("no worker panicked"))(k, r) {
                        return fail(e);
                    }
                }
            });
        }
    });
    match failure.into_inner().expect("no worker panicked") {
        Some(e) => Err(e),
        None => Ok(()),
    }
}
