//! The CIL learning figures alone (training samples/s per variant through the real
//! loader, batch-1 inference ms), without the simulator figures of `bench perf`:
//! `cargo bench --bench learning [-- DATA_DIR|- [ITERS [VARIANTS]]]` (- collects a small
//! dataset; VARIANTS comma-separated, in the order timed). Prints JSON.

fn main() {
    let args: Vec<String> = std::env::args().skip(1).filter(|a| a != "--bench").collect();
    let data = args.first().filter(|a| *a != "-").map(std::path::PathBuf::from);
    let iters = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(6);
    let variants = args.get(2).map(|s| s.split(',').map(String::from).collect()).unwrap_or_default();
    match mjdrive::perf::learning(&mjdrive::perf::LearnPerf { data: data.as_deref(), train_iters: iters, variants }) {
        Ok(l) => println!("{}\nmachine: {}", serde_json::to_string_pretty(&l).unwrap_or_default(), mjdrive::provenance::machine()),
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(1);
        }
    }
}
