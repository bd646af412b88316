//! With MuJoCo (Walker2d), records where its shared library lies in the extension's rpath, so
//! that `import sacmoe` loads it without LD_LIBRARY_PATH (scripts/env.sh sets the folder).
fn main() {
    println!("cargo:rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    if std::env::var_os("CARGO_FEATURE_MUJOCO").is_some() {
        if let Some(dir) = std::env::var_os("MUJOCO_DYNAMIC_LINK_DIR") {
            println!("cargo:rustc-link-arg=-Wl,-rpath,{}", dir.to_string_lossy());
        }
    }
}
