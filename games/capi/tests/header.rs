//! `include/dmat_games.h` is generated from `games/capi/src/` by cbindgen
//! (configured by `games/capi/cbindgen.toml`) and committed. This test
//! regenerates it and fails when the committed file differs;
//! `DMAT_BLESS=1 cargo test -p dmat-games-capi --test header` writes the
//! regenerated header instead.

use std::path::Path;

#[test]
fn header_matches_the_code() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let config = cbindgen::Config::from_file(root.join("cbindgen.toml")).expect("cbindgen.toml");
    let bindings = cbindgen::Builder::new()
        .with_src(root.join("src/lib.rs"))
        .with_config(config)
        .generate()
        .expect("cbindgen could not generate the header");
    let mut generated = Vec::new();
    bindings.write(&mut generated);
    let generated = String::from_utf8(generated).expect("the header is UTF-8");
    let path = root.join("../../include/dmat_games.h");
    if std::env::var_os("DMAT_BLESS").is_some_and(|v| v == "1") {
        std::fs::write(&path, &generated).unwrap();
        return;
    }
    let committed = std::fs::read_to_string(&path).unwrap_or_default();
    assert!(
        committed == generated,
        "include/dmat_games.h is out of date with games/capi/src/; regenerate it with \
         `DMAT_BLESS=1 cargo test -p dmat-games-capi --test header` and commit it"
    );
}
