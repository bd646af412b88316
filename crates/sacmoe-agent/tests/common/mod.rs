//! Helpers shared by the gradient tests.

#![allow(clippy::unwrap_used, dead_code)]

use sacmoe_agent::params::{tensor_to_vec, ParamStore};
use tch::Tensor;

/// Compares the analytic gradient `grad` with central differences of `f` over every element
/// of `store` (which must hold f64 values: perturbations of 1e-6 are lost in f32).
pub fn check_gradient(store: &ParamStore, grad: &[f32], f: &dyn Fn() -> f64, what: &str) {
    assert_eq!(store.flat().kind(), tch::Kind::Double, "gradient checks need f64 parameters");
    let flat = store.flat().shallow_clone();
    let h = 1e-6;
    assert_eq!(grad.len(), store.numel());
    for (k, &an) in grad.iter().enumerate() {
        let orig = flat.double_value(&[k as i64]);
        let set = |v: f64| {
            let _ = tch::no_grad(|| flat.get(k as i64).fill_(v));
        };
        set(orig + h);
        let up = f();
        set(orig - h);
        let down = f();
        set(orig);
        let fd = (up - down) / (2.0 * h);
        let an = f64::from(an);
        let err = (fd - an).abs() / (1e-4 + fd.abs().max(an.abs()));
        assert!(err < 1e-4, "{what}: parameter {k}: analytic {an}, finite difference {fd}");
    }
}

/// The gradient of `loss` for every parameter of `store`, flattened.
pub fn gradient(store: &ParamStore, loss: &Tensor) -> Vec<f32> {
    let g = Tensor::run_backward(&[loss], &store.grad_inputs(), false, false);
    tensor_to_vec(&store.flatten_grads(&g))
}
