//! Bundles: `bundle.json` plus its ONNX files (docs/runtime.md, "Bundles").
//!
//! [`manifest`] reads and validates the manifest on its own; [`Bundle::open`]
//! adds the checks that need the files; [`write()`] writes a bundle. Every
//! per-network collection is a [`Networks`] table indexed by [`NetworkId`].

mod interface;
pub mod manifest;
mod networks;
mod open;
#[cfg(all(test, feature = "synth"))]
mod tests;
mod write;

pub use interface::real_inputs;
pub use manifest::{MANIFEST_FILE, Manifest, NetworkSpec};
pub use networks::{NetworkId, Networks};
pub use open::{Bundle, LoadedNetwork};
pub use write::{file_name, write};
