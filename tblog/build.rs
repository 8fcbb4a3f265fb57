//! Generates the Rust messages from TensorBoard's own protos: `proto/tensorboard.binpb` is the
//! FileDescriptorSet of `tensorboard/compat/proto/event.proto` and its imports, as the pinned
//! `tensorboard` wheel compiled them (`python/tb_descriptors.py`), so no `protoc` is needed.

use prost::Message;

fn main() -> std::io::Result<()> {
    let path = "proto/tensorboard.binpb";
    println!("cargo:rerun-if-changed={path}");
    let fds = prost_types::FileDescriptorSet::decode(std::fs::read(path)?.as_slice())?;
    prost_build::Config::new().compile_fds(fds)
}
