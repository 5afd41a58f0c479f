//! The cluster files of `deploy/k8s/`, checked without a cluster: every YAML document of every
//! `deploy/k8s/*.yaml` against the JSON schema of its `apiVersion` and `kind`, vendored in
//! `deploy/k8s/schemas/` (a kind with no schema there fails), and refused when a field is
//! misnamed or of the wrong type, so the check can fail. Then what no schema knows: the
//! allocation's `mrdome.dev/sessions` annotation is sessions the server's configuration takes,
//! with scenes the image ships; the fleet publishes the capacities its ConfigMap serves and
//! runs what the ConfigMap configures; and the Containerfile builds the agones feature from
//! every workspace member and runs it as a user other than root.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use boon::{Compiler, SchemaIndex, Schemas, ValidationError};
use mrdome_server::config::{FileConfig, SessionConfig};
use mrdome_tests::repo_root;
use serde::Deserialize as _;
use serde_json::{Value, json};

/// (apiVersion, kind, schema file under `deploy/k8s/schemas/`) of every kind `deploy/k8s/` may
/// hold.
const SCHEMAS: &[(&str, &str, &str)] = &[
    ("v1", "ConfigMap", "kubernetes/configmap-v1.json"),
    ("v1", "Service", "kubernetes/service-v1.json"),
    ("batch/v1", "Job", "kubernetes/job-batch-v1.json"),
    ("agones.dev/v1", "Fleet", "agones/fleet-agones-v1.json"),
    (
        "autoscaling.agones.dev/v1",
        "FleetAutoscaler",
        "agones/fleetautoscaler-autoscaling-v1.json",
    ),
    (
        "allocation.agones.dev/v1",
        "GameServerAllocation",
        "agones/gameserverallocation-allocation-v1.json",
    ),
];

/// The annotation the server reads its allocated sessions from.
const SESSIONS_ANNOTATION: &str = "mrdome.dev/sessions";

fn k8s_dir() -> PathBuf {
    repo_root().join("deploy/k8s")
}

/// One YAML document of a manifest file.
#[derive(Debug, Clone)]
struct Document {
    /// `file.yaml#N`, N counting from 0.
    place: String,
    value: Value,
}

/// Every document of every `deploy/k8s/*.yaml`, files in name order.
fn documents() -> &'static [Document] {
    static DOCUMENTS: OnceLock<Vec<Document>> = OnceLock::new();
    DOCUMENTS.get_or_init(|| {
        let mut files: Vec<PathBuf> = std::fs::read_dir(k8s_dir())
            .expect("reads deploy/k8s")
            .map(|entry| entry.expect("an entry").path())
            .filter(|path| path.extension().is_some_and(|e| e == "yaml"))
            .collect();
        files.sort();
        let mut out = Vec::new();
        for path in files {
            let name = path
                .file_name()
                .expect("a file name")
                .to_string_lossy()
                .into_owned();
            let text = std::fs::read_to_string(&path).expect("reads a manifest");
            for (index, yaml) in serde_yaml_ng::Deserializer::from_str(&text).enumerate() {
                let value = Value::deserialize(yaml)
                    .unwrap_or_else(|err| panic!("{name}#{index} is not YAML: {err}"));
                if !value.is_null() {
                    out.push(Document {
                        place: format!("{name}#{index}"),
                        value,
                    });
                }
            }
        }
        out
    })
}

/// The one document of `kind`.
fn the(kind: &str) -> &'static Value {
    let mut found = documents().iter().filter(|doc| doc.value["kind"] == kind);
    let doc = found
        .next()
        .unwrap_or_else(|| panic!("no {kind} in deploy/k8s"));
    assert!(found.next().is_none(), "more than one {kind} in deploy/k8s");
    &doc.value
}

/// Every schema, compiled once, and the index of each kind's.
struct Validators {
    schemas: Schemas,
    by_kind: BTreeMap<(&'static str, &'static str), SchemaIndex>,
}

fn validators() -> &'static Validators {
    static VALIDATORS: OnceLock<Validators> = OnceLock::new();
    VALIDATORS.get_or_init(|| {
        let mut schemas = Schemas::new();
        let mut compiler = Compiler::new();
        let by_kind = SCHEMAS
            .iter()
            .map(|&(api_version, kind, file)| {
                let path = k8s_dir().join("schemas").join(file);
                let text = std::fs::read_to_string(&path)
                    .unwrap_or_else(|err| panic!("{}: {err}", path.display()));
                let schema: Value = serde_json::from_str(&text).expect("a schema is JSON");
                let place = format!("file://{}", path.display());
                let compiled = match compiler.add_resource(&place, schema) {
                    Ok(()) => compiler.compile(&place, &mut schemas),
                    Err(err) => Err(err),
                };
                let index = compiled.unwrap_or_else(|err| panic!("{file} does not compile: {err}"));
                ((api_version, kind), index)
            })
            .collect();
        Validators { schemas, by_kind }
    })
}

/// The innermost errors of a validation, where the problems are, one line each.
fn leaves(err: &ValidationError<'_, '_>, lines: &mut Vec<String>) {
    if err.causes.is_empty() {
        lines.push(format!("{}: {}", err.instance_location, err.kind));
    }
    for cause in &err.causes {
        leaves(cause, lines);
    }
}

/// What the schema of `doc`'s kind finds wrong with it, one line a problem; `Err` for a kind
/// with no schema.
fn problems(doc: &Value) -> Result<Vec<String>, String> {
    let api_version = doc["apiVersion"].as_str().unwrap_or("(none)");
    let kind = doc["kind"].as_str().unwrap_or("(none)");
    let validators = validators();
    let index = validators
        .by_kind
        .get(&(api_version, kind))
        .ok_or_else(|| format!("no schema for apiVersion {api_version} kind {kind}"))?;
    let mut lines = Vec::new();
    if let Err(err) = validators.schemas.validate(doc, *index) {
        leaves(&err, &mut lines);
    }
    Ok(lines)
}

#[test]
fn every_manifest_validates_against_the_schema_of_its_kind() {
    let mut kinds_seen = Vec::new();
    for doc in documents() {
        let found = problems(&doc.value).unwrap_or_else(|why| panic!("{}: {why}", doc.place));
        assert!(
            found.is_empty(),
            "{} breaks its schema:\n{}",
            doc.place,
            found.join("\n")
        );
        kinds_seen.push(doc.value["kind"].as_str().unwrap_or_default().to_owned());
    }
    for (_, kind, file) in SCHEMAS {
        assert!(
            kinds_seen.iter().any(|k| k == kind),
            "no document is a {kind}: {file} checks nothing"
        );
    }
}

#[test]
fn a_kind_without_a_schema_is_refused() {
    for doc in [
        json!({"apiVersion": "apps/v1", "kind": "Deployment"}),
        json!({"apiVersion": "agones.dev/v2", "kind": "Fleet"}),
        json!({"kind": "ConfigMap"}),
    ] {
        assert!(problems(&doc).is_err(), "{doc} was taken");
    }
}

/// `doc` with the value at JSON pointer `at` set to `to` (added where missing), or removed.
fn changed(doc: &Value, at: &str, to: Option<Value>) -> Value {
    let mut doc = doc.clone();
    let (parent, last) = at.rsplit_once('/').expect("a pointer with a parent");
    let parent = doc
        .pointer_mut(parent)
        .unwrap_or_else(|| panic!("{parent} is not in the document"));
    match (parent, to) {
        (Value::Object(map), Some(to)) => {
            map.insert(last.to_owned(), to);
        }
        (Value::Object(map), None) => {
            assert!(map.remove(last).is_some(), "{at} is not in the document");
        }
        (Value::Array(items), Some(to)) => {
            items[last.parse::<usize>().expect("an index")] = to;
        }
        (_, _) => panic!("{at} is not a field or an item"),
    }
    doc
}

/// Manifests gone wrong, each refused by its kind's schema: (kind, JSON pointer, the value put
/// there as JSON text, or `None` to remove it), each changing the first document of the kind.
#[rustfmt::skip]
const WRONG: &[(&str, &str, Option<&str>)] = &[
    // Agones' own fields: a name it does not know, a minimum, an enumeration, a type.
    ("Fleet", "/spec/replica", Some("2")),
    ("Fleet", "/spec/replicas", Some("-1")),
    ("Fleet", "/spec/template/spec/ports/0/portPolicy", Some(r#""dynamic""#)),
    ("Fleet", "/spec/template/spec/counters/users/capacity", Some(r#""16""#)),
    ("Fleet", "/spec/template/spec/health/periodSecond", Some("5")),
    // The pod template inside the Fleet is Kubernetes' own.
    ("Fleet", "/spec/template/spec/template/spec/restartPolice", Some(r#""Never""#)),
    ("Fleet", "/spec/template/spec/template/spec/containers/0/args", Some(r#""serve""#)),
    ("FleetAutoscaler", "/spec/policy/buffer/maxReplicas", None),
    ("FleetAutoscaler", "/spec/policy/type", Some(r#""Buffered""#)),
    ("GameServerAllocation", "/spec/selectors/0/gameServerState", Some(r#""Shutdown""#)),
    ("GameServerAllocation", "/spec/selector", Some("[]")),
    ("GameServerAllocation", "/spec/counters", Some(r#"{"users": {"amount": 1}}"#)),
    ("ConfigMap", "/data/mrdome.toml", Some("16")),
    ("ConfigMap", "/metadata/label", Some("{}")),
    ("Service", "/spec/clusterIP", Some("false")),
];

#[test]
fn a_misnamed_field_or_a_wrong_type_is_refused() {
    for &(kind, at, to) in WRONG {
        let to = to.map(|text| serde_json::from_str(text).expect("a value is JSON"));
        let wrong = changed(the_first(kind), at, to.clone());
        let found = problems(&wrong).expect("a known kind");
        // Refused for what changed: at the field, its parent, or below it.
        let parent = at.rsplit_once('/').map_or("", |(parent, _)| parent);
        assert!(
            found.iter().any(|problem| {
                let place = problem.split_once(": ").map_or("", |(place, _)| place);
                (at.starts_with(place) && place.len() >= parent.len()) || place.starts_with(at)
            }),
            "a {kind} with {at} = {to:?} was taken by its schema ({found:?})"
        );
    }
}

/// The first document of `kind` (the load Job's file holds two Jobs).
fn the_first(kind: &str) -> &'static Value {
    &documents()
        .iter()
        .find(|doc| doc.value["kind"] == kind)
        .unwrap_or_else(|| panic!("no {kind} in deploy/k8s"))
        .value
}

#[test]
fn the_allocation_hands_over_sessions_the_server_hosts() {
    let allocation = the("GameServerAllocation");
    let text = allocation["spec"]["metadata"]["annotations"][SESSIONS_ANNOTATION]
        .as_str()
        .expect("the allocation's annotation mrdome.dev/sessions");
    let value: Value = serde_json::from_str(text).expect("the annotation is JSON");
    let items = value.as_array().expect("the annotation is a JSON array");
    assert!(!items.is_empty(), "the annotation names no session");
    let sessions: Vec<SessionConfig> = items
        .iter()
        .map(|item| {
            assert!(item.is_object(), "{item} is not a JSON object");
            serde_json::from_value(item.clone())
                .unwrap_or_else(|err| panic!("{item} is not a session: {err}"))
        })
        .collect();
    // The checks a configuration's sessions pass: names, tokens, scenes' names, domes.
    FileConfig {
        sessions: sessions.clone(),
        ..FileConfig::default()
    }
    .validate()
    .expect("the configuration takes the annotation's sessions");
    for session in &sessions {
        for scene in session.scene.iter().chain(&session.scenes) {
            assert!(
                scene.starts_with("scenes") && repo_root().join(scene).is_file(),
                "session {}: scene {} is not a file of scenes/, which the image ships",
                session.name,
                scene.display()
            );
        }
    }
    // It asks for room for as many sessions as it hands over, and takes their places.
    let names: Vec<&str> = sessions.iter().map(|s| s.name.as_str()).collect();
    for selector in allocation["spec"]["selectors"]
        .as_array()
        .expect("selectors")
    {
        if let Some(room) = selector["lists"]["sessions"]["minAvailable"].as_u64() {
            assert!(
                room >= names.len() as u64,
                "a selector asks for {room} free sessions for {}",
                names.len()
            );
        }
    }
    if let Some(added) = allocation["spec"]["lists"]["sessions"]["addValues"].as_array() {
        let added: Vec<&str> = added.iter().filter_map(Value::as_str).collect();
        assert_eq!(added, names, "the list action takes the sessions' places");
    }
}

/// The ConfigMap's mrdome.toml, as TOML values (its `[agones]` table is not the server's
/// configuration type's business here).
fn pod_config() -> toml::Table {
    the("ConfigMap")["data"]["mrdome.toml"]
        .as_str()
        .expect("the ConfigMap holds mrdome.toml")
        .parse()
        .expect("mrdome.toml is TOML")
}

fn integer(table: &toml::Table, key: &str) -> i64 {
    table
        .get(key)
        .and_then(toml::Value::as_integer)
        .unwrap_or_else(|| panic!("mrdome.toml states {key}"))
}

#[test]
fn the_fleet_publishes_and_runs_what_its_config_map_configures() {
    let config = pod_config();
    // Every other key is one the server's configuration has; `[agones]` is held to the fleet
    // below, value by value.
    let mut rest = config.clone();
    rest.remove("agones");
    toml::Value::Table(rest)
        .try_into::<FileConfig>()
        .expect("the ConfigMap's mrdome.toml is a configuration of the server");
    let agones = config
        .get("agones")
        .and_then(toml::Value::as_table)
        .expect("mrdome.toml has an [agones] table");
    let fleet = the("Fleet");
    let server = &fleet["spec"]["template"]["spec"];
    assert_eq!(
        server["counters"]["users"]["capacity"].as_i64(),
        Some(integer(&config, "max_users")),
        "the users counter's capacity is max_users"
    );
    assert_eq!(
        server["lists"]["sessions"]["capacity"].as_i64(),
        Some(integer(agones, "max_sessions")),
        "the sessions list's capacity is [agones] max_sessions"
    );
    // Agones hears a ping every health_every_s; a period shorter than that is a false alarm.
    let period = server["health"]["periodSeconds"]
        .as_f64()
        .expect("health.periodSeconds");
    let every = agones
        .get("health_every_s")
        .and_then(|v| v.as_float().or_else(|| v.as_integer().map(|i| i as f64)))
        .expect("[agones] health_every_s");
    assert!(
        every * 2.0 <= period,
        "pings every {every} s, period {period} s"
    );

    // The port the config listens on is the one Agones maps.
    assert_eq!(
        config.get("listen").and_then(toml::Value::as_str),
        Some("0.0.0.0:8080")
    );
    assert!(
        server["ports"]
            .as_array()
            .expect("ports")
            .iter()
            .any(|p| p["containerPort"] == 8080 && p["protocol"] == "TCP"),
        "the fleet maps TCP port 8080"
    );

    // The container reads the ConfigMap where its --config says, under the Agones supervisor.
    let pod = &server["template"]["spec"];
    let container = &pod["containers"][0];
    let args: Vec<&str> = container["args"]
        .as_array()
        .expect("args")
        .iter()
        .map(|a| a.as_str().expect("an argument"))
        .collect();
    let after = |flag: &str| {
        args.iter()
            .position(|a| *a == flag)
            .and_then(|at| args.get(at + 1))
            .copied()
            .unwrap_or_else(|| panic!("the container's args give {flag}"))
    };
    assert_eq!(args.first(), Some(&"serve"));
    assert_eq!(after("--supervisor"), "agones");
    assert_eq!(after("--gpus"), "all");
    let config_file = Path::new(after("--config"));
    let config_map = the("ConfigMap")["metadata"]["name"].clone();
    let volume = pod["volumes"]
        .as_array()
        .expect("volumes")
        .iter()
        .find(|v| v["configMap"]["name"] == config_map)
        .expect("a volume of the ConfigMap");
    assert!(
        container["volumeMounts"]
            .as_array()
            .expect("volume mounts")
            .iter()
            .any(|m| m["name"] == volume["name"]
                && Path::new(m["mountPath"].as_str().expect("a path")).join("mrdome.toml")
                    == config_file),
        "the ConfigMap is mounted where --config {} reads it",
        config_file.display()
    );
    assert!(
        container["resources"]["limits"]["nvidia.com/gpu"] == "1",
        "one GPU per game server"
    );

    // The autoscaler and the allocation are about this fleet.
    let name = &fleet["metadata"]["name"];
    assert_eq!(&the("FleetAutoscaler")["spec"]["fleetName"], name);
    for selector in the("GameServerAllocation")["spec"]["selectors"]
        .as_array()
        .expect("selectors")
    {
        assert_eq!(&selector["matchLabels"]["agones.dev/fleet"], name);
    }
}

/// One stage of a Containerfile: its name, what it is built `FROM`, and its instructions
/// (keyword in upper case, the rest), continuation lines joined and comments dropped.
#[derive(Debug)]
struct Stage {
    name: String,
    from: String,
    instructions: Vec<(String, String)>,
}

fn stages(text: &str) -> Vec<Stage> {
    let mut logical = Vec::new();
    let mut line = String::new();
    for raw in text.lines() {
        let trimmed = raw.trim();
        if trimmed.starts_with('#') || (trimmed.is_empty() && line.is_empty()) {
            continue;
        }
        match trimmed.strip_suffix('\\') {
            Some(part) => {
                line.push_str(part);
                line.push(' ');
            }
            None => {
                line.push_str(trimmed);
                logical.push(std::mem::take(&mut line));
            }
        }
    }
    let mut out: Vec<Stage> = Vec::new();
    for instruction in logical.iter().filter(|l| !l.is_empty()) {
        let (keyword, rest) = instruction
            .split_once(char::is_whitespace)
            .unwrap_or((instruction, ""));
        let keyword = keyword.to_uppercase();
        let rest = rest.trim().to_owned();
        if keyword == "FROM" {
            let words: Vec<&str> = rest.split_whitespace().collect();
            let name = match words.as_slice() {
                [_, as_, name] if as_.eq_ignore_ascii_case("as") => (*name).to_owned(),
                _ => format!("stage {}", out.len()),
            };
            out.push(Stage {
                name,
                from: words.first().copied().unwrap_or_default().to_owned(),
                instructions: Vec::new(),
            });
        } else {
            out.last_mut()
                .expect("an instruction after a FROM")
                .instructions
                .push((keyword, rest));
        }
    }
    out
}

/// The user a stage runs as: its last `USER`, else its base stage's.
fn user_of<'a>(stage: &'a Stage, all: &'a [Stage]) -> Option<&'a str> {
    stage
        .instructions
        .iter()
        .rev()
        .find(|(keyword, _)| keyword == "USER")
        .map(|(_, user)| user.as_str())
        .or_else(|| {
            let base = all.iter().find(|s| s.name == stage.from)?;
            user_of(base, all)
        })
}

#[test]
fn the_containerfile_builds_the_agones_feature_and_runs_unprivileged() {
    let text =
        std::fs::read_to_string(k8s_dir().join("Containerfile")).expect("reads the Containerfile");
    let all = stages(&text);
    let stage = |name: &str| {
        all.iter()
            .find(|s| s.name == name)
            .unwrap_or_else(|| panic!("no stage {name}"))
    };
    let build = stage("build");
    let cargo = build
        .instructions
        .iter()
        .find(|(keyword, rest)| keyword == "RUN" && rest.contains("cargo build"))
        .map(|(_, rest)| rest.split_whitespace().collect::<Vec<_>>())
        .expect("the build stage runs cargo build");
    for (flag, value) in [
        ("--features", Some("agones")),
        ("-p", Some("mrdome")),
        ("--release", None),
        ("--locked", None),
    ] {
        let at = cargo
            .iter()
            .position(|w| *w == flag)
            .unwrap_or_else(|| panic!("cargo build without {flag}"));
        if let Some(value) = value {
            assert_eq!(cargo.get(at + 1), Some(&value), "cargo build {flag}");
        }
    }

    // Every workspace member's directory is copied in, or cargo cannot read the workspace.
    let copied: Vec<&str> = build
        .instructions
        .iter()
        .filter(|(keyword, _)| keyword == "COPY")
        .flat_map(|(_, rest)| rest.split_whitespace())
        .map(|path| path.trim_end_matches('/'))
        .collect();
    let manifest: toml::Table = std::fs::read_to_string(repo_root().join("Cargo.toml"))
        .expect("reads Cargo.toml")
        .parse()
        .expect("Cargo.toml is TOML");
    let members = manifest["workspace"]["members"]
        .as_array()
        .expect("workspace members");
    for member in members.iter().map(|m| m.as_str().expect("a member path")) {
        let within = |dir: &&str| {
            member == *dir
                || member
                    .strip_prefix(*dir)
                    .is_some_and(|rest| rest.starts_with('/'))
        };
        assert!(
            copied.iter().any(within),
            "the build stage does not copy {member}/"
        );
    }
    for file in ["Cargo.toml", "Cargo.lock", "web"] {
        assert!(
            copied.contains(&file),
            "the build stage does not copy {file}"
        );
    }

    for target in ["cpu", "gpu"] {
        let runtime = stage(target);
        let user = user_of(runtime, &all).unwrap_or_else(|| panic!("{target} sets no USER"));
        let name = user.split(':').next().unwrap_or(user);
        assert!(
            !matches!(name, "root" | "0" | ""),
            "{target} runs as {user}"
        );
        let chain: Vec<&Stage> = std::iter::successors(Some(runtime), |s| {
            all.iter().find(|base| base.name == s.from)
        })
        .collect();
        let has = |keyword: &str, part: &str| {
            chain.iter().any(|s| {
                s.instructions
                    .iter()
                    .any(|(k, rest)| k == keyword && rest.contains(part))
            })
        };
        assert!(has("COPY", "scenes/"), "{target} ships no scenes");
        assert!(has("EXPOSE", "8080"), "{target} exposes no port 8080");
        assert!(has("ENTRYPOINT", "mrdome"), "{target} does not run mrdome");
        assert!(
            has("ENV", "WGPU_BACKEND=vulkan"),
            "{target} leaves the backend to chance"
        );
    }
    assert!(
        stage("gpu").instructions.iter().any(|(k, rest)| k == "ENV"
            && rest.contains("NVIDIA_DRIVER_CAPABILITIES")
            && rest.contains("graphics")),
        "the gpu target asks the NVIDIA runtime for no Vulkan driver (capability graphics)"
    );
}
