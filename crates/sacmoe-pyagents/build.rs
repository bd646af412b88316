//! The extension links the libtorch of the torch wheel it was built against
//! (`LIBTORCH_USE_PYTORCH=1`, scripts/env.sh). `sacmoe_agents` imports torch before it, so the
//! process already holds that libtorch and the loader reuses it; the run path beside it
//! (`site-packages/torch/lib`, seen from `site-packages/sacmoe_agents/`) finds it otherwise.
fn main() {
    println!("cargo:rustc-link-arg-cdylib=-Wl,-rpath,$ORIGIN/../torch/lib");
}
