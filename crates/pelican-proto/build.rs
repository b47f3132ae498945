//! Compiles `proto/pelican/v1/*.proto` with protox (pure Rust, so no system `protoc`) and hands
//! the descriptor set to tonic-prost-build. The encoded descriptor set is also written to
//! OUT_DIR for gRPC reflection.

use std::path::PathBuf;

use prost::Message;

const PROTO_FILES: &[&str] = &[
    "pelican/v1/common.proto",
    "pelican/v1/embodiments.proto",
    "pelican/v1/rollouts.proto",
    "pelican/v1/evaluator.proto",
    "pelican/v1/selection.proto",
    "pelican/v1/evaluation.proto",
    "pelican/v1/imagination.proto",
];

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let manifest_dir = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR")?);
    let proto_root = manifest_dir.join("../../proto");
    println!("cargo:rerun-if-changed={}", proto_root.display());

    let descriptors = protox::compile(PROTO_FILES, [&proto_root])?;
    let out_dir = PathBuf::from(std::env::var("OUT_DIR")?);
    std::fs::write(
        out_dir.join("pelican_descriptor.bin"),
        descriptors.encode_to_vec(),
    )?;

    tonic_prost_build::configure()
        .build_client(true)
        .build_server(true)
        .compile_fds(descriptors)?;
    Ok(())
}
