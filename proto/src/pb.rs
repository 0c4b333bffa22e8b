//! The generated gRPC API (`proto/mdd/v1`): messages, the job and worker service clients and servers.

#![allow(clippy::all, missing_docs)]

pub mod v1 {
    tonic::include_proto!("mdd.v1");

    /// The encoded file descriptor set of the API, served by the coordinator's gRPC reflection.
    pub const FILE_DESCRIPTOR_SET: &[u8] = tonic::include_file_descriptor_set!("mdd_v1_descriptor");
}

pub use v1::*;

/// Largest gRPC message either side accepts: an exchange of 640×192 batch 12 (two f16 maps) is ~5.9 MB.
pub const MAX_MESSAGE_BYTES: usize = 64 << 20;

/// Size of the data pieces of a streamed checkpoint.
pub const CHUNK_BYTES: usize = 1 << 20;
