//! The projection against the allocation simulation on three scenarios that differ: they must
//! agree within 10 % on the servers needed at the 99th percentile of the time and on the cost
//! per visitor of that fleet, and within a point on the share of visitors refused. (The mean
//! servers are not held to it: the simulated fleet keeps the servers it took while its domes
//! stay busy, so its mean sits above the projection's; `BENCHMARKS.md` has both.) The capacity file is fixed here: a GPU server's figures, made up for the test, so that
//! several domes share a device and the packing is exercised, which the lavapipe machine's
//! two or three users a device would not do.

use super::capacity::CapacityFile;
use super::model::{FleetInputs, project};
use super::simulate::{SimulationSettings, Stay, simulate};

const CAPACITY: &str = r#"{
  "format": "mrdome-capacity",
  "version": 1,
  "adapter": "a made-up GPU",
  "backend": "Vulkan",
  "device_type": "DiscreteGpu",
  "mrdome_version": "0.1.0",
  "fps": 15.0,
  "min_fps_fraction": 0.95,
  "warm_up_seconds": 2.0,
  "probe_seconds": 5.0,
  "entries": [
    { "scene": "demo-dome", "width": 640, "height": 480, "users_per_device": 40,
      "fps_min": 14.6, "fps_mean": 14.9, "p99_ms": 60.0 },
    { "scene": "demo-dome", "width": 1280, "height": 720, "users_per_device": 16,
      "fps_min": 14.5, "fps_mean": 14.9, "p99_ms": 80.0 },
    { "scene": "fire", "width": 640, "height": 480, "users_per_device": 24,
      "fps_min": 14.4, "fps_mean": 14.8, "p99_ms": 70.0 }
  ]
}"#;

struct Scenario {
    name: &'static str,
    scene: &'static str,
    size: (u32, u32),
    domes: u32,
    visitors_per_hour: f64,
    visit_minutes: f64,
    hours: f64,
    stay: Stay,
}

const SCENARIOS: [Scenario; 3] = [
    // A museum's one dome, open all day, a few visitors an hour, 720p cameras.
    Scenario {
        name: "one museum dome",
        scene: "demo-dome",
        size: (1280, 720),
        domes: 1,
        visitors_per_hour: 8.0,
        visit_minutes: 20.0,
        // Ten days of ten hours: one dome's mean is slow to settle.
        hours: 100.0,
        stay: Stay::Fixed,
    },
    // Four domes at busy hours, the fire scene: each dome's crowd nearly fills a device.
    Scenario {
        name: "four busy domes",
        scene: "fire",
        size: (640, 480),
        domes: 4,
        visitors_per_hour: 160.0,
        visit_minutes: 15.0,
        hours: 8.0,
        stay: Stay::Exponential,
    },
    // A science centre: 20 domes, 600 visitors an hour, several domes a device.
    Scenario {
        name: "twenty domes",
        scene: "demo-dome",
        size: (640, 480),
        domes: 20,
        visitors_per_hour: 600.0,
        visit_minutes: 20.0,
        hours: 24.0,
        stay: Stay::Fixed,
    },
];

fn within(projected: f64, simulated: f64, tolerance: f64) -> bool {
    (projected - simulated).abs() <= tolerance * simulated
}

#[test]
fn projection_and_simulation_agree_within_10_percent_on_three_scenarios() {
    let file = CapacityFile::parse(CAPACITY, "agreement").expect("the test's capacity file");
    let mut devices_per_session = Vec::new();
    for s in &SCENARIOS {
        let entry = file.entry(Some(s.scene), s.size).expect("entry");
        let inputs = FleetInputs {
            domes: s.domes,
            visitors_per_hour: s.visitors_per_hour,
            visit_minutes: s.visit_minutes,
            users_per_device: entry.users_per_device,
            gpus_per_server: 1,
            server_cost_per_hour: 4.0,
            buffer: 1,
            percentile: 0.99,
            start_s: 60.0,
        };
        let projection = project(&inputs).expect("projects");
        let simulation = simulate(
            &inputs,
            &SimulationSettings {
                hours: s.hours,
                seed: 1,
                stay: s.stay,
            },
        )
        .expect("simulates");
        let (p, m) = (
            f64::from(projection.servers_at_percentile),
            f64::from(simulation.servers_at_percentile),
        );
        assert!(
            within(p, m, 0.10),
            "{}: {p} servers projected at p99, {m} simulated",
            s.name
        );
        let (pc, mc) = (
            projection.cost_per_visitor.expect("visitors served"),
            simulation.cost_per_visitor.expect("visitors served"),
        );
        assert!(
            within(pc, mc, 0.10),
            "{}: {pc:.3} a visitor projected, {mc:.3} simulated",
            s.name
        );
        // Refusals: Erlang's B against the count, within a point.
        assert!(
            (projection.refused_fraction - simulation.refused_fraction).abs() < 0.01,
            "{}: {:.4} refused projected, {:.4} simulated",
            s.name,
            projection.refused_fraction,
            simulation.refused_fraction
        );
        assert_eq!(simulation.refused_no_server, 0, "{}", s.name);
        devices_per_session.push(p / f64::from(projection.sessions_at_percentile.max(1)));
    }
    // The scenarios differ where it matters: one dome alone, a device a dome, domes sharing.
    assert!(devices_per_session[2] < 0.6, "{devices_per_session:?}");
}
