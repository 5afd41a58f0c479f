//! Builds the mock's gRPC server from the agones crate's own protos (`proto/sdk` in the crate's
//! source, as cargo unpacked it): the version the lock file holds, so the server speaks exactly
//! what the client does. Needs `protoc`, as the agones crate itself does.

use std::path::{Path, PathBuf};

fn main() {
    let proto = agones_protos();
    println!("cargo:rerun-if-changed=../../Cargo.lock");
    let sdk = proto.join("sdk");
    tonic_build::configure()
        .build_client(false)
        .compile_protos(
            &[sdk.join("sdk.proto"), sdk.join("beta/beta.proto")],
            &[
                proto.join("googleapis"),
                proto.join("grpc-gateway"),
                sdk.join("beta"),
                sdk,
            ],
        )
        .unwrap_or_else(|err| {
            panic!("cannot build the agones protos (is protoc installed?): {err}")
        });
}

/// `proto/` of the agones crate the workspace's lock file pins, in cargo's registry sources.
fn agones_protos() -> PathBuf {
    let manifest = PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").expect("set by cargo"));
    let lock = manifest.join("../../Cargo.lock");
    let text = std::fs::read_to_string(&lock)
        .unwrap_or_else(|err| panic!("cannot read {}: {err}", lock.display()));
    let version = text
        .split("[[package]]")
        .find(|package| package.contains("\nname = \"agones\"\n"))
        .and_then(|package| {
            package
                .lines()
                .find_map(|line| line.strip_prefix("version = \""))
                .map(|v| v.trim_end_matches('"').to_owned())
        })
        .expect("the lock file pins the agones crate");
    let home = std::env::var_os("CARGO_HOME")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| Path::new(&h).join(".cargo")))
        .expect("CARGO_HOME or HOME is set");
    let sources = home.join("registry/src");
    let crate_dir = format!("agones-{version}");
    std::fs::read_dir(&sources)
        .unwrap_or_else(|err| panic!("cannot read {}: {err}", sources.display()))
        .filter_map(Result::ok)
        .map(|index| index.path().join(&crate_dir).join("proto"))
        .find(|proto| proto.join("sdk/sdk.proto").is_file())
        .unwrap_or_else(|| {
            panic!(
                "no {crate_dir}/proto/sdk/sdk.proto under {}: fetch the workspace's crates first",
                sources.display()
            )
        })
}
