//! Embeds the folder of libmujoco (`MUJOCO_DYNAMIC_LINK_DIR`, set in .cargo/config.toml) as an
//! rpath, so binaries built with the `mujoco` feature start without `LD_LIBRARY_PATH`.
//! (Link arguments of deeprl-envs' own build script do not reach dependent crates.) With the
//! `python` feature, libpython's folder too, so the embedded interpreter is the one pyo3 built
//! against (not another of the same name on the loader's path).

fn main() {
    println!("cargo::rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    let target_os = std::env::var("CARGO_CFG_TARGET_OS").unwrap_or_default();
    if let Ok(dir) = std::env::var("MUJOCO_DYNAMIC_LINK_DIR")
        && (target_os == "linux" || target_os == "macos")
    {
        println!("cargo::rustc-link-arg=-Wl,-rpath,{dir}");
    }
    #[cfg(feature = "python")]
    pyo3_build_config::add_libpython_rpath_link_args();
}
