//! The library links `libmujoco.so` through dmat-games, whose own build
//! script gives only its own binaries a run-time search path; without one
//! here, `libdmat_games.so` (and this crate's tests) would not find MuJoCo
//! when loaded. `scripts/setup.sh` prints the folder to use.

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
