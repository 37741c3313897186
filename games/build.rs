//! mujoco-rs links `libmujoco.so` from `MUJOCO_DYNAMIC_LINK_DIR` but sets no
//! run-time search path; without one, every binary of this package (tests,
//! benches, examples) fails to find `libmujoco.so.3.17.0` when it starts.
//! `scripts/setup.sh` prints the folder to use.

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
