//! The `gpus` setting (`gpus` in the configuration file, `mrdome serve --gpus`): which adapters
//! the server opens a render device on, one render thread each.
//!
//! Unset, the server opens one device on the default adapter, as wgpu chooses it
//! (`WGPU_ADAPTER_NAME` where set). `"all"` is every adapter the backend enumerates, CPU adapters
//! (lavapipe) only where there is no other; `N` is the first N of those; a list names adapters
//! by their index in wgpu's order (what the server logs at start-up), repeats allowed: `[0, 0]`
//! opens two devices on adapter 0. [`resolve`] turns the setting into one [`AdapterChoice`] per
//! device against the adapters found, without opening anything.

use std::fmt;
use std::str::FromStr;

use mrdome_render::AdapterSummary;
use serde::{Deserialize, Serialize};

/// The most devices a server opens.
pub const MAX_DEVICES: usize = 64;

/// Which adapters get a render device, as the operator wrote it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Gpus {
    /// Every adapter; CPU adapters only where there is no other.
    All,
    /// The first N of [`Gpus::All`]'s adapters.
    First(usize),
    /// These adapters, by index, a device for each entry.
    List(Vec<usize>),
}

/// What one render device is opened on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AdapterChoice {
    /// The adapter wgpu chooses (`WGPU_ADAPTER_NAME` where set): the server without `gpus`.
    Default,
    /// Adapter `i` of [`mrdome_render::adapters`].
    Index(usize),
}

impl Gpus {
    /// Checks what can be checked without the adapters.
    ///
    /// # Errors
    /// Why the setting can never be met, for the operator.
    pub fn validate(&self) -> Result<(), String> {
        match self {
            Self::All => Ok(()),
            Self::First(0) => Err("gpus must be at least 1".into()),
            Self::First(n) if *n > MAX_DEVICES => Err(format!(
                "gpus = {n}: a server opens at most {MAX_DEVICES} devices"
            )),
            Self::List(list) if list.is_empty() => {
                Err("gpus must list at least one adapter index".into())
            }
            Self::List(list) if list.len() > MAX_DEVICES => Err(format!(
                "gpus lists {} devices: a server opens at most {MAX_DEVICES}",
                list.len()
            )),
            Self::First(_) | Self::List(_) => Ok(()),
        }
    }
}

/// The adapters `"all"` means: every one but the CPU adapters, or those where there is no
/// other.
fn every(adapters: &[AdapterSummary]) -> Vec<usize> {
    let gpus: Vec<usize> = adapters
        .iter()
        .filter(|a| !a.on_cpu)
        .map(|a| a.index)
        .collect();
    if gpus.is_empty() {
        adapters.iter().map(|a| a.index).collect()
    } else {
        gpus
    }
}

/// The adapters found, for an error message: `2 adapters (0: NAME (TYPE), 1: ...)`.
fn listed(count: usize, adapters: &[AdapterSummary]) -> String {
    let each: Vec<String> = adapters
        .iter()
        .map(|a| format!("{}: {} ({})", a.index, a.name, a.device_type))
        .collect();
    let noun = if count == 1 { "adapter" } else { "adapters" };
    format!("{count} {noun} ({})", each.join(", "))
}

/// One adapter per render device, as `gpus` asks of the `adapters` found (unset: one device
/// on the default adapter).
///
/// # Errors
/// No adapter was found, fewer than `N`, or a listed index is not one of them; the message
/// says how many there are.
pub fn resolve(
    gpus: Option<&Gpus>,
    adapters: &[AdapterSummary],
) -> Result<Vec<AdapterChoice>, String> {
    let Some(gpus) = gpus else {
        return Ok(vec![AdapterChoice::Default]);
    };
    gpus.validate()?;
    if adapters.is_empty() {
        return Err(format!("gpus = {gpus}, but the backend has no adapter"));
    }
    let indices = match gpus {
        Gpus::All => every(adapters),
        Gpus::First(n) => {
            let every = every(adapters);
            if every.len() < *n {
                return Err(format!(
                    "gpus = {n}, but \"all\" is only {} of the backend's {}",
                    every.len(),
                    listed(adapters.len(), adapters)
                ));
            }
            every[..*n].to_vec()
        }
        Gpus::List(list) => {
            if let Some(missing) = list.iter().find(|i| **i >= adapters.len()) {
                return Err(format!(
                    "gpus lists adapter {missing}, but the backend has {}",
                    listed(adapters.len(), adapters)
                ));
            }
            list.clone()
        }
    };
    Ok(indices.into_iter().map(AdapterChoice::Index).collect())
}

impl fmt::Display for Gpus {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::All => f.write_str("all"),
            Self::First(n) => write!(f, "{n}"),
            Self::List(list) => {
                let list: Vec<String> = list.iter().map(usize::to_string).collect();
                write!(f, "[{}]", list.join(", "))
            }
        }
    }
}

/// `--gpus`: `all`, `N`, or a comma-separated list of adapter indices (`0,0`; `0,` is a
/// list of one).
impl FromStr for Gpus {
    type Err = String;

    fn from_str(text: &str) -> Result<Self, Self::Err> {
        let text = text.trim();
        let bad = || {
            format!(
                "gpus must be \"all\", a number of adapters, or a list of adapter indices such \
                 as 0,1; got {text:?}"
            )
        };
        let gpus = if text.eq_ignore_ascii_case("all") {
            Self::All
        } else if text.contains(',') {
            let list = text
                .split(',')
                .map(str::trim)
                .filter(|i| !i.is_empty())
                .map(|i| i.parse::<usize>().map_err(|_| bad()))
                .collect::<Result<Vec<_>, _>>()?;
            Self::List(list)
        } else {
            Self::First(text.parse().map_err(|_| bad())?)
        };
        gpus.validate()?;
        Ok(gpus)
    }
}

/// The TOML forms: `"all"`, a number, or an array of indices.
#[derive(Deserialize, Serialize)]
#[serde(untagged)]
enum Written {
    Word(String),
    Count(i64),
    List(Vec<i64>),
}

impl Serialize for Gpus {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        let wide = |n: usize| i64::try_from(n).unwrap_or(i64::MAX);
        match self {
            Self::All => Written::Word("all".into()),
            Self::First(n) => Written::Count(wide(*n)),
            Self::List(list) => Written::List(list.iter().copied().map(wide).collect()),
        }
        .serialize(serializer)
    }
}

impl<'de> Deserialize<'de> for Gpus {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        use serde::de::Error;
        let index = |n: i64| {
            usize::try_from(n)
                .map_err(|_| D::Error::custom(format!("gpus: {n} is not an adapter index")))
        };
        let gpus = match Written::deserialize(deserializer).map_err(|_| {
            D::Error::custom("gpus must be \"all\", a number of adapters, or a list of indices")
        })? {
            Written::Word(word) if word.eq_ignore_ascii_case("all") => Self::All,
            Written::Word(word) => {
                return Err(D::Error::custom(format!(
                    "gpus must be \"all\", a number of adapters, or a list of indices; got \
                     {word:?}"
                )));
            }
            Written::Count(n) => Self::First(index(n)?),
            Written::List(list) => {
                Self::List(list.into_iter().map(index).collect::<Result<_, _>>()?)
            }
        };
        gpus.validate().map_err(D::Error::custom)?;
        Ok(gpus)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn adapter(index: usize, name: &str, on_cpu: bool) -> AdapterSummary {
        AdapterSummary {
            index,
            name: name.into(),
            backend: "Vulkan".into(),
            device_type: if on_cpu { "Cpu" } else { "DiscreteGpu" }.into(),
            on_cpu,
        }
    }

    /// Two GPUs with lavapipe between them, as wgpu may list them.
    fn host() -> Vec<AdapterSummary> {
        vec![
            adapter(0, "NVIDIA H100", false),
            adapter(1, "llvmpipe", true),
            adapter(2, "NVIDIA H100", false),
        ]
    }

    fn indices(list: &[usize]) -> Vec<AdapterChoice> {
        list.iter().copied().map(AdapterChoice::Index).collect()
    }

    #[derive(Debug, Deserialize)]
    struct File {
        gpus: Option<Gpus>,
    }

    fn toml(text: &str) -> Result<Option<Gpus>, String> {
        toml::from_str::<File>(text)
            .map(|f| f.gpus)
            .map_err(|e| e.to_string())
    }

    #[test]
    fn unset_is_one_device_on_the_default_adapter_without_looking() {
        assert_eq!(resolve(None, &[]), Ok(vec![AdapterChoice::Default]));
        assert_eq!(toml(""), Ok(None));
    }

    #[test]
    fn all_is_every_gpu_and_the_cpu_adapter_only_alone() {
        assert_eq!(resolve(Some(&Gpus::All), &host()), Ok(indices(&[0, 2])));
        let lavapipe = [adapter(0, "llvmpipe", true)];
        assert_eq!(resolve(Some(&Gpus::All), &lavapipe), Ok(indices(&[0])));
        let err = resolve(Some(&Gpus::All), &[]).expect_err("nothing to open");
        assert!(err.contains("no adapter"), "{err}");
    }

    #[test]
    fn n_is_the_first_n_of_all_and_names_how_many_there_are() {
        assert_eq!(resolve(Some(&Gpus::First(1)), &host()), Ok(indices(&[0])));
        assert_eq!(
            resolve(Some(&Gpus::First(2)), &host()),
            Ok(indices(&[0, 2]))
        );
        let err = resolve(Some(&Gpus::First(3)), &host()).expect_err("only two GPUs");
        assert!(
            err.starts_with(
                "gpus = 3, but \"all\" is only 2 of the backend's 3 adapters (0: NVIDIA"
            ),
            "{err}"
        );
        assert!(err.contains("1: llvmpipe (Cpu)"), "{err}");
    }

    #[test]
    fn a_list_opens_each_entry_repeats_too_and_refuses_a_missing_index() {
        let lavapipe = [adapter(0, "llvmpipe", true)];
        assert_eq!(
            resolve(Some(&Gpus::List(vec![0, 0])), &lavapipe),
            Ok(indices(&[0, 0]))
        );
        // A list may name the CPU adapter that "all" passes over.
        assert_eq!(
            resolve(Some(&Gpus::List(vec![1, 2])), &host()),
            Ok(indices(&[1, 2]))
        );
        let err = resolve(Some(&Gpus::List(vec![0, 1])), &lavapipe).expect_err("no adapter 1");
        assert!(
            err.ends_with("adapter 1, but the backend has 1 adapter (0: llvmpipe (Cpu))"),
            "{err}"
        );
    }

    #[test]
    fn the_command_line_forms_parse() {
        assert_eq!("all".parse(), Ok(Gpus::All));
        assert_eq!(" ALL ".parse(), Ok(Gpus::All));
        assert_eq!("2".parse(), Ok(Gpus::First(2)));
        assert_eq!("0,0".parse(), Ok(Gpus::List(vec![0, 0])));
        assert_eq!("1, 3".parse(), Ok(Gpus::List(vec![1, 3])));
        assert_eq!("0,".parse(), Ok(Gpus::List(vec![0])));
        for bad in ["", "some", "-1", "1.5", "0,x", ",", "0"] {
            let err = bad.parse::<Gpus>().expect_err(bad);
            assert!(err.contains("gpus"), "{bad}: {err}");
        }
        assert!(
            "65".parse::<Gpus>()
                .is_err_and(|e| e.contains("at most 64"))
        );
    }

    #[test]
    fn the_file_forms_parse_and_bad_values_say_what_is_wanted() {
        assert_eq!(toml("gpus = \"all\""), Ok(Some(Gpus::All)));
        assert_eq!(toml("gpus = 2"), Ok(Some(Gpus::First(2))));
        assert_eq!(toml("gpus = [0, 0]"), Ok(Some(Gpus::List(vec![0, 0]))));
        for (bad, says) in [
            ("gpus = \"some\"", "got \"some\""),
            ("gpus = 0", "at least 1"),
            ("gpus = -1", "not an adapter index"),
            ("gpus = []", "at least one adapter"),
            ("gpus = [0, -2]", "not an adapter index"),
            ("gpus = 1.5", "a list of indices"),
            ("gpus = true", "a list of indices"),
        ] {
            let err = toml(bad).expect_err(bad);
            assert!(err.contains(says), "{bad}: {err}");
        }
    }

    #[test]
    fn a_setting_is_written_back_as_it_is_read() {
        #[derive(Serialize)]
        struct Out<'a> {
            gpus: &'a Gpus,
        }
        for gpus in [Gpus::All, Gpus::First(3), Gpus::List(vec![1, 1, 0])] {
            let text = toml::to_string(&Out { gpus: &gpus }).expect("writes");
            assert_eq!(toml(&text), Ok(Some(gpus.clone())), "{text}");
        }
    }
}
