//! Parses and validates every shader with naga, as wgpu does when it builds a shader module,
//! so a broken shader fails `cargo test` instead of the server's first frame.

use std::collections::BTreeSet;
use std::path::Path;

use naga::valid::{Capabilities, ValidationFlags, Validator};

#[test]
fn every_shader_parses_and_validates() {
    for (name, source) in mrdome_shaders::ALL {
        let module = match naga::front::wgsl::parse_str(source) {
            Ok(module) => module,
            Err(err) => panic!("{name} does not parse:\n{}", err.emit_to_string(source)),
        };
        let mut validator = Validator::new(ValidationFlags::all(), Capabilities::default());
        if let Err(err) = validator.validate(&module) {
            panic!("{name} does not validate:\n{}", err.emit_to_string(source));
        }
        assert!(!module.entry_points.is_empty(), "{name} has no entry point");
    }
}

#[test]
fn every_wgsl_file_is_listed_in_all() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let on_disk: BTreeSet<String> = std::fs::read_dir(&dir)
        .unwrap_or_else(|err| panic!("reading {}: {err}", dir.display()))
        .filter_map(|entry| entry.ok())
        .map(|entry| entry.file_name().to_string_lossy().into_owned())
        .filter(|name| name.ends_with(".wgsl"))
        .collect();
    let listed: BTreeSet<String> = mrdome_shaders::ALL
        .iter()
        .chain(mrdome_shaders::PARTS)
        .map(|(name, _)| (*name).to_owned())
        .collect();
    assert_eq!(
        on_disk, listed,
        "shaders/src/*.wgsl and mrdome_shaders::ALL disagree"
    );
    // A file may make several pipelines (with different parts), each listed once; a part is
    // never a pipeline of its own.
    let pipelines: BTreeSet<(&str, &str)> = mrdome_shaders::ALL.iter().copied().collect();
    assert_eq!(
        pipelines.len(),
        mrdome_shaders::ALL.len(),
        "a shader appears twice in ALL"
    );
    let parts: BTreeSet<&str> = mrdome_shaders::PARTS.iter().map(|(n, _)| *n).collect();
    assert_eq!(
        parts.len(),
        mrdome_shaders::PARTS.len(),
        "a part is listed twice"
    );
    assert!(
        mrdome_shaders::ALL.iter().all(|(n, _)| !parts.contains(n)),
        "a part is also listed as a pipeline"
    );
}

#[test]
fn listed_sources_match_their_files() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    for (name, source) in mrdome_shaders::ALL {
        let on_disk = std::fs::read_to_string(dir.join(name))
            .unwrap_or_else(|err| panic!("reading {name}: {err}"));
        // The file itself, followed by the appended parts it uses.
        let mut rest = source.strip_prefix(on_disk.as_str());
        while let Some(tail) = rest.filter(|t| !t.is_empty()) {
            rest = mrdome_shaders::PARTS
                .iter()
                .find_map(|(_, part)| tail.strip_prefix(part));
        }
        assert!(
            rest.is_some(),
            "{name} in ALL is not the file of that name (plus some of PARTS)"
        );
    }
}
