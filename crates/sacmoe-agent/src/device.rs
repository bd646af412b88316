//! Choosing the compute device and thread count.

use thiserror::Error;

#[derive(Debug, Error)]
pub enum DeviceError {
    #[error("unknown device {0:?}: use cpu, cuda or cuda:N")]
    Unknown(String),
    #[error("--device {0} asked for CUDA, but libtorch sees no CUDA GPU here (use --device cpu)")]
    NoCuda(String),
    #[error("--device {name}: libtorch sees {count} CUDA device(s)")]
    NoSuchGpu { name: String, count: usize },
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
