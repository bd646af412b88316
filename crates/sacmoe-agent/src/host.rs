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

/// The elements of a contiguous CPU tensor whose elements are `T`s (f32 for `Kind::Float`, the
/// raw `u16` bits for `Kind::BFloat16`).
///
/// # Safety
/// `t` must satisfy [`is_host`] for a kind whose elements `T` is, and nothing may write its
/// memory while the slice lives.
pub(crate) unsafe fn elements<T>(t: &Tensor) -> &[T] {
    debug_assert!(t.is_contiguous() && t.kind().elt_size_in_bytes() == std::mem::size_of::<T>());
    let n = t.numel();
    if n == 0 {
        return &[];
    }
    // SAFETY: the caller guarantees a contiguous buffer of numel `T`s that lives as long as `t`
    // and is not written meanwhile.
    unsafe { std::slice::from_raw_parts(t.data_ptr() as *const T, n) }
}

/// The elements of a contiguous CPU f32 tensor.
///
/// # Safety
/// As [`elements`] for `Kind::Float`.
pub(crate) unsafe fn f32s(t: &Tensor) -> &[f32] {
    // SAFETY: passed on to the caller.
    unsafe { elements(t) }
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

/// Polyak averaging `target = target (1 - tau) + online tau` in one pass over two contiguous
/// f32 CPU tensors of one size that share no memory: the same two f32 operations per element as
/// the kernels (`mul_` by `1 - tau`, then `add_` of `online * tau`), so the same bits. Returns
/// false, doing nothing, for anything else.
pub(crate) fn polyak(target: &Tensor, online: &Tensor, tau: f64) -> bool {
    let ok = [target, online].iter().all(|t| is_host(t, Kind::Float)) && target.numel() == online.numel();
    if !ok || !distinct(&[target, online]) {
        return false;
    }
    let (keep, take) = ((1.0 - tau) as f32, tau as f32);
    // SAFETY: checked just above: contiguous f32 CPU tensors of one size with distinct memory;
    // nothing else touches them during the loop.
    let (t, p) = unsafe { (f32s_mut(target), f32s(online)) };
    for (t, &p) in t.iter_mut().zip(p) {
        *t = *t * keep + p * take;
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn polyak_on_the_host_gives_the_kernels_bits() {
        tch::manual_seed(5);
        let online = Tensor::randn([4099], (Kind::Float, Device::Cpu));
        let host = Tensor::randn([4099], (Kind::Float, Device::Cpu));
        let kernels = host.copy();
        for tau in [0.005, 0.25, 1.0, 0.0] {
            assert!(polyak(&host, &online, tau));
            let mut k = kernels.shallow_clone();
            let _ = k.g_mul_scalar_(1.0 - tau);
            let _ = k.g_add_(&(&online * tau));
            let (a, b) = (Vec::<f32>::try_from(&host).unwrap(), Vec::<f32>::try_from(&kernels).unwrap());
            assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()), "tau {tau}");
        }
        // Not for f64, another size, or one tensor twice.
        assert!(!polyak(&host.to_kind(Kind::Double), &online.to_kind(Kind::Double), 0.5));
        assert!(!polyak(&host, &online.narrow(0, 0, 10), 0.5));
        assert!(!polyak(&host, &host, 0.5));
    }

    #[test]
    fn bf16_bits_widen_exactly() {
        let x = Tensor::from_slice(&[1.0f32, -2.5, 3.140625, 1e-30, f32::INFINITY]).to_kind(Kind::BFloat16);
        // SAFETY: a fresh contiguous bf16 CPU tensor, only read.
        let bits = unsafe { elements::<u16>(&x) };
        let wide: Vec<f32> = bits.iter().map(|&b| bf16_to_f32(b)).collect();
        assert_eq!(wide, Vec::<f32>::try_from(&x.to_kind(Kind::Float)).unwrap());
    }
}
