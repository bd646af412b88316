//! Host-memory views of contiguous CPU tensors, for the few per-update element-wise passes that
//! are cheaper as one Rust loop than as a chain of libtorch kernels (Adam's step, gathering the
//! gradients into one flat vector): each libtorch call costs a few microseconds to issue and
//! reads and writes the whole vector once, where the loop reads and writes it once in all.
//! Anything else (CUDA, other layouts) takes the tensor path.

use tch::{Device, Kind, Tensor};

/// Whether `t` is a contiguous CPU tensor of `kind` whose memory can be read as a slice.
pub(crate) fn is_host(t: &Tensor, kind: Kind) -> bool {
    t.defined() && t.device() == Device::Cpu && t.kind() == kind && t.is_contiguous()
}

/// The elements of a contiguous CPU f32 tensor.
///
/// # Safety
/// `t` must satisfy [`is_host`] for `Kind::Float`, and nothing may write its memory while the
/// slice lives.
pub(crate) unsafe fn f32s(t: &Tensor) -> &[f32] {
    debug_assert!(is_host(t, Kind::Float));
    let n = t.numel();
    if n == 0 {
        return &[];
    }
    // SAFETY: the caller guarantees a contiguous f32 buffer of numel elements that lives as
    // long as `t` and is not written meanwhile.
    unsafe { std::slice::from_raw_parts(t.data_ptr() as *const f32, n) }
}

/// The elements of a contiguous CPU f32 tensor, for writing.
///
/// # Safety
/// As [`f32s`], and no other slice or tensor operation may read or write the same memory while
/// this one lives (the tensors given to one loop must not share storage).
#[allow(clippy::mut_from_ref)]
pub(crate) unsafe fn f32s_mut(t: &Tensor) -> &mut [f32] {
    debug_assert!(is_host(t, Kind::Float));
    let n = t.numel();
    if n == 0 {
        return &mut [];
    }
    // SAFETY: as above, and the caller guarantees exclusive access for the slice's lifetime.
    unsafe { std::slice::from_raw_parts_mut(t.data_ptr() as *mut f32, n) }
}

/// The raw bits of a contiguous CPU bfloat16 tensor.
///
/// # Safety
/// `t` must satisfy [`is_host`] for `Kind::BFloat16`, and nothing may write its memory while
/// the slice lives.
pub(crate) unsafe fn bf16_bits(t: &Tensor) -> &[u16] {
    debug_assert!(is_host(t, Kind::BFloat16));
    let n = t.numel();
    if n == 0 {
        return &[];
    }
    // SAFETY: as for `f32s`, with 2-byte elements.
    unsafe { std::slice::from_raw_parts(t.data_ptr() as *const u16, n) }
}

/// A bfloat16 value as f32 (exact: bfloat16 is f32's upper half).
#[inline]
pub(crate) fn bf16_to_f32(bits: u16) -> f32 {
    f32::from_bits(u32::from(bits) << 16)
}

/// Whether two defined tensors share no memory (distinct data pointers of non-empty tensors;
/// our flat vectors never overlap partially).
pub(crate) fn distinct(tensors: &[&Tensor]) -> bool {
    let ptrs: Vec<usize> = tensors.iter().filter(|t| t.numel() > 0).map(|t| t.data_ptr() as usize).collect();
    ptrs.iter().enumerate().all(|(i, p)| !ptrs[..i].contains(p))
}
