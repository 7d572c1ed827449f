//! "Active" depth: ground-truth depth post-processed to look like a LiDAR-derived depth
//! map, as the paper does (protocol section 3): keep 1-100 m, quantise to 4 cm, inpaint
//! the pixels left without a value, then a median filter; and its 0..255 network channel.

/// Valid range (m) and quantisation step (m).
pub const MIN_M: f32 = 1.0;
pub const MAX_M: f32 = 100.0;
pub const STEP_M: f32 = 0.04;
/// Side of the square median filter (pixels).
pub const MEDIAN: usize = 5;

/// Active depth (m) from raw depth (m), both row-major `w` x `h`.
pub fn active_depth(raw: &[f32], w: usize, h: usize) -> Vec<f32> {
    assert_eq!(raw.len(), w * h);
    // 1. Range gate and quantisation; NaN marks a hole.
    let mut d: Vec<f32> =
        raw.iter().map(|&v| if v.is_finite() && (MIN_M..=MAX_M).contains(&v) { (v / STEP_M).round() * STEP_M } else { f32::NAN }).collect();
    inpaint(&mut d, w, h);
    median(&d, w, h, MEDIAN)
}

/// Fills holes (NaN) from their valid 8-neighbours, ring by ring inwards: each pass gives
/// every hole that touches a value the mean of the values it touches. Passes read the
/// previous pass only, so the result does not depend on scan order. An image with no
/// valid pixel at all becomes MAX_M everywhere.
pub fn inpaint(d: &mut [f32], w: usize, h: usize) {
    if d.iter().all(|v| v.is_nan()) {
        d.fill(MAX_M);
        return;
    }
    // Only the holes are visited, pass after pass; each pass fills from the values of
    // the previous one (new values are written after the pass).
    let mut holes: Vec<usize> = (0..w * h).filter(|&i| d[i].is_nan()).collect();
    let mut filled: Vec<(usize, f32)> = Vec::with_capacity(holes.len());
    while !holes.is_empty() {
        filled.clear();
        holes.retain(|&i| {
            let (x, y) = ((i % w) as i32, (i / w) as i32);
            let (mut s, mut n) = (0.0f32, 0);
            for dy in -1i32..=1 {
                for dx in -1i32..=1 {
                    let (xx, yy) = (x + dx, y + dy);
                    if (dx, dy) == (0, 0) || xx < 0 || yy < 0 || xx >= w as i32 || yy >= h as i32 {
                        continue;
                    }
                    let v = d[yy as usize * w + xx as usize];
                    if !v.is_nan() {
                        s += v;
                        n += 1;
                    }
                }
            }
            if n > 0 {
                filled.push((i, s / n as f32));
                false
            } else {
                true
            }
        });
        for &(i, v) in &filled {
            d[i] = v;
        }
    }
}

/// Square median filter of side `k` (odd), clamping at the borders.
pub fn median(d: &[f32], w: usize, h: usize, k: usize) -> Vec<f32> {
    let r = (k / 2) as i32;
    // A fixed window on the stack and clamped indices precomputed per row and column: this
    // runs on every pixel of every depth image of a dataset. Depths are positive, so their
    // bit patterns order like the values and the selection compares integers.
    debug_assert!(d.iter().all(|v| *v >= 0.0));
    let mut win = [0u32; 49];
    let n = k * k;
    assert!(n <= win.len(), "median window {k} x {k} is larger than 7 x 7");
    let cols: Vec<Vec<usize>> = (0..w as i32).map(|x| (-r..=r).map(|dx| (x + dx).clamp(0, w as i32 - 1) as usize).collect()).collect();
    let mut out = vec![0.0; w * h];
    for y in 0..h as i32 {
        let rows: Vec<usize> = (-r..=r).map(|dy| (y + dy).clamp(0, h as i32 - 1) as usize * w).collect();
        for x in 0..w {
            let mut i = 0;
            for &ry in &rows {
                for &cx in &cols[x] {
                    win[i] = d[ry + cx].to_bits();
                    i += 1;
                }
            }
            let mid = n / 2;
            let (_, m, _) = win[..n].select_nth_unstable(mid);
            out[y as usize * w + x] = f32::from_bits(*m);
        }
    }
    out
}

/// Active depth as the network channel, from raw depth of a w x h image.
pub fn active_channel(raw: &[f32], w: usize, h: usize) -> Vec<u8> {
    to_channel(&active_depth(raw, w, h))
}

/// The fine network channel of `d-fine` models: the same scale as `to_channel` (0 m -> 0,
/// 100 m -> 255) without the rounding to 256 levels, so the 4 cm steps of active depth
/// survive (the uint8 channel's 0.39 m steps leave a 15 cm curb at 5 m under half a
/// level). From raw depth (m) of a w x h image.
pub fn active_fine_channel(raw: &[f32], w: usize, h: usize) -> Vec<f32> {
    active_depth(raw, w, h).iter().map(|&v| (v / MAX_M).clamp(0.0, 1.0) * 255.0).collect()
}

/// `active_fine_channel` of a dataset's raw depth (`depth_m`, uint16 mm), as training and
/// offline scoring read it.
pub fn active_fine_channel_mm(mm: &[u16], w: usize, h: usize) -> Vec<f32> {
    active_fine_channel(&mm.iter().map(|&v| v as f32 / 1000.0).collect::<Vec<_>>(), w, h)
}

/// The network channel: 0 m -> 0, 100 m -> 255, linear, clamped.
pub fn to_channel(d: &[f32]) -> Vec<u8> {
    d.iter().map(|&v| ((v / MAX_M).clamp(0.0, 1.0) * 255.0).round() as u8).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn range_gate_quantise_and_inpaint() {
        // 3x3: centre too near (0.5 m) and one corner too far (500 m) become holes and are
        // filled from their neighbours; values snap to 4 cm.
        let raw = [10.01, 10.01, 10.01, 10.01, 0.5, 10.01, 10.01, 10.01, 500.0];
        let mut d: Vec<f32> =
            raw.iter().map(|&v| if (MIN_M..=MAX_M).contains(&v) { (v / STEP_M).round() * STEP_M } else { f32::NAN }).collect();
        assert!(d[4].is_nan() && d[8].is_nan());
        inpaint(&mut d, 3, 3);
        assert!(d.iter().all(|v| (v - 10.0).abs() < 1e-4), "{d:?}");
        let a = active_depth(&raw, 3, 3);
        assert!(a.iter().all(|v| (v - 10.0).abs() < 1e-4), "{a:?}");
    }

    #[test]
    fn median_removes_a_speck_and_keeps_an_edge() {
        let (w, h) = (9, 9);
        let mut d: Vec<f32> = (0..w * h).map(|i| if i % w < 4 { 5.0 } else { 20.0 }).collect();
        d[4 * w + 6] = 2.0; // a speck inside the 20 m half
        let m = median(&d, w, h, 5);
        assert_eq!(m[4 * w + 6], 20.0);
        assert_eq!(m[4 * w + 1], 5.0);
        assert_eq!(m[4 * w + 7], 20.0);
    }

    #[test]
    fn all_holes_become_far_and_channel_maps_0_to_100_m() {
        let a = active_depth(&[f32::INFINITY; 4], 2, 2);
        assert_eq!(a, vec![MAX_M; 4]);
        assert_eq!(to_channel(&[0.0, 50.0, 100.0, 300.0]), vec![0, 128, 255, 255]);
    }
}
