//! Batched CIL inference on this machine: ms per sample of each variant's forward pass
//! at batch K (the lockstep runner's choice of K rests on these figures), and whether a
//! sample's output at batch K has the same bits as at batch 1; and active depth's
//! post-processing of one image.
//! `cargo bench --bench inference [-- VARIANTS [KS [THREADS]]]` (comma-separated; defaults
//! ef,rgb,d and 1,2,4,8,16, one torch thread). Prints JSON.

fn main() {
    let pins = mjdrive::provenance::pin_kernels();
    let args: Vec<String> = std::env::args().skip(1).filter(|a| a != "--bench").collect();
    let list = |k: usize, d: &str| args.get(k).map_or(d.to_string(), |s| s.clone());
    let variants: Vec<String> = list(0, "ef,rgb,d").split(',').map(String::from).collect();
    let ks: Vec<i64> = list(1, "1,2,4,8,16").split(',').filter_map(|s| s.parse().ok()).collect();
    let threads: i32 = list(2, "1").parse().unwrap_or(1);
    // Active depth of one 200 x 88 image (seeded depths over 1-100 m), ms per image.
    let mut rng = 1u64;
    let raw: Vec<f32> = (0..200 * 88)
        .map(|_| {
            rng = rng.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            1.0 + ((rng >> 33) % 99_000) as f32 / 1000.0
        })
        .collect();
    let t = std::time::Instant::now();
    for _ in 0..200 {
        std::hint::black_box(mjdrive::sensors::depth::active_channel(std::hint::black_box(&raw), 200, 88));
    }
    println!("active depth 200 x 88: {:.3} ms per image", t.elapsed().as_secs_f64() * 1000.0 / 200.0);
    match mjdrive::perf::batched_inference(&variants, &ks, threads) {
        Ok(r) => println!(
            "{}\nmachine: {} (pins: {pins:?})",
            serde_json::to_string_pretty(&r).unwrap_or_default(),
            mjdrive::provenance::machine()
        ),
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(1);
        }
    }
}
