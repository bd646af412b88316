//! Which library runs the networks' f32 matrix products on the CPU (design §2, "Kernel paths").
//!
//! libtorch's `mm`, `addmm` and `linear` send f32 products on x86 to MKL, whose code path on AMD
//! cores is its AVX2 one: about half the core's peak on Zen 5 (a 256 x 256 x 256 product at 82-88
//! GFLOP/s on one core, against 174-193 through oneDNN). The same libtorch carries oneDNN, whose
//! f32 linear (`mkldnn::_linear_pointwise`, called through `csrc/onednn.cpp`) takes dense tensors
//! and picks its kernels by the instruction sets it finds. [`KernelPath::Onednn`] routes the
//! products of the hand-written passes (forward, backward, the critics' twin layers) through it;
//! [`KernelPath::Mkl`] leaves them to libtorch. Both compute the same products with different
//! summation orders: a run is bit-identical for a given machine type, precision, kernel path
//! and thread count, and differs in the last bits across paths.
//!
//! Only f32 products on the CPU outside autograd's graph take the oneDNN path: bf16 products
//! already go to oneDNN inside libtorch, CUDA products to cuBLAS, and the operator has no
//! backward for autograd (products autograd records stay libtorch's, on either path).

use std::ffi::{c_char, CStr};

use tch::{Device, Kind, Tensor};

pub use sacmoe_core::config::Kernels;

/// The smallest product (multiply-adds) that takes oneDNN ([`KernelPath::onednn_for`]).
pub const ONEDNN_MIN_MACS: i64 = 1 << 18;

extern "C" {
    fn sacmoe_onednn_linear(
        x: *const torch_sys::C_tensor,
        w: *const torch_sys::C_tensor,
        b: *const torch_sys::C_tensor,
        err: *mut c_char,
        err_len: usize,
    ) -> *mut torch_sys::C_tensor;
    fn sacmoe_grad_enabled() -> bool;
}

/// The library that runs the f32 products: libtorch's default (MKL on x86) or oneDNN.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum KernelPath {
    #[default]
    Mkl,
    Onednn,
}

impl KernelPath {
    pub const ALL: [KernelPath; 2] = [KernelPath::Mkl, KernelPath::Onednn];

    /// The name in meta.json, `bench` and `--kernels`.
    pub fn name(self) -> &'static str {
        match self {
            KernelPath::Mkl => "mkl",
            KernelPath::Onednn => "onednn",
        }
    }

    /// The path `kernels` asks for on `device`: `auto` is oneDNN on an AMD CPU of family 26 or
    /// later (Zen 5: full 512-bit vector units, where MKL runs its AVX2 code at about half the
    /// core's peak) and libtorch's default elsewhere: on Zen 1, 3 and 4 MKL's AVX2 code is at or
    /// near the core's peak and leads oneDNN at most of our shapes, on Intel MKL takes its
    /// AVX-512 / AMX paths, on a GPU the products are cuBLAS's whichever is asked (measured per
    /// CPU in docs/results/speed). Decided by the CPU's vendor and family, not by a timing, so
    /// that two runs on one machine type take the same path.
    pub fn resolve(kernels: Kernels, device: Device) -> KernelPath {
        match kernels {
            Kernels::Mkl => KernelPath::Mkl,
            Kernels::Onednn => KernelPath::Onednn,
            Kernels::Auto if device == Device::Cpu && cpu_prefers_onednn() => KernelPath::Onednn,
            Kernels::Auto => KernelPath::Mkl,
        }
    }

    /// Whether the product of `x` with `w` (plus `b`; `macs` multiply-adds) takes oneDNN: f32 on
    /// the CPU, outside autograd's graph, and large enough. oneDNN's call costs about 20 µs more than
    /// MKL's (a batch-1 layer: 23 against 5 µs on Zen 5), which its speed repays from about a
    /// quarter of a million multiply-adds (a 256-wide layer on a batch of 256 is 65,536 per
    /// input column); the choice is by shape, so it is the same in every run.
    fn onednn_for(self, x: &Tensor, w: &Tensor, b: Option<&Tensor>, macs: i64) -> bool {
        let recorded = || x.requires_grad() || w.requires_grad() || b.is_some_and(Tensor::requires_grad);
        self == KernelPath::Onednn
            && macs >= ONEDNN_MIN_MACS
            && x.kind() == Kind::Float
            && w.kind() == Kind::Float
            && x.device() == Device::Cpu
            && !(unsafe { sacmoe_grad_enabled() } && recorded())
    }

    /// `x w^T (+ b)`: `x [m, k]`, `w [n, k]`, `b [n]` (torch's `linear`).
    pub fn linear(self, x: &Tensor, w: &Tensor, b: Option<&Tensor>) -> Tensor {
        let macs = x.size()[0] * x.size()[1] * w.size()[0];
        if self.onednn_for(x, w, b, macs) {
            onednn_linear(x, w, b)
        } else {
            x.linear(w, b)
        }
    }

    /// `a b`: `a [m, k]`, `b [k, n]`.
    pub fn mm(self, a: &Tensor, b: &Tensor) -> Tensor {
        if self.onednn_for(a, b, None, a.size()[0] * a.size()[1] * b.size()[1]) {
            onednn_linear(a, &b.tr(), None)
        } else {
            a.mm(b)
        }
    }

    /// `a^T b`: `a [k, m]`, `b [k, n]` (a weight's gradient: the batch is `k`).
    pub fn mm_tn(self, a: &Tensor, b: &Tensor) -> Tensor {
        if self.onednn_for(a, b, None, a.size()[0] * a.size()[1] * b.size()[1]) {
            onednn_linear(&a.tr(), &b.tr(), None)
        } else {
            a.tr().mm(b)
        }
    }

    /// `x_j w_j^T + b_j` for each of a stack: `x [s, m, k]`, `w [s, n, k]`, `b [s, 1, n]`.
    pub fn linear_stacked(self, x: &Tensor, w: &Tensor, b: &Tensor) -> Tensor {
        if self.onednn_for(x, w, Some(b), x.size()[1] * x.size()[2] * w.size()[1]) {
            self.stack(x.size()[0], |j| onednn_linear(&x.get(j), &w.get(j), Some(&b.get(j).view([-1]))))
        } else {
            b.baddbmm(x, &w.transpose(1, 2), 1.0, 1.0)
        }
    }

    /// `a_j b_j` for each of a stack: `a [s, m, k]`, `b [s, k, n]`.
    pub fn bmm(self, a: &Tensor, b: &Tensor) -> Tensor {
        if self.onednn_for(a, b, None, a.size()[1] * a.size()[2] * b.size()[2]) {
            self.stack(a.size()[0], |j| onednn_linear(&a.get(j), &b.get(j).tr(), None))
        } else {
            a.bmm(b)
        }
    }

    /// `a_j^T b_j` for each of a stack: `a [s, k, m]`, `b [s, k, n]`.
    pub fn bmm_tn(self, a: &Tensor, b: &Tensor) -> Tensor {
        if self.onednn_for(a, b, None, a.size()[1] * a.size()[2] * b.size()[2]) {
            self.stack(a.size()[0], |j| onednn_linear(&a.get(j).tr(), &b.get(j).tr(), None))
        } else {
            a.transpose(1, 2).bmm(b)
        }
    }

    fn stack(self, n: i64, f: impl Fn(i64) -> Tensor) -> Tensor {
        Tensor::stack(&(0..n).map(f).collect::<Vec<_>>(), 0)
    }
}

/// Whether `auto` takes oneDNN on this CPU: AMD's (Linux's /proc/cpuinfo `vendor_id`), of
/// family 26 (Zen 5) or later. Read once per process (every network, meta.json and a resume's
/// check resolve the path).
pub fn cpu_prefers_onednn() -> bool {
    static PREFERS: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *PREFERS.get_or_init(|| std::fs::read_to_string("/proc/cpuinfo").is_ok_and(|s| prefers_onednn(&s)))
}

/// [`cpu_prefers_onednn`] for the text of /proc/cpuinfo (its first processor's fields).
fn prefers_onednn(cpuinfo: &str) -> bool {
    let field = |name: &str| crate::device::cpuinfo_field(cpuinfo, name);
    field("vendor_id").as_deref() == Some("AuthenticAMD")
        && field("cpu family").and_then(|f| f.parse::<u32>().ok()).is_some_and(|f| f >= ZEN5_FAMILY)
}

/// AMD's CPU family of Zen 5 (0x1A); Zen 3 and 4 are 25, Zen 1 and 2 are 23.
const ZEN5_FAMILY: u32 = 26;

/// oneDNN's `x w^T (+ b)`; panics with oneDNN's message where libtorch refuses the product (a
/// shape error, as torch's own `linear` panics in tch).
fn onednn_linear(x: &Tensor, w: &Tensor, b: Option<&Tensor>) -> Tensor {
    // oneDNN's fast kernels take row- or column-major matrices; other strides (a slice of a
    // transposed stack) get its reference kernel, tens of times slower than a copy.
    let (x, w) = (plain(x), plain(w));
    let (x, w) = (&x, &w);
    let mut err = [0 as c_char; 512];
    let b = b.map_or(std::ptr::null(), |b| b.as_ptr());
    // SAFETY: the pointers are live tch tensors (at::Tensor*) for the call; the shim returns a
    // new at::Tensor* that the returned Tensor owns, or null with a message in `err`.
    let y = unsafe { sacmoe_onednn_linear(x.as_ptr(), w.as_ptr(), b, err.as_mut_ptr(), err.len()) };
    if y.is_null() {
        let msg = unsafe { CStr::from_ptr(err.as_ptr()) }.to_string_lossy();
        panic!("oneDNN linear {:?} x {:?}: {msg}", x.size(), w.size());
    }
    unsafe { Tensor::from_ptr(y) }
}

/// `t` itself when it is a row- or column-major matrix, else a row-major copy.
fn plain(t: &Tensor) -> Tensor {
    let (size, stride) = (t.size(), t.stride());
    let row_major = stride[1] == 1 && (stride[0] == size[1] || size[0] == 1);
    let col_major = stride[0] == 1 && (stride[1] == size[0] || size[1] == 1);
    if row_major || col_major {
        t.shallow_clone()
    } else {
        t.contiguous()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: &Tensor, b: &Tensor) -> f64 {
        (a - b).abs().max().double_value(&[]) / b.abs().max().double_value(&[])
    }

    #[test]
    fn every_product_matches_libtorchs_and_large_ones_take_onednn() {
        tch::manual_seed(3);
        let t = |s: &[i64]| Tensor::randn(s, (Kind::Float, Device::Cpu));
        // 256 x 256 x 32 = 2^21 multiply-adds: over the threshold.
        let (x, w, b) = (t(&[256, 256]), t(&[32, 256]), t(&[32]));
        let (a3, w3, b3) = (t(&[2, 256, 256]), t(&[2, 32, 256]), t(&[2, 1, 32]));
        let (g3, c) = (t(&[2, 256, 32]), t(&[256, 48]));
        let on = KernelPath::Onednn;
        let mkl = KernelPath::Mkl;
        let direct = |x: &Tensor, w: &Tensor| tch::no_grad(|| onednn_linear(x, w, None));
        let pairs = [
            (on.linear(&x, &w, Some(&b)), mkl.linear(&x, &w, Some(&b)), None),
            (on.linear(&x, &w, None), x.linear::<Tensor>(&w, None), Some(direct(&x, &w))),
            (on.mm(&x, &w.tr()), x.mm(&w.tr()), Some(direct(&x, &w))),
            (on.mm_tn(&x, &c), mkl.mm_tn(&x, &c), Some(direct(&x.tr(), &c.tr()))),
            (on.linear_stacked(&a3, &w3, &b3), mkl.linear_stacked(&a3, &w3, &b3), None),
            (on.bmm(&g3, &w3), mkl.bmm(&g3, &w3), None),
            (on.bmm_tn(&g3, &a3), mkl.bmm_tn(&g3, &a3), None),
        ];
        for (i, (one, other, onednn)) in pairs.iter().enumerate() {
            assert_eq!(one.size(), other.size(), "product {i}");
            assert!(close(one, other) < 1e-5, "product {i}: {}", close(one, other));
            if let Some(d) = onednn {
                assert!(one.equal(d), "product {i} took oneDNN's path");
            }
        }
        // The two libraries sum in different orders, so the checks above tell them apart.
        assert!(!direct(&x, &w).equal(&x.linear::<Tensor>(&w, None)));
        // The products of a stack are oneDNN's on each member, bit for bit.
        assert!(on.bmm(&g3, &w3).get(1).equal(&direct(&g3.get(1), &w3.get(1).tr())));
    }

    /// Whether oneDNN's path gives libtorch's own bits for `x w^T` of the given kind and shapes.
    fn stays_libtorchs(kind: Kind, x: &[i64], w: &[i64]) -> bool {
        let (x, w) = (Tensor::randn(x, (kind, Device::Cpu)), Tensor::randn(w, (kind, Device::Cpu)));
        KernelPath::Onednn.linear(&x, &w, None).equal(&x.linear::<Tensor>(&w, None))
    }

    #[test]
    fn small_products_stay_libtorchs() {
        assert!(stays_libtorchs(Kind::Float, &[1, 17], &[256, 17]));
    }

    #[test]
    fn onednn_is_deterministic_and_differs_from_mkl_only_in_rounding() {
        tch::manual_seed(4);
        let x = Tensor::randn([256, 300], (Kind::Float, Device::Cpu));
        let w = Tensor::randn([256, 300], (Kind::Float, Device::Cpu));
        let one = KernelPath::Onednn.linear(&x, &w, None);
        let again = KernelPath::Onednn.linear(&x, &w, None);
        assert!(one.equal(&again));
        assert!(close(&one, &KernelPath::Mkl.linear(&x, &w, None)) < 1e-5);
    }

    #[test]
    fn products_autograd_records_stay_libtorchs() {
        let x = Tensor::randn([256, 64], (Kind::Float, Device::Cpu));
        let w = Tensor::randn([32, 64], (Kind::Float, Device::Cpu)).set_requires_grad(true);
        let y = KernelPath::Onednn.linear(&x, &w, None);
        y.sum(Kind::Float).backward();
        let g = w.grad();
        let want = x.sum_dim_intlist(0, true, Kind::Float).expand([32, 64], false);
        assert!(g.allclose(&want, 1e-4, 1e-4, false));
    }

    /// Every network's parameters require grad; the written-out passes run under `no_grad`, so
    /// their products (the critics' stacked layers among them, weight and bias) take oneDNN.
    #[test]
    fn parameters_that_require_grad_take_onednn_outside_the_graph() {
        tch::manual_seed(5);
        let t = |s: &[i64]| Tensor::randn(s, (Kind::Float, Device::Cpu));
        let (x, w, b) =
            (t(&[2, 256, 256]), t(&[2, 64, 256]).set_requires_grad(true), t(&[2, 1, 64]).set_requires_grad(true));
        let on = KernelPath::Onednn;
        let member = |j: i64| onednn_linear(&x.get(j), &w.get(j).detach(), Some(&b.get(j).detach().view([-1])));
        let y = tch::no_grad(|| on.linear_stacked(&x, &w, &b));
        assert!(y.get(0).equal(&member(0)) && y.get(1).equal(&member(1)), "stacked layers take oneDNN");
        let y = tch::no_grad(|| on.linear(&x.get(0), &w.get(0), Some(&b.get(0).view([-1]))));
        assert!(y.equal(&member(0)), "linear takes oneDNN");
        // Inside the graph the same product is libtorch's, and its gradients reach both.
        let y = on.linear_stacked(&x, &w, &b);
        assert!(y.requires_grad() && !y.get(0).equal(&member(0)));
    }

    #[test]
    fn non_float_products_stay_libtorchs() {
        assert!(stays_libtorchs(Kind::Double, &[256, 64], &[32, 64]));
    }

    #[test]
    fn auto_takes_onednn_on_amd_zen5_only() {
        let cpu = |vendor: &str, family: u32| {
            format!("processor\t: 0\nvendor_id\t: {vendor}\ncpu family\t: {family}\nmodel\t\t: 2\n")
        };
        // Zen 5 and later; not Zen 1-2 (23) or Zen 3-4 (25), where MKL leads; never Intel (6).
        assert!(prefers_onednn(&cpu("AuthenticAMD", 26)));
        assert!(prefers_onednn(&cpu("AuthenticAMD", 27)));
        assert!(!prefers_onednn(&cpu("AuthenticAMD", 25)));
        assert!(!prefers_onednn(&cpu("AuthenticAMD", 23)));
        assert!(!prefers_onednn(&cpu("GenuineIntel", 26)));
        assert!(!prefers_onednn("vendor_id\t: AuthenticAMD\n"));
        assert_eq!(KernelPath::resolve(Kernels::Auto, Device::Cuda(0)), KernelPath::Mkl);
        assert_eq!(KernelPath::resolve(Kernels::Onednn, Device::Cpu), KernelPath::Onednn);
        assert_eq!(KernelPath::resolve(Kernels::Mkl, Device::Cpu), KernelPath::Mkl);
    }
}
