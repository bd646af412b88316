// Bakes the libtorch folder found by scripts/env.sh into the rpath of test binaries, so they run
// without LD_LIBRARY_PATH.
fn main() {
    println!("cargo:rerun-if-env-changed=SACMOE_LIBTORCH_LIB");
    if let Ok(lib) = std::env::var("SACMOE_LIBTORCH_LIB") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{lib}");
    }
}
