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
    // Depths are positive, so their bit patterns order like the values (the selection
    // compares integers), and min/max return one of their inputs' bits exactly.
    debug_assert!(d.iter().all(|v| *v >= 0.0));
    if k == MEDIAN { median5(d, w, h) } else { median_by_selection(d, w, h, k) }
}

/// `median` by selecting each pixel's middle value, for any odd `k` up to 7.
fn median_by_selection(d: &[f32], w: usize, h: usize, k: usize) -> Vec<f32> {
    let r = (k / 2) as i32;
    let mut win = [0u32; 49];
    let n = k * k;
    assert!(n <= win.len(), "median window {k} x {k} is larger than 7 x 7");
    let cols = clamped(w, r);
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
            let (_, m, _) = win[..n].select_nth_unstable(n / 2);
            out[y as usize * w + x] = f32::from_bits(*m);
        }
    }
    out
}

/// Per column x of a row `w` wide, the columns of its window of radius `r`, clamped.
fn clamped(w: usize, r: i32) -> Vec<Vec<usize>> {
    (0..w as i32).map(|x| (-r..=r).map(|dx| (x + dx).clamp(0, w as i32 - 1) as usize).collect()).collect()
}

/// The 5 x 5 median of every pixel, the same bits as `median`'s selection, as fixed
/// networks of min/max comparators run on a whole row at once (a wire is one value of
/// every pixel's window), which the compiler turns into vector min/max. Each row first
/// sorts its five-row column at every (clamped) x, once for the five windows that share
/// it, then copies the window's 25 values out of the sorted columns as contiguous
/// slices (wire `5 dx + r` is rank r of column x + dx - 2) and runs the comparators
/// that the median still needs once its columns are sorted (`median25_network`). It
/// runs on every frame a depth-reading driver sees, once per camera: 0.46 ms an image of
/// 200 x 88 against 0.84 for the earlier network on unsorted windows gathered pixel by
/// pixel (rendered images; the whole of `active_channel` 0.71-0.80 ms against
/// 1.16-1.19 in `cargo bench --bench inference`; 2-core AMD EPYC with AVX2,
/// results/issue38-probes/active-depth/).
fn median5(d: &[f32], w: usize, h: usize) -> Vec<f32> {
    let (sort5, net) = median25_network();
    let pw = w + 4;
    // Each row clamped two pixels out on both sides, so that every window column is a
    // plain offset into it.
    let mut padded = vec![0u32; h * pw];
    for (src, dst) in d.chunks_exact(w).zip(padded.chunks_exact_mut(pw)) {
        for (x, v) in dst.iter_mut().enumerate() {
            *v = src[x.saturating_sub(2).min(w - 1)].to_bits();
        }
    }
    let mut out = vec![0.0; w * h];
    let mut cols = vec![0u32; 5 * pw];
    let mut wires = vec![0u32; 25 * w];
    for y in 0..h as i32 {
        for (k, col) in cols.chunks_exact_mut(pw).enumerate() {
            let ry = (y + k as i32 - 2).clamp(0, h as i32 - 1) as usize;
            col.copy_from_slice(&padded[ry * pw..(ry + 1) * pw]);
        }
        comparators(&mut cols, pw, sort5);
        for (e, wire) in wires.chunks_exact_mut(w).enumerate() {
            let (dx, r) = (e / 5, e % 5);
            wire.copy_from_slice(&cols[r * pw + dx..r * pw + dx + w]);
        }
        comparators(&mut wires, w, net);
        for (o, m) in out[y as usize * w..(y as usize + 1) * w].iter_mut().zip(&wires[12 * w..13 * w]) {
            *o = f32::from_bits(*m);
        }
    }
    out
}

/// Two wires: min to the first, max to the second.
type Comparator = (u8, u8);

/// Runs comparators (min to the first wire, max to the second) on wires of `n` lanes
/// holding depths' bit patterns.
fn comparators(wires: &mut [u32], n: usize, net: &[Comparator]) {
    for &(i, j) in net {
        // i < j: the two wires are disjoint slices.
        let (lo, hi) = wires.split_at_mut(j as usize * n);
        let (a, b) = (&mut lo[i as usize * n..(i as usize + 1) * n], &mut hi[..n]);
        // min/max of the bit patterns (positive depths order like their bits): one
        // vector instruction each, no NaN case; a compare and select compiles to branches.
        for (p, q) in a.iter_mut().zip(b.iter_mut()) {
            let (u, v) = (*p, *q);
            *p = u.min(v);
            *q = u.max(v);
        }
    }
}

/// The comparators of `median5`: a sorting network of five wires (Batcher's of eight,
/// less those that touch a wire past 4), and those that put the median of 25 values on
/// wire 12 when wires 5c..5c+4 arrive sorted. The second is Batcher's odd-even merge
/// sort of 32 wires less those that touch a wire past 24 (think of those as holding
/// +inf), less each comparator that never exchanges when the columns arrive sorted (by
/// the 0-1 principle it is enough to try every 0-1 input with sorted columns, 6^5 of
/// them: a real input it exchanged would exchange the 0-1 input thresholded between the
/// two values), less those that wire 12's value does not depend on: 85 comparators
/// instead of 113.
fn median25_network() -> (&'static [Comparator], &'static [Comparator]) {
    static NETS: std::sync::OnceLock<(Vec<Comparator>, Vec<Comparator>)> = std::sync::OnceLock::new();
    let (a, b) = NETS.get_or_init(|| {
        let sort5: Vec<Comparator> = batcher(8).into_iter().filter(|&(_, j)| j < 5).collect();
        let mut inputs: Vec<u32> = Vec::with_capacity(7776);
        for code in 0..7776u32 {
            // Column c holds its ones on its top k_c wires.
            let (mut bits, mut rest) = (0u32, code);
            for c in 0..5 {
                let k = rest % 6;
                rest /= 6;
                for r in 5 - k..5 {
                    bits |= 1 << (5 * c + r);
                }
            }
            inputs.push(bits);
        }
        let mut swapping: Vec<Comparator> = Vec::new();
        for (i, j) in batcher(32).into_iter().filter(|&(_, j)| j < 25) {
            let (bi, bj) = (1u32 << i, 1u32 << j);
            let mut used = false;
            for x in inputs.iter_mut() {
                if *x & bi != 0 && *x & bj == 0 {
                    *x ^= bi | bj;
                    used = true;
                }
            }
            if used {
                swapping.push((i, j));
            }
        }
        (sort5, needed_for(&swapping, 12))
    });
    (a, b)
}

/// The comparators of `net` that the final value of wire `target` depends on.
fn needed_for(net: &[Comparator], target: usize) -> Vec<Comparator> {
    let mut needed = [false; 32];
    needed[target] = true;
    let mut keep: Vec<Comparator> = Vec::new();
    for &(i, j) in net.iter().rev() {
        if needed[i as usize] || needed[j as usize] {
            needed[i as usize] = true;
            needed[j as usize] = true;
            keep.push((i, j));
        }
    }
    keep.reverse();
    keep
}

/// Batcher's odd-even merge sort network on `n` (a power of two) wires, in order.
fn batcher(n: usize) -> Vec<Comparator> {
    let mut out = Vec::new();
    let mut p = 1;
    while p < n {
        let mut k = p;
        while k >= 1 {
            let mut j = k % p;
            while j + k < n {
                for i in 0..k.min(n - j - k) {
                    if (i + j) / (2 * p) == (i + j + k) / (2 * p) {
                        out.push(((i + j) as u8, (i + j + k) as u8));
                    }
                }
                j += 2 * k;
            }
            k /= 2;
        }
        p *= 2;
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
    fn batcher_network_sorts() {
        let net = batcher(32);
        let mut rng = 0x9e3779b97f4a7c15u64;
        for _ in 0..2000 {
            let mut v: Vec<u64> = (0..32)
                .map(|_| {
                    rng ^= rng << 13;
                    rng ^= rng >> 7;
                    rng ^= rng << 17;
                    rng % 50
                })
                .collect();
            let mut sorted = v.clone();
            sorted.sort();
            for &(i, j) in &net {
                let (i, j) = (i as usize, j as usize);
                if v[i] > v[j] {
                    v.swap(i, j);
                }
            }
            assert_eq!(v, sorted);
        }
    }

    #[test]
    fn column_sort_then_network_selects_the_median_of_every_01_window() {
        // By the 0-1 principle a min/max network that puts the median of every 0-1 input
        // on wire 12 does so for every input; all 2^25 of them, 64 at a time (input n
        // sets wire k to bit k of n).
        let (sort5, net) = median25_network();
        let low: [u64; 6] = std::array::from_fn(|k| (0..64u64).filter(|m| m >> k & 1 == 1).fold(0, |w, m| w | 1 << m));
        for chunk in 0u64..1 << 19 {
            let mut wires: [u64; 25] = std::array::from_fn(|k| {
                if k < 6 {
                    low[k]
                } else if chunk >> (k - 6) & 1 == 1 {
                    !0
                } else {
                    0
                }
            });
            for c in 0..5 {
                for &(i, j) in sort5 {
                    let (a, b) = (wires[5 * c + i as usize], wires[5 * c + j as usize]);
                    (wires[5 * c + i as usize], wires[5 * c + j as usize]) = (a & b, a | b);
                }
            }
            for &(i, j) in net {
                let (a, b) = (wires[i as usize], wires[j as usize]);
                (wires[i as usize], wires[j as usize]) = (a & b, a | b);
            }
            let ones = chunk.count_ones();
            let want = (0..64u64).filter(|m| ones + m.count_ones() >= 13).fold(0, |w, m| w | 1 << m);
            assert_eq!(wires[12], want, "inputs {} to {}", chunk << 6, (chunk << 6) + 63);
        }
        assert_eq!(net.len(), 85);
    }

    #[test]
    fn the_median_network_gives_the_selections_bits() {
        // Odd widths leave a partial lane group; few distinct levels make ties, many make
        // none; quantised depths and inpainted means alike.
        let mut rng = 12345u64;
        for (w, h, levels) in [(200, 88, 2500u64), (13, 7, 3), (5, 5, 100000), (1, 1, 10), (3, 9, 2), (41, 6, 7)] {
            let d: Vec<f32> = (0..w * h)
                .map(|_| {
                    rng = rng.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                    1.0 + ((rng >> 33) % levels) as f32 * 0.04 + if levels == 7 { 0.013 } else { 0.0 }
                })
                .collect();
            let fast = median(&d, w, h, 5);
            let slow = median_by_selection(&d, w, h, 5);
            assert!(fast.iter().zip(&slow).all(|(a, b)| a.to_bits() == b.to_bits()), "{w} x {h}, {levels} levels");
        }
    }

    #[test]
    fn all_holes_become_far_and_channel_maps_0_to_100_m() {
        let a = active_depth(&[f32::INFINITY; 4], 2, 2);
        assert_eq!(a, vec![MAX_M; 4]);
        assert_eq!(to_channel(&[0.0, 50.0, 100.0, 300.0]), vec![0, 128, 255, 255]);
    }
}
