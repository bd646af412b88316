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
}
