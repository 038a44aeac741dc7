//! With the `mujoco` feature, embeds libmujoco's folder (`MUJOCO_DYNAMIC_LINK_DIR`, from
//! .cargo/config.toml) as an rpath of the extension module, so `import deeprl` finds it without
//! `LD_LIBRARY_PATH` (a dependency's link arguments do not reach this cdylib).

fn main() {
    println!("cargo::rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    let target_os = std::env::var("CARGO_CFG_TARGET_OS").unwrap_or_default();
    if std::env::var_os("CARGO_FEATURE_MUJOCO").is_some()
        && let Ok(dir) = std::env::var("MUJOCO_DYNAMIC_LINK_DIR")
        && (target_os == "linux" || target_os == "macos")
    {
        println!("cargo::rustc-link-arg=-Wl,-rpath,{dir}");
    }
}
