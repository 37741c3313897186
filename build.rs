//! With the `games` feature, the `dmat-run` binary and its tests link
//! MuJoCo through `dmat-games`; mujoco-rs sets no run-time search path and
//! the games crate's link arguments do not reach this package's binaries,
//! so the folder from `scripts/setup.sh` is added here. Without the
//! feature this script does nothing.

fn main() {
    println!("cargo:rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    if std::env::var_os("CARGO_FEATURE_GAMES").is_none() {
        return;
    }
    match std::env::var("MUJOCO_DYNAMIC_LINK_DIR") {
        Ok(dir) if !dir.is_empty() => {
            println!("cargo:rustc-link-arg-bins=-Wl,-rpath,{dir}");
            println!("cargo:rustc-link-arg-tests=-Wl,-rpath,{dir}");
        }
        _ => println!(
            "cargo:warning=MUJOCO_DYNAMIC_LINK_DIR is not set: run `eval \"$(bash scripts/setup.sh)\"` first"
        ),
    }
}
