//! Compiles proto/explore.proto with protox (pure Rust, no protoc binary) and generates the
//! tonic services.

fn main() -> Result<(), Box<dyn std::error::Error>> {
    println!("cargo:rerun-if-changed=proto/explore.proto");
    let descriptors = protox::compile(["proto/explore.proto"], ["proto"])?;
    tonic_prost_build::configure().bytes(".").compile_fds(descriptors)?;
    Ok(())
}
