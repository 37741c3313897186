//! mujoco-rs sets no run-time search path and the games crate's link
//! arguments do not reach this package's binary and tests, so the MuJoCo
//! folder from `scripts/setup.sh` is put on their rpath here.

fn main() {
    println!("cargo:rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    match std::env::var("MUJOCO_DYNAMIC_LINK_DIR") {
        Ok(dir) if !dir.is_empty() => {
            println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}");
        }
        _ => println!(
            "cargo:warning=MUJOCO_DYNAMIC_LINK_DIR is not set: run `eval \"$(bash scripts/setup.sh)\"` first"
        ),
    }
}
