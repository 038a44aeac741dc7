//! With the `mujoco` feature, embeds the folder of libmujoco (`MUJOCO_DYNAMIC_LINK_DIR`, the
//! folder mujoco-rs links against) as an rpath of this crate's tests, benches and examples,
//! so they start without `LD_LIBRARY_PATH`.

fn main() {
    println!("cargo::rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    if std::env::var_os("CARGO_FEATURE_MUJOCO").is_none() {
        return;
    }
    if let Ok(dir) = std::env::var("MUJOCO_DYNAMIC_LINK_DIR") {
        let target_os = std::env::var("CARGO_CFG_TARGET_OS").unwrap_or_default();
        if target_os == "linux" || target_os == "macos" {
            println!("cargo::rustc-link-arg=-Wl,-rpath,{dir}");
        }
    }
}
