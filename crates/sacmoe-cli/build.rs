// Bakes the libtorch and MuJoCo folders found by scripts/env.sh into the rpath of the binary and
// the test binaries, so they run without LD_LIBRARY_PATH.
fn main() {
    println!("cargo:rerun-if-env-changed=SACMOE_LIBTORCH_LIB");
    println!("cargo:rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    if let Ok(lib) = std::env::var("SACMOE_LIBTORCH_LIB") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{lib}");
    }
    if let (Ok(lib), true) = (std::env::var("MUJOCO_DYNAMIC_LINK_DIR"), std::env::var("CARGO_FEATURE_MUJOCO").is_ok()) {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{lib}");
    }
}
