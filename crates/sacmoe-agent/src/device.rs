//! Choosing the compute device and thread count.

use thiserror::Error;

use sacmoe_core::config::Precision;

#[derive(Debug, Error)]
pub enum DeviceError {
    #[error("unknown device {0:?}: use cpu, cuda or cuda:N")]
    Unknown(String),
    #[error("--device {0} asked for CUDA, but libtorch sees no CUDA GPU here{1} (use --device cpu)")]
    NoCuda(String, String),
    #[error("--device {name}: libtorch sees {count} CUDA device(s)")]
    NoSuchGpu { name: String, count: usize },
    #[error(
        "sac.precision = \"bf16\" needs a CPU with bfloat16 matrix instructions (AMX-BF16 or AVX512-BF16), \
         and this one has neither (its bf16 products would be slower than f32): use --precision f32, or --device cuda"
    )]
    NoBf16,
}

/// Whether this CPU has bfloat16 matrix instructions: AMX-BF16 or AVX512-BF16 on x86 (the
/// flags Linux reports in /proc/cpuinfo), BF16 on ARM. `SACMOE_TEST_NO_BF16=1` says no (for
/// the tests of the refusal on machines that have them). The CPU is read once per process
/// (every agent, meta.json, a resume's check and `reproduce`'s per-run comparison resolve
/// `auto` through it).
pub fn cpu_has_bf16() -> bool {
    static HAS: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    std::env::var_os("SACMOE_TEST_NO_BF16").is_none()
        && *HAS.get_or_init(|| {
            #[cfg(target_arch = "x86_64")]
            if std::arch::is_x86_feature_detected!("avx512bf16") {
                return true;
            }
            std::fs::read_to_string("/proc/cpuinfo")
                .map(|s| s.split_whitespace().any(|w| matches!(w, "amx_bf16" | "avx512_bf16" | "bf16")))
                .unwrap_or(false)
        })
}

/// The first value of the field `name` ("model name", "cpu family", ...) in Linux's
/// /proc/cpuinfo text `cpuinfo`.
pub(crate) fn cpuinfo_field(cpuinfo: &str, name: &str) -> Option<String> {
    cpuinfo.lines().find_map(|l| {
        let (key, value) = l.split_once(':')?;
        (key.trim() == name).then(|| value.trim().to_string())
    })
}

/// The CPU's model name in Linux's /proc/cpuinfo text `cpuinfo`, or "unknown".
fn cpu_model(cpuinfo: &str) -> String {
    cpuinfo_field(cpuinfo, "model name").unwrap_or_else(|| "unknown".into())
}

/// The vector instructions among which libtorch's kernels (MKL, oneDNN, its own) choose their
/// code path, those this CPU has (AMX from the flags in `cpuinfo`).
fn cpu_features(cpuinfo: &str) -> Vec<&'static str> {
    #[cfg(target_arch = "x86_64")]
    {
        let mut f = Vec::new();
        if std::arch::is_x86_feature_detected!("avx2") {
            f.push("avx2");
        }
        if std::arch::is_x86_feature_detected!("avx512f") {
            f.push("avx512f");
        }
        if std::arch::is_x86_feature_detected!("avx512bf16") {
            f.push("avx512_bf16");
        }
        if cpuinfo.split_whitespace().any(|w| w == "amx_bf16") {
            f.push("amx_bf16");
        }
        f
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = cpuinfo;
        Vec::new()
    }
}

/// The machine type a run's numbers belong to: with the same config, seed, precision, device
/// and thread count, a run is bit-identical on machines of the same CPU model and instruction
/// sets (libtorch picks its kernels by them), and may differ in the last bits elsewhere.
pub fn machine_type() -> serde_json::Value {
    let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    serde_json::json!({ "cpu": cpu_model(&cpuinfo), "cpu_features": cpu_features(&cpuinfo) })
}

/// The number format a run with `precision` takes on `device`: `auto` is bf16 on a CPU with
/// bfloat16 matrix instructions ([`cpu_has_bf16`]) and f32 elsewhere (GPUs included); never
/// `Auto`.
pub fn resolve_precision(precision: Precision, device: tch::Device) -> Precision {
    match precision {
        Precision::Auto if device == tch::Device::Cpu && cpu_has_bf16() => Precision::Bf16,
        Precision::Auto => Precision::F32,
        p => p,
    }
}

/// Refuses bf16 products on a CPU without bfloat16 instructions (a GPU is not checked:
/// libtorch runs bf16 on every CUDA GPU it supports).
pub fn check_precision(precision: Precision, device: tch::Device) -> Result<(), DeviceError> {
    if precision == Precision::Bf16 && device == tch::Device::Cpu && !cpu_has_bf16() {
        return Err(DeviceError::NoBf16);
    }
    Ok(())
}

/// libtorch's CUDA half, `libtorch_cuda.so`, loaded into this process (once; found through the
/// binary's rpath or `LD_LIBRARY_PATH`), or why it cannot be. Nothing of ours calls into it, so
/// the linker leaves it out of the binary (tch-rs issue 980), and without it libtorch sees no
/// GPU; it registers itself with libtorch when loaded. Loaded only when CUDA is asked for:
/// linking it costs every CPU run half a second and 350 MB of mapped CUDA libraries at start.
pub fn load_cuda_library() -> Result<(), String> {
    static LOADED: std::sync::OnceLock<Result<(), String>> = std::sync::OnceLock::new();
    LOADED
        .get_or_init(|| {
            #[cfg(unix)]
            {
                use libloading::os::unix::{Library, RTLD_GLOBAL, RTLD_NOW};
                // SAFETY: libtorch_cuda's initialisers only register its CUDA kernels and hooks
                // with the libtorch already loaded; the library stays loaded for the process.
                let lib = unsafe { Library::open(Some("libtorch_cuda.so"), RTLD_NOW | RTLD_GLOBAL) };
                lib.map(std::mem::forget).map_err(|e| e.to_string())
            }
            #[cfg(not(unix))]
            Err("CUDA is supported on Linux only".to_string())
        })
        .clone()
}

/// Parses `cpu`, `cuda` or `cuda:N`, checking that the GPU exists.
pub fn parse_device(name: &str) -> Result<tch::Device, DeviceError> {
    match name {
        "cpu" => Ok(tch::Device::Cpu),
        _ if name == "cuda" || name.starts_with("cuda:") => {
            let index = match name.strip_prefix("cuda:") {
                None => 0,
                Some(i) => i.parse::<usize>().map_err(|_| DeviceError::Unknown(name.into()))?,
            };
            let loaded = load_cuda_library();
            if !tch::Cuda::is_available() {
                let why =
                    loaded.err().map_or(String::new(), |e| format!(" (libtorch's CUDA library did not load: {e})"));
                return Err(DeviceError::NoCuda(name.into(), why));
            }
            let count = tch::Cuda::device_count() as usize;
            if index >= count {
                return Err(DeviceError::NoSuchGpu { name: name.into(), count });
            }
            Ok(tch::Device::Cuda(index))
        }
        _ => Err(DeviceError::Unknown(name.into())),
    }
}

/// Sets libtorch's intra-op threads (eager execution uses no inter-op pool). Results are bit-identical for a
/// given thread count; they may differ between counts (reduction order).
pub fn set_threads(threads: usize) {
    tch::set_num_threads(threads.max(1) as i32);
    flush_denormals();
}

/// Treats subnormal floats as zero on this thread (`torch.set_flush_denormal(True)`): Adam's
/// moments of parameters whose gradient stays zero decay into the subnormal range, where x86
/// arithmetic is tens of times slower. Deterministic, and it changes only values below 1e-38.
pub fn flush_denormals() {
    #[cfg(target_arch = "x86_64")]
    #[allow(deprecated)]
    // SAFETY: sets the FTZ (bit 15) and DAZ (bit 6) flags of this thread's MXCSR register;
    // every x86_64 CPU has SSE2 and both flags.
    unsafe {
        use std::arch::x86_64::{_mm_getcsr, _mm_setcsr};
        _mm_setcsr(_mm_getcsr() | 0x8040);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn auto_precision_is_bf16_on_a_bf16_cpu_only() {
        let cpu = if cpu_has_bf16() { Precision::Bf16 } else { Precision::F32 };
        assert_eq!(resolve_precision(Precision::Auto, tch::Device::Cpu), cpu);
        assert_eq!(resolve_precision(Precision::Auto, tch::Device::Cuda(0)), Precision::F32);
        for p in [Precision::F32, Precision::Bf16] {
            assert_eq!(resolve_precision(p, tch::Device::Cpu), p, "an explicit format stays");
        }
        assert!(check_precision(Precision::Auto, tch::Device::Cpu).is_ok(), "auto is never refused");
    }

    /// Asking for CUDA loads libtorch's CUDA half before asking libtorch for a GPU (without it
    /// libtorch sees none, GPU or not): wherever this libtorch has that library, it is in the
    /// process afterwards; a machine without a GPU gets the clean error, one with a GPU its device.
    #[test]
    fn asking_for_cuda_loads_libtorchs_cuda_library() {
        let has_library = option_env!("SACMOE_LIBTORCH_LIB")
            .is_some_and(|d| std::path::Path::new(d).join("libtorch_cuda.so").exists());
        let parsed = parse_device("cuda");
        let maps = std::fs::read_to_string("/proc/self/maps").expect("Linux");
        if has_library {
            assert!(load_cuda_library().is_ok(), "{:?}", load_cuda_library());
            assert!(maps.contains("/libtorch_cuda.so"), "libtorch_cuda.so is not mapped");
        }
        if tch::Cuda::is_available() {
            assert_eq!(parsed.expect("a GPU"), tch::Device::Cuda(0));
        } else {
            let e = parsed.expect_err("no GPU here");
            assert!(e.to_string().contains("sees no CUDA GPU here") && e.to_string().contains("--device cpu"), "{e}");
        }
    }
}
