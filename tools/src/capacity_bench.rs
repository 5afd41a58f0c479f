//! `mrdome bench capacity`: how many users one render device sustains, per shipped scene and
//! camera frame size. For each scene the bench serves it in process (port 0 of 127.0.0.1, one
//! device, as `serve` does) and finds the most users it holds: users streaming keyed camera
//! frames at `--fps` as `mrdome load` sends them (`load::prepare` and `load::execute`, fixed
//! rate), a count sustained when every user gets at least 95 % of `--fps`, counted after a
//! warm-up, and no user has an error. The count grows by doubling from one user until one
//! fails, then the gap is bisected, so a capacity of `n` costs about `2 log2 n` probes.
//!
//! Users are spread over sessions of at most six (the default palette's key colours: one
//! session holds only users whose keys stay out of each other's reach), all on the one device,
//! each drawing the others as imposters. The server runs as it is configured by default,
//! `under_load` included: where the render thread falls behind it samples colour statistics
//! more coarsely before it drops frames, as it would for real users.
//!
//! It prints each probe on stderr as it goes, then a table (or `--json`), and `--out` writes
//! the capacity file that `mrdome fleet` reads (`fleet::capacity`).

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context;
use mrdome_model::chroma_key::palette::DEFAULT_PALETTE;
use mrdome_server::config::{FileConfig, SessionConfig};
use mrdome_server::metrics::Metrics;
use mrdome_server::state::ServerState;
use mrdome_server::world::Scenes;

use crate::bench::print_report;
use crate::fleet::capacity::{CapacityEntry, CapacityFile, Probe};
use crate::load::{ClientRecord, ClientSpec, Job, Latency, Script};

/// JPEG quality of the users' camera frames (`mrdome load`'s default).
const QUALITY: u8 = 80;
/// Frames prepared per camera, sent in turn: one second at 15 fps is enough for a server
/// whose cost does not depend on what the frame shows.
const CYCLE: u32 = 15;
/// How long the users of one probe may take to be gone before the next joins.
const IDLE_WITHIN: Duration = Duration::from_secs(15);

#[derive(Debug, Clone, clap::Args)]
pub struct CapacityBenchArgs {
    /// Camera frame sizes, WIDTHxHEIGHT, comma-separated.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "640x480,1280x720",
        value_parser = mrdome_model::scene::parse_frame_size
    )]
    pub sizes: Vec<(u32, u32)>,
    /// `all` (every scenes/*.json), or scenes by name or file, comma-separated.
    #[arg(long, default_value = "all")]
    pub scenes: String,
    /// Where the shipped scenes are.
    #[arg(long, default_value = "scenes")]
    pub scene_dir: PathBuf,
    /// Frames a second each user streams.
    #[arg(long, default_value_t = 15.0)]
    pub fps: f64,
    /// Seconds of each probe whose frame rates count.
    #[arg(long, default_value_t = 5, value_parser = clap::value_parser!(u32).range(1..=600))]
    pub seconds: u32,
    /// Seconds of each probe before its frame rates count (new users' targets, the render
    /// thread settling).
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u32).range(0..=60))]
    pub warm_up: u32,
    /// The most users tried.
    #[arg(long, default_value_t = 64, value_parser = clap::value_parser!(u32).range(1..=1000))]
    pub max_users: u32,
    /// Print the capacity file as JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Write the capacity file here.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// `mrdome bench capacity`.
///
/// # Errors
/// No scene to measure, a scene that does not load, a server that does not start, or a file
/// that cannot be written.
pub fn main(args: &CapacityBenchArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        args.fps.is_finite() && args.fps > 0.0 && args.fps <= 240.0,
        "--fps must be in (0, 240]"
    );
    anyhow::ensure!(!args.sizes.is_empty(), "--sizes names no size");
    let scenes = scene_files(&args.scenes, &args.scene_dir)?;
    let runtime = tokio::runtime::Runtime::new()?;
    let started = Instant::now();
    let mut file: Option<CapacityFile> = None;
    for path in &scenes {
        let (device, entries) = runtime.block_on(measure_scene(args, path))?;
        let file = file.get_or_insert_with(|| {
            let mut f = CapacityFile::new(device.0.clone(), device.1.clone(), device.2.clone());
            f.fps = args.fps;
            f.warm_up_seconds = f64::from(args.warm_up);
            f.probe_seconds = f64::from(args.seconds);
            f
        });
        anyhow::ensure!(
            file.adapter == device.0,
            "the render adapter changed from {} to {} between scenes",
            file.adapter,
            device.0
        );
        file.entries.extend(entries);
    }
    let file = file.context("no scene measured")?;
    eprintln!(
        "capacity measured in {:.0} s",
        started.elapsed().as_secs_f64()
    );
    if let Some(out) = &args.out {
        let text = serde_json::to_string_pretty(&file)? + "\n";
        std::fs::write(out, text).with_context(|| format!("cannot write {}", out.display()))?;
        eprintln!("capacity file written to {}", out.display());
    }
    print_report(&file, args.json, || table(&file))
}

/// The scene files `scenes` names: every `*.json` of `dir`, sorted, for `all`.
fn scene_files(scenes: &str, dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    if scenes == "all" {
        let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
            .with_context(|| {
                format!(
                    "cannot list {} (run from the repository root)",
                    dir.display()
                )
            })?
            .filter_map(Result::ok)
            .map(|e| e.path())
            .filter(|p| p.extension().is_some_and(|e| e == "json"))
            .collect();
        files.sort();
        anyhow::ensure!(!files.is_empty(), "no scene file in {}", dir.display());
        return Ok(files);
    }
    scenes
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| {
            let path = if s.ends_with(".json") {
                PathBuf::from(s)
            } else {
                dir.join(format!("{s}.json"))
            };
            anyhow::ensure!(path.is_file(), "no scene file {}", path.display());
            Ok(path)
        })
        .collect()
}

fn scene_name(path: &Path) -> String {
    path.file_stem().map_or_else(
        || path.display().to_string(),
        |s| s.to_string_lossy().into_owned(),
    )
}

/// The adapter's name, backend and kind.
type Device = (String, String, String);

/// Serves one scene and measures it at every size.
async fn measure_scene(
    args: &CapacityBenchArgs,
    path: &Path,
) -> anyhow::Result<(Device, Vec<CapacityEntry>)> {
    let name = scene_name(path);
    let sessions = (args.max_users as usize).div_ceil(DEFAULT_PALETTE.len());
    let file = FileConfig {
        scene: path.to_owned(),
        max_users: args.max_users as usize,
        sessions: (0..sessions)
            .map(|i| SessionConfig::named(&session(i)))
            .collect(),
        ..FileConfig::default()
    };
    let config = file.validate()?;
    let scenes =
        Scenes::load(&config).with_context(|| format!("cannot load {}", path.display()))?;
    let state = ServerState::new(config, Metrics::new());
    eprintln!("{name}: starting a server");
    let server =
        mrdome_server::server::start_state("127.0.0.1:0".parse()?, Arc::clone(&state), scenes)
            .await?;
    let device = state
        .device()
        .map(|d| (d.adapter.clone(), d.backend.clone(), d.device_type.clone()))
        .context("the server has no render device")?;
    let url = format!("ws://{}/ws", server.addr);
    let measured = async {
        // The session's renderer is made with its first frame: not part of any probe.
        let first = args.sizes[0];
        probe(args, &url, &state, 1, first, 1).await?;
        let mut entries = Vec::new();
        for &size in &args.sizes {
            entries.push(search(args, &url, &state, &name, size).await?);
        }
        anyhow::Ok(entries)
    }
    .await;
    server.stop().await?;
    Ok((device, measured?))
}

/// Session `i` of the bench's configuration.
fn session(i: usize) -> String {
    format!("capacity-{i}")
}

/// Grows the count by doubling until a probe fails, then bisects.
async fn search(
    args: &CapacityBenchArgs,
    url: &str,
    state: &ServerState,
    name: &str,
    size: (u32, u32),
) -> anyhow::Result<CapacityEntry> {
    let mut probes: Vec<Probe> = Vec::new();
    let mut run = async |users: u32| -> anyhow::Result<bool> {
        let p = probe(args, url, state, users, size, args.seconds).await?;
        eprintln!(
            "{name} {}x{}: {users} users: fps min {:.2}, mean {:.2}, p99 {:.1} ms, {} errors: {}",
            size.0,
            size.1,
            p.fps_min,
            p.fps_mean,
            p.p99_ms,
            p.errors,
            if p.sustained {
                "sustained"
            } else {
                "not sustained"
            }
        );
        let sustained = p.sustained;
        probes.push(p);
        Ok(sustained)
    };
    let (mut held, mut failed) = (0u32, None);
    let mut users = 1;
    loop {
        if run(users).await? {
            held = users;
            if users == args.max_users {
                break;
            }
            users = (users * 2).min(args.max_users);
        } else {
            failed = Some(users);
            break;
        }
    }
    while let Some(over) = failed {
        if over - held <= 1 {
            break;
        }
        let mid = held + (over - held) / 2;
        if run(mid).await? {
            held = mid;
        } else {
            failed = Some(mid);
        }
    }
    // The figures at the capacity, or at one user where none was sustained.
    let at = held.max(1);
    let chosen = probes
        .iter()
        .rev()
        .find(|p| p.users == at)
        .cloned()
        .context("the probe at the capacity is missing")?;
    Ok(CapacityEntry {
        scene: name.to_owned(),
        width: size.0,
        height: size.1,
        users_per_device: held,
        fps_min: chosen.fps_min,
        fps_mean: chosen.fps_mean,
        p99_ms: chosen.p99_ms,
        probes,
    })
}

/// `users` users streaming at `size` for the warm-up and `seconds`, counted over `seconds`.
async fn probe(
    args: &CapacityBenchArgs,
    url: &str,
    state: &ServerState,
    users: u32,
    size: (u32, u32),
    seconds: u32,
) -> anyhow::Result<Probe> {
    let total = f64::from(args.warm_up + seconds);
    let clients = (0..users as usize)
        .map(|i| ClientSpec {
            name: Some(format!("user-{i}")),
            join_s: Some(0.0),
            leave_s: Some(total),
            fps: args.fps,
            size,
            seed: Some(i as u64 + 1),
            session: Some(session(i / DEFAULT_PALETTE.len())),
            ..ClientSpec::default()
        })
        .collect();
    let script = Script {
        clients,
        ..Script::default()
    };
    let job = Job {
        url: url.to_owned(),
        token: None,
        plans: crate::load::plans(&script, QUALITY)?,
        cycle: CYCLE,
    };
    let prepared = crate::load::prepare(&job).await?;
    let (records, _) = crate::load::execute(&job, prepared).await;
    wait_idle(state).await?;
    Ok(judge(
        &records,
        args.warm_up as usize,
        seconds as usize,
        args.fps,
        0.95,
    ))
}

/// Whether every user got `fraction` of `fps` over the seconds `warm_up..warm_up + seconds`
/// of the run, with no error; the frame rates and the p99 latency of those seconds.
fn judge(
    records: &[ClientRecord],
    warm_up: usize,
    seconds: usize,
    fps: f64,
    fraction: f64,
) -> Probe {
    let mut latency = Latency::default();
    let mut rates = Vec::with_capacity(records.len());
    let mut errors = 0;
    for r in records {
        let window = r.timeline.iter().skip(warm_up).take(seconds);
        let mut answered = 0;
        for second in window {
            answered += second.answered;
            latency.add(&second.latency_us);
        }
        rates.push(answered as f64 / seconds as f64);
        errors += r.errors.len() + usize::from(r.closed.is_some());
    }
    let fps_min = rates.iter().copied().fold(f64::INFINITY, f64::min);
    let fps_mean = rates.iter().sum::<f64>() / rates.len().max(1) as f64;
    Probe {
        users: u32::try_from(records.len()).unwrap_or(u32::MAX),
        fps_min: if rates.is_empty() { 0.0 } else { fps_min },
        fps_mean,
        p99_ms: latency.quantile_ms(0.99),
        errors,
        sustained: !rates.is_empty() && errors == 0 && fps_min >= fraction * fps,
    }
}

/// Waits until the server has no user left.
async fn wait_idle(state: &ServerState) -> anyhow::Result<()> {
    let deadline = tokio::time::Instant::now() + IDLE_WITHIN;
    while !state.users().is_empty() {
        anyhow::ensure!(
            tokio::time::Instant::now() < deadline,
            "the server still has {} users {} s after the probe",
            state.users().len(),
            IDLE_WITHIN.as_secs()
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    Ok(())
}

fn table(file: &CapacityFile) -> String {
    let mut out = format!(
        "{} ({}, {}); users at {} fps, sustained when every one gets {:.0} % of it over {} s\n\
         {:<14} {:>9} {:>6} {:>8} {:>9} {:>8}  probes\n",
        file.adapter,
        file.backend,
        file.device_type,
        file.fps,
        file.min_fps_fraction * 100.0,
        file.probe_seconds,
        "scene",
        "size",
        "users",
        "fps min",
        "fps mean",
        "p99 ms"
    );
    for e in &file.entries {
        let probes: Vec<String> = e
            .probes
            .iter()
            .map(|p| format!("{}{}", p.users, if p.sustained { "" } else { "x" }))
            .collect();
        out += &format!(
            "{:<14} {:>9} {:>6} {:>8.2} {:>9.2} {:>8.1}  {}\n",
            e.scene,
            format!("{}x{}", e.width, e.height),
            e.users_per_device,
            e.fps_min,
            e.fps_mean,
            e.p99_ms,
            probes.join(" ")
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(answered: &[u64], errors: usize) -> ClientRecord {
        let mut r = ClientRecord::named("u");
        for (i, &n) in answered.iter().enumerate() {
            for _ in 0..n {
                r.answered(
                    Duration::from_secs(i as u64),
                    Duration::from_millis(40),
                    Duration::from_millis(40),
                );
            }
        }
        r.errors = vec!["e".into(); errors];
        r
    }

    #[test]
    fn a_count_is_sustained_when_every_user_gets_95_percent_after_the_warm_up() {
        // The warm-up seconds (0 and 1) do not count; 15, 15, 14 then is 14.67 >= 14.25.
        let fast = record(&[0, 3, 15, 15, 14], 0);
        let p = judge(&[fast.clone(), fast.clone()], 2, 3, 15.0, 0.95);
        assert!(p.sustained, "{p:?}");
        assert_eq!(p.users, 2);
        assert!((p.fps_min - 44.0 / 3.0).abs() < 1e-9);
        assert!((p.p99_ms - 40.0).abs() < 0.1, "{}", p.p99_ms);
        // One slow user is enough to fail it.
        let slow = record(&[0, 3, 15, 12, 13], 0);
        assert!(!judge(&[fast.clone(), slow], 2, 3, 15.0, 0.95).sustained);
        // So is one error, at any rate.
        assert!(!judge(&[fast, record(&[15, 15, 15, 15, 15], 1)], 2, 3, 15.0, 0.95).sustained);
        // No users: nothing sustained.
        assert!(!judge(&[], 2, 3, 15.0, 0.95).sustained);
    }

    #[test]
    fn scenes_are_every_json_file_or_those_named() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenes");
        let all = scene_files("all", &dir).expect("lists");
        assert!(all.iter().any(|p| scene_name(p) == "demo-dome"), "{all:?}");
        assert!(all.windows(2).all(|w| w[0] < w[1]));
        let two = scene_files("fire, demo-dome", &dir).expect("names");
        assert_eq!(
            two.iter().map(|p| scene_name(p)).collect::<Vec<_>>(),
            ["fire", "demo-dome"]
        );
        let err = scene_files("nope", &dir).expect_err("missing");
        assert!(err.to_string().contains("nope.json"), "{err}");
    }
}
