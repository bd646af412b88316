// Bakes the libtorch folder found by scripts/env.sh into the rpath of test binaries, so they run
// without LD_LIBRARY_PATH, and compiles the oneDNN shim (csrc/onednn.cpp) against the same
// libtorch's headers, with the C++ ABI torch-sys found for it.
fn main() {
    println!("cargo:rerun-if-env-changed=SACMOE_LIBTORCH_LIB");
    println!("cargo:rerun-if-changed=csrc/onednn.cpp");
    if let Ok(lib) = std::env::var("SACMOE_LIBTORCH_LIB") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{lib}");
    }
    // Set by torch-sys (links = "tch") for its direct dependents.
    let lib = std::env::var("DEP_TCH_LIBTORCH_LIB").expect("torch-sys gives the libtorch folder");
    let include = std::path::Path::new(&lib).join("../include");
    let abi = std::env::var("DEP_TCH_CXX11_ABI").unwrap_or_else(|_| "1".into());
    cc::Build::new()
        .cpp(true)
        .pic(true)
        .warnings(false)
        .include(&include)
        .include(include.join("torch/csrc/api/include"))
        .flag("-std=c++17")
        .flag(format!("-D_GLIBCXX_USE_CXX11_ABI={abi}"))
        .flag("-DGLOG_USE_GLOG_EXPORT")
        .file("csrc/onednn.cpp")
        .compile("sacmoe_onednn");
}
