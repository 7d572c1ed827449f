//! What produced a result, in one leaf every module may use: the machine in words (CPU
//! model, vector instruction set, the kernel pins, cores), the kernel pins themselves,
//! the git revision, the libtorch version, and the hashes of model files. Nothing here
//! imports another mjdrive module but `store` (file hashing, repository paths).

/// The git revision this build was made from (`-dirty` with uncommitted changes).
pub const GIT_REVISION: &str = env!("MJDRIVE_GIT_REV");

/// The libtorch version this build links.
pub fn libtorch_version() -> String {
    env!("MJDRIVE_LIBTORCH_VERSION").to_string()
}

/// A model file a driver loaded, for provenance.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ModelFile {
    pub path: String,
    /// FNV-1a 64 of the file's bytes.
    pub fnv1a64: String,
    pub bytes: u64,
}

impl ModelFile {
    pub fn of(path: &std::path::Path, bytes: &[u8]) -> ModelFile {
        ModelFile {
            path: crate::store::repo_relative(path),
            fnv1a64: format!("{:016x}", crate::store::fnv_bytes(bytes)),
            bytes: bytes.len() as u64,
        }
    }
}

/// The machine in words, as provenance: CPU model, the vector instruction set libtorch
/// picks its kernels by, cores, architecture. The instruction set is named because a
/// model name alone does not tell two CPU kinds apart that drive a learned agent apart
/// (two "AMD EPYC" machines, one with AVX-512 and one without, gave the committed EF
/// model other trajectories). The variables that cap the kernels' instruction sets
/// (`KERNEL_PINS`) are named too where set: `ONEDNN_MAX_CPU_ISA=AVX2` makes the AVX-512
/// EPYC drive as the AVX2 one, so a pinned run is of another kind than its CPU's.
pub fn machine() -> String {
    let (cpu, isa) = cpu_and_isa();
    let cores = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    let pins: Vec<(&str, String)> =
        KERNEL_PINS.iter().filter_map(|&k| std::env::var(k).ok().filter(|v| !v.is_empty()).map(|v| (k, v))).collect();
    describe(&cpu, isa, &pins, cores)
}

/// The CPU's model name and widest vector instruction set (`vector_isa`), from
/// /proc/cpuinfo.
fn cpu_and_isa() -> (String, Option<&'static str>) {
    let info = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let field = |name: &str| {
        info.lines()
            .find(|l| l.split(':').next().is_some_and(|k| k.trim() == name))
            .map(|l| l.split_once(':').map_or("", |x| x.1).trim().to_string())
    };
    let cpu = field("model name").unwrap_or_else(|| "unknown CPU".into());
    let flags = field("flags").unwrap_or_default();
    (cpu, vector_isa(&flags.split_whitespace().collect::<Vec<_>>()))
}

/// The CPU kind alone: model name and the widest vector instruction set, without the
/// pins or the cores ("AMD EPYC (AVX-512)"): what a list of the kinds a result was
/// checked on names.
pub fn cpu_kind() -> String {
    match cpu_and_isa() {
        (cpu, Some(isa)) => format!("{cpu} ({isa})"),
        (cpu, None) => cpu,
    }
}

/// The environment variables by which libtorch's kernel libraries choose their code
/// paths by instruction set: ATen's own vectorised kernels, oneDNN's (convolutions;
/// `DNNL_` is its older prefix) and MKL's (matrix products; conditional numerical
/// reproducibility).
pub const KERNEL_PINS: [&str; 5] = ["ATEN_CPU_CAPABILITY", "ONEDNN_MAX_CPU_ISA", "DNNL_MAX_CPU_ISA", "MKL_CBWR", "MKL_ENABLE_INSTRUCTIONS"];

/// Opts out of `pin_kernels`: libtorch then picks its kernels by this CPU (faster on an
/// AVX-512 machine, but a learned driver's trajectories are those of this CPU kind only).
pub const NATIVE_KERNELS: &str = "MJDRIVE_NATIVE_KERNELS";

/// The kernel paths every mjdrive process runs libtorch on unless told otherwise: ATen's
/// vectorised kernels, oneDNN's convolutions and MKL's matrix products all at AVX2, MKL
/// in its strict conditional-reproducibility mode. The closed loop turns a last-bit
/// difference into another trajectory, and each library otherwise dispatches by CPU (an
/// Intel Xeon, an AVX2 EPYC and an AVX-512 EPYC drove the same EF model three ways), so
/// a learned benchmark was reproducible on one CPU kind only. MKL's CBWR documents the
/// same results on every CPU with AVX2 for a given thread count; oneDNN and ATen capped
/// at AVX2 run the same JIT and compiled kernels on every such CPU. Leaves everything as
/// it is when any of `KERNEL_PINS` is already set (the user chose), when
/// `MJDRIVE_NATIVE_KERNELS=1`, or on a CPU without AVX2 and FMA. Must run before libtorch
/// runs its first kernel (each library reads its variable once): `bench`'s `main` and the
/// Python module's init call it first. Returns the pins it set.
pub fn pin_kernels() -> Vec<(&'static str, &'static str)> {
    let set_by_user = KERNEL_PINS.iter().any(|k| std::env::var_os(k).is_some_and(|v| !v.is_empty()));
    let native = std::env::var(NATIVE_KERNELS).is_ok_and(|v| v == "1");
    if set_by_user || native || cpu_and_isa().1.is_none() {
        return vec![];
    }
    for (k, v) in PINNED {
        // SAFETY: called first thing in `main` and in the Python module's init, before
        // this process starts threads of its own that read the environment.
        unsafe { std::env::set_var(k, v) };
    }
    PINNED.to_vec()
}

/// What `pin_kernels` sets.
pub const PINNED: [(&str, &str); 3] = [("ATEN_CPU_CAPABILITY", "avx2"), ("ONEDNN_MAX_CPU_ISA", "AVX2"), ("MKL_CBWR", "AVX2,STRICT")];

fn describe(cpu: &str, isa: Option<&str>, pins: &[(&str, String)], cores: usize) -> String {
    let mut kind: Vec<String> = isa.map(String::from).into_iter().collect();
    kind.extend(pins.iter().map(|(k, v)| format!("{k}={v}")));
    let kind = if kind.is_empty() { String::new() } else { format!(" ({})", kind.join("; ")) };
    format!("{cpu}{kind}, {cores} cores available, {}", std::env::consts::ARCH)
}

/// The widest of ATen's CPU capabilities (AVX-512 needs F, BW, VL and DQ; then AVX2)
/// that the CPU flags allow, with AMX named apart, which oneDNN uses when present.
fn vector_isa(flags: &[&str]) -> Option<&'static str> {
    let has = |f: &str| flags.contains(&f);
    let avx512 = ["avx512f", "avx512bw", "avx512vl", "avx512dq"].iter().all(|f| has(f));
    if avx512 && has("amx_tile") {
        Some("AVX-512, AMX")
    } else if avx512 {
        Some("AVX-512")
    } else if has("avx2") && has("fma") {
        Some("AVX2")
    } else {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::{describe, vector_isa};

    #[test]
    fn the_machine_names_the_vector_instruction_set_libtorch_dispatches_on() {
        let zen4 = "fpu sse2 avx avx2 fma avx512f avx512dq avx512cd avx512bw avx512vl avx512_bf16";
        let zen3 = "fpu sse2 avx avx2 fma sha_ni";
        let spr = "avx2 fma avx512f avx512dq avx512bw avx512vl amx_bf16 amx_tile amx_int8";
        let f = |s: &str| vector_isa(&s.split_whitespace().collect::<Vec<_>>());
        assert_eq!((f(zen4), f(zen3), f(spr)), (Some("AVX-512"), Some("AVX2"), Some("AVX-512, AMX")));
        // AVX-512F alone is not ATen's AVX-512 capability.
        assert_eq!(f("avx2 fma avx512f"), Some("AVX2"));
        assert_eq!(f("sse2 sse4_2"), None);
    }

    #[test]
    fn a_machine_with_pinned_kernels_is_another_kind_than_its_cpu() {
        let arch = std::env::consts::ARCH;
        assert_eq!(describe("AMD EPYC", Some("AVX-512"), &[], 2), format!("AMD EPYC (AVX-512), 2 cores available, {arch}"));
        assert_eq!(
            describe("AMD EPYC", Some("AVX-512"), &[("ONEDNN_MAX_CPU_ISA", "AVX2".into()), ("MKL_CBWR", "AVX2".into())], 2),
            format!("AMD EPYC (AVX-512; ONEDNN_MAX_CPU_ISA=AVX2; MKL_CBWR=AVX2), 2 cores available, {arch}")
        );
        assert_eq!(describe("Some CPU", None, &[], 16), format!("Some CPU, 16 cores available, {arch}"));
        assert_eq!(
            describe("Some CPU", None, &[("MKL_CBWR", "COMPATIBLE".into())], 1),
            format!("Some CPU (MKL_CBWR=COMPATIBLE), 1 cores available, {arch}")
        );
    }
}
