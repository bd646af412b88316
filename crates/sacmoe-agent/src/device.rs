//! Choosing the compute device and thread count.

use thiserror::Error;

use sacmoe_core::config::Precision;

#[derive(Debug, Error)]
pub enum DeviceError {
    #[error("unknown device {0:?}: use cpu, cuda or cuda:N")]
    Unknown(String),
    #[error("--device {0} asked for CUDA, but libtorch sees no CUDA GPU here (use --device cpu)")]
    NoCuda(String),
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
/// the tests of the refusal on machines that have them).
pub fn cpu_has_bf16() -> bool {
    if std::env::var_os("SACMOE_TEST_NO_BF16").is_some() {
        return false;
    }
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx512bf16") {
        return true;
    }
    std::fs::read_to_string("/proc/cpuinfo")
        .map(|s| s.split_whitespace().any(|w| matches!(w, "amx_bf16" | "avx512_bf16" | "bf16")))
        .unwrap_or(false)
}

/// Refuses bf16 products on a CPU without bfloat16 instructions (a GPU is not checked:
/// libtorch runs bf16 on every CUDA GPU it supports).
pub fn check_precision(precision: Precision, device: tch::Device) -> Result<(), DeviceError> {
    if precision == Precision::Bf16 && device == tch::Device::Cpu && !cpu_has_bf16() {
        return Err(DeviceError::NoBf16);
    }
    Ok(())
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
            if !tch::Cuda::is_available() {
                return Err(DeviceError::NoCuda(name.into()));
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
