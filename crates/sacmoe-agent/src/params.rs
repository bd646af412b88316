//! Parameters of one network, stored in one flat tensor with each weight and bias a view into
//! it. The optimiser and the Polyak update then work on a single tensor (a handful of kernel
//! calls per network instead of a handful per layer), and a checkpoint is one array per network.
//!
//! Initialisation is PyTorch's `nn.Linear` default (weight and bias uniform in
//! ±1/sqrt(fan_in)), drawn from the run's `init` ChaCha stream so that it is the same on every
//! machine and device.

use rand::Rng as _;
use tch::{Device, Kind, Tensor};

use sacmoe_core::seed::Rng;

use crate::host::{bf16_to_f32, elements, f32s, f32s_mut, is_host};
use crate::kernels::KernelPath;

pub struct ParamStore {
    flat: Tensor,
    names: Vec<String>,
    views: Vec<Tensor>,
    /// With a compute kind other than the parameters' own (bfloat16 for `sac.precision =
    /// "bf16"`): a copy of `flat` in that kind and its views (leaves that require grad), which
    /// the products read. Refreshed after every change of `flat` (one cast for the whole
    /// network instead of one per weight per pass).
    shadow: Option<(Tensor, Vec<Tensor>)>,
    /// The library of the f32 products over these parameters.
    path: KernelPath,
}

/// Collects parameter shapes and initial values, then lays them out in one tensor.
#[derive(Default)]
pub struct ParamBuilder {
    names: Vec<String>,
    shapes: Vec<Vec<i64>>,
    values: Vec<f32>,
}

/// Handles into a [`ParamBuilder`], resolved to tensors by [`ParamStore::get`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ParamId(usize);

impl ParamBuilder {
    pub fn new() -> Self {
        Self::default()
    }

    fn add(&mut self, name: String, shape: Vec<i64>, values: impl IntoIterator<Item = f32>) -> ParamId {
        let before = self.values.len();
        self.values.extend(values);
        debug_assert_eq!(self.values.len() - before, shape.iter().product::<i64>() as usize);
        self.names.push(name);
        self.shapes.push(shape);
        ParamId(self.names.len() - 1)
    }

    /// Multiplies the initial values of parameter `id` by `factor`.
    pub fn scale(&mut self, id: ParamId, factor: f32) {
        let offset: usize = self.shapes[..id.0].iter().map(|s| s.iter().product::<i64>() as usize).sum();
        let n = self.shapes[id.0].iter().product::<i64>() as usize;
        for v in &mut self.values[offset..offset + n] {
            *v *= factor;
        }
    }

    /// A linear layer `in -> out` (weight `[out, in]`, bias `[out]`) with PyTorch's default init.
    pub fn linear(&mut self, name: &str, inp: usize, out: usize, rng: &mut Rng) -> (ParamId, ParamId) {
        self.stacked_linear(name, 1, inp, out, rng, false)
    }

    /// `n` linear layers `inp -> out` side by side, each with PyTorch's default init. With
    /// `batched`, weight `[n, out, in]` and bias `[n, 1, out]` (for `baddbmm`); otherwise stacked
    /// along the output, weight `[n out, in]` and bias `[n out]` (one `Linear(in, n out)`).
    pub fn stacked_linear(
        &mut self,
        name: &str,
        n: usize,
        inp: usize,
        out: usize,
        rng: &mut Rng,
        batched: bool,
    ) -> (ParamId, ParamId) {
        let bound = 1.0 / (inp as f32).sqrt();
        let (mut w, mut b) = (Vec::with_capacity(n * inp * out), Vec::with_capacity(n * out));
        for _ in 0..n {
            w.extend((0..inp * out).map(|_| rng.random_range(-bound..bound)));
            b.extend((0..out).map(|_| rng.random_range(-bound..bound)));
        }
        let (n, inp, out) = (n as i64, inp as i64, out as i64);
        let (ws, bs) = if batched { (vec![n, out, inp], vec![n, 1, out]) } else { (vec![n * out, inp], vec![n * out]) };
        (self.add(format!("{name}.weight"), ws, w), self.add(format!("{name}.bias"), bs, b))
    }

    /// `n` linear layers `inp -> out` side by side along the input: weight `[out, n inp]`
    /// (columns `i inp .. (i + 1) inp` are layer i's), bias `[n, out]`; PyTorch's default init.
    pub fn side_by_side_linear(
        &mut self,
        name: &str,
        n: usize,
        inp: usize,
        out: usize,
        rng: &mut Rng,
    ) -> (ParamId, ParamId) {
        let bound = 1.0 / (inp as f32).sqrt();
        let mut w = vec![0.0f32; out * n * inp];
        let mut b = Vec::with_capacity(n * out);
        for i in 0..n {
            for o in 0..out {
                for j in 0..inp {
                    w[o * n * inp + i * inp + j] = rng.random_range(-bound..bound);
                }
            }
            b.extend((0..out).map(|_| rng.random_range(-bound..bound)));
        }
        let (n, inp, out) = (n as i64, inp as i64, out as i64);
        (self.add(format!("{name}.weight"), vec![out, n * inp], w), self.add(format!("{name}.bias"), vec![n, out], b))
    }

    /// A parameter with given values (e.g. log_alpha).
    pub fn value(&mut self, name: &str, shape: &[i64], values: &[f32]) -> ParamId {
        self.add(name.to_string(), shape.to_vec(), values.iter().copied())
    }

    /// Lays the parameters out on `device` as `kind` (Float for training; Double for gradient checks).
    pub fn build(self, device: Device, kind: Kind) -> ParamStore {
        let flat = Tensor::from_slice(&self.values).to_kind(kind).to_device(device);
        let mut views = Vec::with_capacity(self.shapes.len());
        let mut offset = 0i64;
        for shape in &self.shapes {
            let n: i64 = shape.iter().product();
            // A view of a tensor that does not require grad is a leaf, so it can require grad
            // itself; in-place updates of `flat` (under no_grad) show through every view.
            let v = flat.narrow(0, offset, n).view(shape.as_slice()).set_requires_grad(true);
            views.push(v);
            offset += n;
        }
        ParamStore { flat, names: self.names, views, shadow: None, path: KernelPath::Mkl }
    }
}

/// Views of `flat` shaped like `like`, each a leaf that requires grad when `grad`.
fn views_of(flat: &Tensor, like: &[Tensor], grad: bool) -> Vec<Tensor> {
    let mut offset = 0i64;
    like.iter()
        .map(|v| {
            let n = v.numel() as i64;
            let w = flat.narrow(0, offset, n).view(v.size().as_slice());
            offset += n;
            if grad {
                w.set_requires_grad(true)
            } else {
                w
            }
        })
        .collect()
}

impl ParamStore {
    pub fn get(&self, id: ParamId) -> &Tensor {
        &self.views[id.0]
    }

    /// The parameter as the matrix products read it: in the compute kind (see
    /// [`ParamStore::set_compute`]).
    pub fn get_compute(&self, id: ParamId) -> &Tensor {
        match &self.shadow {
            Some((_, views)) => &views[id.0],
            None => &self.views[id.0],
        }
    }

    /// The number format of the matrix products: the compute copy's, else the parameters'
    /// own (see [`ParamStore::set_compute`]).
    pub fn compute(&self) -> Kind {
        self.shadow.as_ref().map_or_else(|| self.flat.kind(), |(copy, _)| copy.kind())
    }

    /// Makes the MLP products over these parameters run in `kind` (BFloat16): they read a copy
    /// of the parameters in `kind` ([`ParamStore::get_compute`]) and cast their input to it; the
    /// products accumulate in f32 and the network's output is cast back to the parameters'
    /// kind. Gradients are taken for both sets of views ([`ParamStore::grad_inputs`]) and
    /// summed into the parameters' kind ([`ParamStore::flatten_grads`]). A no-op for Double
    /// parameters (gradient checks).
    pub fn set_compute(&mut self, kind: Kind) {
        if self.flat.kind() == Kind::Float && kind != Kind::Float {
            let copy = tch::no_grad(|| self.flat.to_kind(kind));
            let views = views_of(&copy, &self.views, true);
            self.shadow = Some((copy, views));
        }
    }

    /// The library that runs the f32 products over these parameters ([`KernelPath`]).
    pub fn kernels(&self) -> KernelPath {
        self.path
    }

    /// Runs the f32 products over these parameters through `path`.
    pub fn set_kernels(&mut self, path: KernelPath) {
        self.path = path;
    }

    /// Copies the parameters into their compute-kind copy; to be called after every change of
    /// the values (optimiser steps, Polyak, loading).
    pub fn refresh(&self) {
        if let Some((copy, _)) = &self.shadow {
            tch::no_grad(|| copy.shallow_clone().copy_(&self.flat));
        }
    }

    /// A store over the same parameters (the same storage: every optimiser step, Polyak
    /// update and load shows through it) whose products run in the parameters' own kind,
    /// without the compute copy: what acting reads when the update runs in bf16 (design §2,
    /// "Number formats").
    pub fn wide_view(&self) -> ParamStore {
        ParamStore {
            flat: self.flat.shallow_clone(),
            names: self.names.clone(),
            views: self.views.iter().map(Tensor::shallow_clone).collect(),
            shadow: None,
            path: self.path,
        }
    }

    /// The compute-kind copy of the flat vector, if there is one (for tests).
    pub fn compute_flat(&self) -> Option<&Tensor> {
        self.shadow.as_ref().map(|(c, _)| c)
    }

    /// The tensors to take gradients for: the parameters' views, then (with a compute copy)
    /// the copy's views. [`ParamStore::flatten_grads`] sums the two.
    pub fn grad_inputs(&self) -> Vec<Tensor> {
        let mut v: Vec<Tensor> = self.views.iter().map(|t| t.shallow_clone()).collect();
        if let Some((_, views)) = &self.shadow {
            v.extend(views.iter().map(|t| t.shallow_clone()));
        }
        v
    }

    /// The parameter called `name` (e.g. `router.weight`), if there is one.
    pub fn by_name(&self, name: &str) -> Option<&Tensor> {
        self.names.iter().position(|n| n == name).map(|i| &self.views[i])
    }

    /// Overwrites the parameter called `name` with `values` (same shape), without gradient.
    pub fn set(&self, name: &str, values: &Tensor) -> Result<(), String> {
        let v = self.by_name(name).ok_or_else(|| format!("no parameter {name}; have {}", self.names.join(", ")))?;
        if v.size() != values.size() {
            return Err(format!("{name}: shape {:?}, given {:?}", v.size(), values.size()));
        }
        tch::no_grad(|| v.shallow_clone().copy_(&values.to_kind(v.kind()).to_device(v.device())));
        self.refresh();
        Ok(())
    }

    pub fn params(&self) -> &[Tensor] {
        &self.views
    }

    pub fn names(&self) -> &[String] {
        &self.names
    }

    /// The flat parameter vector (no grad). Writes to it change every view.
    pub fn flat(&self) -> &Tensor {
        &self.flat
    }

    pub fn numel(&self) -> usize {
        self.flat.numel()
    }

    /// Concatenates per-parameter gradients (for [`ParamStore::params`], or for
    /// [`ParamStore::grad_inputs`]: then each parameter's two are summed) into one flat
    /// gradient in the parameters' kind; a parameter the loss does not reach has an undefined
    /// gradient: zeros.
    pub fn flatten_grads(&self, grads: &[Tensor]) -> Tensor {
        let n = self.views.len();
        assert!(grads.len() == n || grads.len() == 2 * n, "{} gradients for {n} parameters", grads.len());
        self.flatten_grads_host(grads).unwrap_or_else(|| self.flatten_grads_kernels(grads))
    }

    /// [`ParamStore::flatten_grads`] for a backward pass written out: one gradient per
    /// parameter, in the store's order, taken in the compute kind (through the compute copy
    /// when there is one, so these are the copy's gradients).
    pub fn flatten_compute_grads(&self, grads: Vec<Tensor>) -> Tensor {
        if self.shadow.is_none() {
            return self.flatten_grads(&grads);
        }
        let mut both: Vec<Tensor> = (0..self.views.len()).map(|_| Tensor::new()).collect();
        both.extend(grads);
        self.flatten_grads(&both)
    }

    /// [`ParamStore::flatten_grads`] in one pass on the CPU: each parameter's f32 gradient plus
    /// (bf16 mode) its copy's bf16 gradient, written into one new f32 vector; the same bits as
    /// the kernel path (bfloat16 to f32 is exact, and the sum is the same f32 addition), without
    /// a conversion, an addition and a reshape per parameter and the concatenation. None when a
    /// gradient is not a contiguous CPU tensor of the expected kind and size.
    pub fn flatten_grads_host(&self, grads: &[Tensor]) -> Option<Tensor> {
        let n = self.views.len();
        let fits =
            |g: &Tensor, i: usize, kind: Kind| !g.defined() || (is_host(g, kind) && g.numel() == self.views[i].numel());
        if !is_host(&self.flat, Kind::Float) {
            return None;
        }
        // The copies' gradients, when given, are bf16 (the only compute kind with a copy).
        for i in 0..n {
            if !fits(&grads[i], i, Kind::Float) || grads.get(n + i).is_some_and(|c| !fits(c, i, Kind::BFloat16)) {
                return None;
            }
        }
        let out = Tensor::empty([self.numel() as i64], (Kind::Float, Device::Cpu));
        // SAFETY: `out` is new and only written through this slice; the gradients were checked to
        // be contiguous CPU tensors of their kinds and sizes, and are only read.
        let dst = unsafe { f32s_mut(&out) };
        let mut at = 0;
        for i in 0..n {
            let d = &mut dst[at..at + self.views[i].numel()];
            at += d.len();
            let own = Some(&grads[i]).filter(|g| g.defined());
            let copy = grads.get(n + i).filter(|g| g.defined());
            // SAFETY: as above.
            unsafe {
                match (own, copy) {
                    (Some(g), None) => d.copy_from_slice(f32s(g)),
                    (None, Some(c)) => {
                        d.iter_mut().zip(elements::<u16>(c)).for_each(|(x, &b)| *x = bf16_to_f32(b));
                    }
                    (Some(g), Some(c)) => d
                        .iter_mut()
                        .zip(f32s(g))
                        .zip(elements::<u16>(c))
                        .for_each(|((x, &a), &b)| *x = a + bf16_to_f32(b)),
                    (None, None) => d.fill(0.0),
                }
            }
        }
        Some(out)
    }

    /// [`ParamStore::flatten_grads`] in libtorch kernels (any device and kind).
    pub fn flatten_grads_kernels(&self, grads: &[Tensor]) -> Tensor {
        let n = self.views.len();
        let kind = self.flat.kind();
        let parts: Vec<Tensor> = (0..n)
            .map(|i| {
                let own = &grads[i];
                let copy = grads.get(n + i).filter(|g| g.defined());
                let g = match (own.defined(), copy) {
                    (true, None) => own.shallow_clone(),
                    (false, Some(c)) => c.to_kind(kind),
                    (true, Some(c)) => own + c.to_kind(kind),
                    (false, None) => return self.views[i].detach().zeros_like().reshape([-1]),
                };
                g.reshape([-1])
            })
            .collect();
        Tensor::cat(&parts, 0)
    }

    /// Copies the values into a host vector (for checkpoints and tests).
    pub fn to_vec(&self) -> Vec<f32> {
        tensor_to_vec(&self.flat)
    }

    /// Overwrites every value (shapes must match).
    pub fn load(&self, values: &[f32]) -> Result<(), String> {
        if values.len() != self.numel() {
            return Err(format!("{} values, the network has {}", values.len(), self.numel()));
        }
        tch::no_grad(|| {
            let src = Tensor::from_slice(values).to_kind(self.flat.kind()).to_device(self.flat.device());
            let mut flat = self.flat.shallow_clone();
            flat.copy_(&src);
        });
        self.refresh();
        Ok(())
    }

    /// A second store with the same layout, a copy of the values and of the compute copy (for
    /// target networks, which take no gradients).
    pub fn duplicate(&self) -> ParamStore {
        let flat = tch::no_grad(|| self.flat.copy());
        let views = views_of(&flat, &self.views, false);
        let shadow = self.shadow.as_ref().map(|(c, v)| {
            let copy = tch::no_grad(|| c.copy());
            let views = views_of(&copy, v, false);
            (copy, views)
        });
        ParamStore { flat, names: self.names.clone(), views, shadow, path: self.path }
    }
}

pub fn tensor_to_vec(t: &Tensor) -> Vec<f32> {
    let t = t.to_device(Device::Cpu).to_kind(Kind::Float).contiguous().view([-1]);
    let n = t.numel();
    let mut out = vec![0.0f32; n];
    t.copy_data(&mut out, n);
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use sacmoe_core::seed::stream;

    #[test]
    fn views_share_the_flat_storage() {
        let mut b = ParamBuilder::new();
        let (w, bias) = b.linear("fc", 3, 2, &mut stream(0, "init"));
        let store = b.build(Device::Cpu, Kind::Float);
        assert_eq!(store.numel(), 8);
        assert_eq!(store.get(w).size(), vec![2, 3]);
        assert!(store.get(w).requires_grad() && store.get(w).is_leaf());
        let all = store.to_vec();
        assert!(all.iter().all(|v| v.abs() <= 1.0 / 3f32.sqrt()));
        store.load(&[1.0; 8]).unwrap();
        assert_eq!(tensor_to_vec(store.get(bias)), vec![1.0, 1.0]);
        assert!(store.load(&[1.0; 7]).is_err());
    }

    /// The one-pass gradient gathering gives the kernel path's bits, for f32 stores and for bf16
    /// stores (own gradient + the copy's bf16 gradient), with a parameter that got no gradient.
    #[test]
    fn gathering_gradients_on_the_host_equals_the_kernels() {
        for compute in [Kind::Float, Kind::BFloat16] {
            let mut b = ParamBuilder::new();
            let (w1, b1) = b.linear("fc1", 5, 7, &mut stream(1, "init"));
            let (w2, _unused) = b.linear("fc2", 7, 3, &mut stream(2, "init"));
            let mut store = b.build(Device::Cpu, Kind::Float);
            store.set_compute(compute);
            let x = Tensor::randn([4, 5], (Kind::Float, Device::Cpu));
            // fc1 in the compute kind (through the copy when there is one), fc2's weight in f32.
            let h = x.to_kind(store.compute()).matmul(&store.get_compute(w1).tr()) + store.get_compute(b1);
            let loss = h.to_kind(Kind::Float).relu().matmul(&store.get(w2).tr()).square().sum(Kind::Float);
            let inputs = store.grad_inputs();
            let grads = Tensor::run_backward(&[loss], &inputs, false, false);
            let grads: Vec<Tensor> = grads.into_iter().collect();
            let host = store.flatten_grads_host(&grads).expect("host path");
            let kernels = store.flatten_grads_kernels(&grads);
            assert_eq!(tensor_to_vec(&host), tensor_to_vec(&kernels), "{compute:?}");
            assert!(tensor_to_vec(&host).iter().any(|g| *g != 0.0));
            // A gradient on another layout falls back to the kernels.
            let mut odd = grads.iter().map(Tensor::shallow_clone).collect::<Vec<_>>();
            let first = odd.iter().position(Tensor::defined).unwrap();
            odd[first] = odd[first].tr().contiguous().tr();
            assert!(store.flatten_grads_host(&odd).is_none());
        }
    }
}
