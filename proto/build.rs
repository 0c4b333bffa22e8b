//! Generates the gRPC code of `proto/mdd/v1/*.proto` (messages, clients, servers) and the file descriptor set
//! that the coordinator's server reflection serves. protoc comes from the `protoc-bin-vendored` crate.

use std::path::PathBuf;

const PROTOS: [&str; 3] = [
    "mdd/v1/types.proto",
    "mdd/v1/jobs.proto",
    "mdd/v1/workers.proto",
];

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let protoc = protoc_bin_vendored::protoc_bin_path()?;
    // prost-build finds protoc through PROTOC.
    std::env::set_var("PROTOC", protoc);
    let out_dir = PathBuf::from(std::env::var("OUT_DIR")?);
    tonic_prost_build::configure()
        .file_descriptor_set_path(out_dir.join("mdd_v1_descriptor.bin"))
        // Exchange payloads and checkpoint chunks travel as reference-counted buffers, not copied vectors.
        .bytes(".mdd.v1")
        .compile_protos(&PROTOS, &["."])?;
    for p in PROTOS {
        println!("cargo:rerun-if-changed={p}");
    }
    Ok(())
}
