// oneDNN's f32 linear for tch tensors (docs/design.md §2, "Kernel paths"): libtorch's `mm` and
// `addmm` run f32 products on MKL, which on AMD cores takes its AVX2 code path (on Zen 5 about
// half the core's peak); the same wheel's oneDNN (the `mkldnn::_linear_pointwise` operator that
// torch.compile's CPU backend calls) takes dense tensors and runs them at the core's peak.
// The operator is registered by libtorch_cpu at load time; tch generates no binding for it,
// so it is called here through the dispatcher. Errors come back as text, never as exceptions
// across the C boundary.
#include <ATen/ATen.h>
#include <ATen/core/dispatch/Dispatcher.h>

#include <cstring>
#include <exception>
#include <optional>
#include <string_view>

namespace {

using LinearPointwise = at::Tensor(const at::Tensor &, const at::Tensor &, const std::optional<at::Tensor> &,
                                   std::string_view, c10::List<std::optional<at::Scalar>>,
                                   std::optional<std::string_view>);

const c10::TypedOperatorHandle<LinearPointwise> &linear_pointwise() {
    static const auto op =
        c10::Dispatcher::singleton().findSchemaOrThrow("mkldnn::_linear_pointwise", "").typed<LinearPointwise>();
    return op;
}

void set_error(char *err, size_t len, const char *what) {
    if (len == 0) return;
    std::strncpy(err, what, len - 1);
    err[len - 1] = '\0';
}

}  // namespace

extern "C" {

// y = x w^T (+ b): x [m, k], w [n, k] (any strides), b [n] or null. Returns a new tensor
// (owned by the caller, as tch's own functions return them) or null with `err` set.
at::Tensor *sacmoe_onednn_linear(const at::Tensor *x, const at::Tensor *w, const at::Tensor *b, char *err,
                                 size_t err_len) {
    try {
        std::optional<at::Tensor> bias;
        if (b != nullptr) bias = *b;
        return new at::Tensor(linear_pointwise().call(*x, *w, bias, "none", c10::List<std::optional<at::Scalar>>(), std::nullopt));
    } catch (const std::exception &e) {
        set_error(err, err_len, e.what());
        return nullptr;
    }
}

// Whether autograd records operations on this thread (the shim's operator has no backward, so
// products that autograd must see go through libtorch's own).
bool sacmoe_grad_enabled() { return c10::GradMode::is_enabled(); }

}  // extern "C"
