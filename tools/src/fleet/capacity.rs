//! The capacity file: how many users one render device sustains, per scene and frame size, as
//! `mrdome bench capacity --out FILE` measured it, and what `mrdome fleet` reads.
//!
//! A small JSON object, versioned so that a reader refuses what it does not understand:
//!
//! ```json
//! {
//!   "format": "mrdome-capacity",
//!   "version": 1,
//!   "adapter": "llvmpipe (LLVM 15.0.6, 256 bits)",
//!   "backend": "Vulkan",
//!   "device_type": "Cpu",
//!   "mrdome_version": "0.1.0",
//!   "fps": 15.0,
//!   "min_fps_fraction": 0.95,
//!   "warm_up_seconds": 2.0,
//!   "probe_seconds": 5.0,
//!   "entries": [
//!     { "scene": "demo-dome", "width": 640, "height": 480, "users_per_device": 3,
//!       "fps_min": 14.8, "fps_mean": 14.9, "p99_ms": 120.5, "probes": [] }
//!   ]
//! }
//! ```
//!
//! `users_per_device` is the most users streaming at `fps` that one device served with every
//! user getting at least `min_fps_fraction` of it and no error; `fps_min`, `fps_mean` and
//! `p99_ms` are measured at that count; `probes` lists every count tried. A scene is named by
//! its file's stem (`scenes/fire.json` is `fire`). Unknown fields are refused, so a typo in a
//! hand-written file is not silently ignored.

use std::path::Path;

use serde::{Deserialize, Serialize};

/// What the file's `format` says.
pub const FORMAT: &str = "mrdome-capacity";
/// The one version of the format this build reads and writes.
pub const VERSION: u32 = 1;

/// A capacity file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CapacityFile {
    pub format: String,
    pub version: u32,
    /// The render adapter, as wgpu names it.
    pub adapter: String,
    pub backend: String,
    pub device_type: String,
    /// The `mrdome` that measured it.
    pub mrdome_version: String,
    /// Frames a second each user streamed.
    pub fps: f64,
    /// The share of `fps` every user had to get for a count to count as sustained.
    pub min_fps_fraction: f64,
    /// Seconds of each probe before its frame rates are counted, and seconds counted.
    pub warm_up_seconds: f64,
    pub probe_seconds: f64,
    pub entries: Vec<CapacityEntry>,
}

/// One scene at one frame size.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CapacityEntry {
    /// The scene file's stem.
    pub scene: String,
    pub width: u32,
    pub height: u32,
    /// The most users one device sustained (0: not even one).
    pub users_per_device: u32,
    /// At `users_per_device` (at one user where none was sustained): the slowest user's frame
    /// rate, the users' mean, and the p99 latency of answered frames.
    pub fps_min: f64,
    pub fps_mean: f64,
    pub p99_ms: f64,
    /// Every count tried, in the order tried.
    #[serde(default)]
    pub probes: Vec<Probe>,
}

/// One count of users tried.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Probe {
    pub users: u32,
    pub fps_min: f64,
    pub fps_mean: f64,
    pub p99_ms: f64,
    pub errors: usize,
    pub sustained: bool,
}

/// Why a capacity file, or a look-up in it, was refused.
#[derive(Debug, thiserror::Error)]
pub enum CapacityError {
    #[error("cannot read the capacity file {path}: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
    #[error("the capacity file {path} is not valid: {reason}")]
    Invalid { path: String, reason: String },
    #[error(
        "the capacity file {path} is version {found}; this mrdome reads version {VERSION} \
         (measure again with `mrdome bench capacity --out FILE`)"
    )]
    Version { path: String, found: u64 },
    #[error(
        "the capacity file has no entry for scene {scene} at {width}x{height}; it has: {available}"
    )]
    Missing {
        scene: String,
        width: u32,
        height: u32,
        available: String,
    },
    #[error("the capacity file has no scene at {width}x{height}; it has: {available}")]
    NoSize {
        width: u32,
        height: u32,
        available: String,
    },
}

impl CapacityFile {
    /// An empty file for these measurements.
    pub fn new(adapter: String, backend: String, device_type: String) -> Self {
        Self {
            format: FORMAT.into(),
            version: VERSION,
            adapter,
            backend,
            device_type,
            mrdome_version: env!("CARGO_PKG_VERSION").into(),
            fps: 15.0,
            min_fps_fraction: 0.95,
            warm_up_seconds: 0.0,
            probe_seconds: 0.0,
            entries: Vec::new(),
        }
    }

    /// Reads and checks a capacity file.
    ///
    /// # Errors
    /// A file that cannot be read, is not JSON, is not a capacity file, is of another version,
    /// or holds values out of range.
    pub fn load(path: &Path) -> Result<Self, CapacityError> {
        let text = std::fs::read_to_string(path).map_err(|source| CapacityError::Read {
            path: path.display().to_string(),
            source,
        })?;
        Self::parse(&text, &path.display().to_string())
    }

    /// Parses and checks a capacity file's text; `path` names it in errors.
    ///
    /// # Errors
    /// As [`CapacityFile::load`].
    pub fn parse(text: &str, path: &str) -> Result<Self, CapacityError> {
        let invalid = |reason: String| CapacityError::Invalid {
            path: path.to_owned(),
            reason,
        };
        // The format and version first, so that a file of another version is refused for that
        // and not for a field it renamed.
        let value: serde_json::Value =
            serde_json::from_str(text).map_err(|e| invalid(e.to_string()))?;
        if value.get("format").and_then(serde_json::Value::as_str) != Some(FORMAT) {
            return Err(invalid(format!("its \"format\" is not \"{FORMAT}\"")));
        }
        let Some(found) = value.get("version").and_then(serde_json::Value::as_u64) else {
            return Err(invalid("it has no \"version\"".into()));
        };
        if found != u64::from(VERSION) {
            return Err(CapacityError::Version {
                path: path.to_owned(),
                found,
            });
        }
        let file: Self = serde_json::from_value(value).map_err(|e| invalid(e.to_string()))?;
        file.check().map_err(invalid)?;
        Ok(file)
    }

    fn check(&self) -> Result<(), String> {
        let positive = |x: f64| x.is_finite() && x > 0.0;
        if !positive(self.fps) {
            return Err(format!("fps {} is not a positive number", self.fps));
        }
        if !(self.min_fps_fraction > 0.0 && self.min_fps_fraction <= 1.0) {
            return Err(format!(
                "min_fps_fraction {} is not in (0, 1]",
                self.min_fps_fraction
            ));
        }
        if self.entries.is_empty() {
            return Err("it has no entries".into());
        }
        for (i, e) in self.entries.iter().enumerate() {
            if e.scene.is_empty() || e.width == 0 || e.height == 0 {
                return Err(format!("entry {i} has no scene or an empty size"));
            }
            if self.entries[..i]
                .iter()
                .any(|o| o.scene == e.scene && (o.width, o.height) == (e.width, e.height))
            {
                return Err(format!(
                    "{} at {}x{} is listed twice",
                    e.scene, e.width, e.height
                ));
            }
        }
        Ok(())
    }

    /// The entry for `scene` at `size`; without a scene, the scene that holds the fewest users
    /// at that size (the most demanding one, so that a fleet sized by it serves any scene).
    ///
    /// # Errors
    /// No such entry: the error lists what the file has.
    pub fn entry(
        &self,
        scene: Option<&str>,
        size: (u32, u32),
    ) -> Result<&CapacityEntry, CapacityError> {
        let (width, height) = size;
        let at_size = self.entries.iter().filter(|e| (e.width, e.height) == size);
        let found = match scene {
            Some(scene) => at_size.clone().find(|e| e.scene == scene),
            None => at_size.clone().min_by_key(|e| e.users_per_device),
        };
        found.ok_or_else(|| {
            let available = self.listing();
            match scene {
                Some(scene) => CapacityError::Missing {
                    scene: scene.to_owned(),
                    width,
                    height,
                    available,
                },
                None => CapacityError::NoSize {
                    width,
                    height,
                    available,
                },
            }
        })
    }

    /// Every entry as `scene WxH`, for errors.
    fn listing(&self) -> String {
        self.entries
            .iter()
            .map(|e| format!("{} {}x{}", e.scene, e.width, e.height))
            .collect::<Vec<_>>()
            .join(", ")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn file() -> CapacityFile {
        let mut f = CapacityFile::new("test".into(), "Vulkan".into(), "Cpu".into());
        for (scene, users) in [("demo-dome", 12), ("fire", 8)] {
            f.entries.push(CapacityEntry {
                scene: scene.into(),
                width: 640,
                height: 480,
                users_per_device: users,
                fps_min: 14.5,
                fps_mean: 14.9,
                p99_ms: 90.0,
                probes: Vec::new(),
            });
        }
        f
    }

    #[test]
    fn a_file_round_trips_and_finds_its_entries() {
        let text = serde_json::to_string(&file()).expect("serialises");
        let f = CapacityFile::parse(&text, "t.json").expect("parses");
        assert_eq!(f, file());
        let demo = f.entry(Some("demo-dome"), (640, 480)).expect("demo");
        assert_eq!(demo.users_per_device, 12);
        // No scene named: the most demanding one at that size.
        assert_eq!(f.entry(None, (640, 480)).expect("any").scene, "fire");
    }

    #[test]
    fn a_missing_scene_or_size_is_refused_naming_what_there_is() {
        let f = file();
        let err = f.entry(Some("surround"), (640, 480)).expect_err("missing");
        let text = err.to_string();
        assert!(
            text.contains("surround") && text.contains("demo-dome 640x480"),
            "{text}"
        );
        let err = f.entry(None, (1280, 720)).expect_err("no size");
        assert!(err.to_string().contains("1280x720"), "{err}");
    }

    #[test]
    fn another_version_or_format_is_refused_with_a_clear_error() {
        let mut value = serde_json::to_value(file()).expect("value");
        value["version"] = 2.into();
        let err = CapacityFile::parse(&value.to_string(), "v2.json").expect_err("v2");
        assert!(
            matches!(err, CapacityError::Version { found: 2, .. }),
            "{err}"
        );
        assert!(err.to_string().contains("version 2"), "{err}");
        value["format"] = "something-else".into();
        let err = CapacityFile::parse(&value.to_string(), "x.json").expect_err("format");
        assert!(err.to_string().contains("format"), "{err}");
        let err = CapacityFile::parse("{", "broken.json").expect_err("json");
        assert!(err.to_string().contains("broken.json"), "{err}");
    }

    #[test]
    fn bad_values_and_unknown_fields_are_refused() {
        let mut f = file();
        f.entries.push(f.entries[0].clone());
        let text = serde_json::to_string(&f).expect("serialises");
        let err = CapacityFile::parse(&text, "twice.json").expect_err("twice");
        assert!(err.to_string().contains("listed twice"), "{err}");
        let mut value = serde_json::to_value(file()).expect("value");
        value["entries"][0]["users"] = 3.into();
        let err = CapacityFile::parse(&value.to_string(), "typo.json").expect_err("typo");
        assert!(err.to_string().contains("users"), "{err}");
        let mut f = file();
        f.fps = 0.0;
        let text = serde_json::to_string(&f).expect("serialises");
        assert!(CapacityFile::parse(&text, "fps.json").is_err());
        let mut f = file();
        f.entries.clear();
        let text = serde_json::to_string(&f).expect("serialises");
        assert!(CapacityFile::parse(&text, "empty.json").is_err());
    }
}
