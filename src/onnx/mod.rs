//! ONNX files: the protobuf messages, and writers for the networks dmat ships.

pub mod mlp;
pub mod proto;
