//! The table of fuzz targets: each one's name (its folder under `fuzz/corpus/` and
//! `fuzz/regressions/`, and its libFuzzer binary) and the function that takes its bytes.

use std::path::{Path, PathBuf};

/// One fuzz target.
#[derive(Debug, Clone, Copy)]
pub struct Target {
    /// The name of its corpus folder and of its libFuzzer binary.
    pub name: &'static str,
    /// Decodes any bytes: `true` when the decoder accepted them (every seed is accepted),
    /// `false` when it refused them; panics only where a decoder breaks its contract.
    pub run: fn(&[u8]) -> bool,
}

/// Every fuzz target, in the order `deploy/fuzz.sh` and CI run them.
pub const TARGETS: &[Target] = &[
    Target {
        name: "camera_frame",
        run: crate::frames::camera_frame,
    },
    Target {
        name: "environment_frame",
        run: crate::frames::environment_frame,
    },
    Target {
        name: "rendered_frame",
        run: crate::frames::rendered_frame,
    },
    Target {
        name: "client_message",
        run: crate::messages::client_message,
    },
    Target {
        name: "server_message",
        run: crate::messages::server_message,
    },
    Target {
        name: "jpeg",
        run: crate::images::jpeg,
    },
    Target {
        name: "image_file",
        run: crate::images::image_file,
    },
    Target {
        name: "hdr",
        run: crate::images::hdr,
    },
    Target {
        name: "scene",
        run: crate::scene::scene,
    },
    Target {
        name: "outline",
        run: crate::outline::outline,
    },
];

/// The target of this name.
pub fn target(name: &str) -> Option<&'static Target> {
    TARGETS.iter().find(|t| t.name == name)
}

impl Target {
    /// Its checked-in seed corpus, `fuzz/corpus/NAME/`.
    pub fn corpus_dir(&self) -> PathBuf {
        fuzz_dir().join("corpus").join(self.name)
    }

    /// Its checked-in regression inputs, `fuzz/regressions/NAME/`: every input that once made
    /// it fail.
    pub fn regressions_dir(&self) -> PathBuf {
        fuzz_dir().join("regressions").join(self.name)
    }
}

/// The `fuzz/` folder of the repository.
pub fn fuzz_dir() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}
