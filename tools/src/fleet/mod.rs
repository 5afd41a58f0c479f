//! `mrdome fleet`: how many game servers, and at what cost, a fleet of dome sessions needs, from
//! the users one render device sustains (`mrdome bench capacity --out FILE`).
//!
//! `capacity` is the capacity file, `model` the projection (queueing maths, the model stated
//! there), `simulate` the discrete-event simulation of allocation that checks it.
//! `fleet project` prints the projection; `fleet simulate` runs the simulation and prints it
//! beside the projection of the same inputs.

pub mod capacity;
pub mod model;
pub mod simulate;

#[cfg(test)]
mod agreement_tests;

use std::path::PathBuf;

use anyhow::Context;
use serde::Serialize;

use crate::bench::print_report;
use capacity::CapacityFile;
use model::{FleetInputs, Projection};
use simulate::{Simulation, SimulationSettings, Stay};

#[derive(Debug, clap::Args)]
pub struct FleetArgs {
    #[command(subcommand)]
    pub which: FleetCommand,
}

#[derive(Debug, clap::Subcommand)]
pub enum FleetCommand {
    /// Project the servers and cost a fleet needs, by queueing maths.
    Project(ProjectArgs),
    /// Simulate allocation with visitors arriving and leaving, beside the projection.
    Simulate(SimulateArgs),
}

#[derive(Debug, Clone, clap::Args)]
pub struct ProjectArgs {
    /// The capacity file (`mrdome bench capacity --out FILE`).
    #[arg(long)]
    pub capacity: PathBuf,
    /// Domes, each one session whose users stay on one device.
    #[arg(long)]
    pub domes: u32,
    /// Visitors an hour over all domes, each at a dome chosen at random.
    #[arg(long)]
    pub visitors_per_hour: f64,
    /// Minutes each visitor stays.
    #[arg(long)]
    pub visit_minutes: f64,
    /// The scene the domes show [default: the one of the fewest users per device at --size].
    #[arg(long)]
    pub scene: Option<String>,
    /// The visitors' camera frame size.
    #[arg(long, default_value = "640x480", value_parser = mrdome_model::scene::parse_frame_size)]
    pub size: (u32, u32),
    /// GPUs (render devices) of one game server.
    #[arg(long, default_value_t = 1)]
    pub gpus_per_server: u32,
    /// What one game server costs an hour.
    #[arg(long, default_value_t = 0.0)]
    pub server_cost_per_hour: f64,
    /// Ready servers the FleetAutoscaler keeps beside the allocated ones.
    #[arg(long, default_value_t = 1)]
    pub buffer: u32,
    /// The share of the time the fleet must suffice.
    #[arg(long, default_value_t = 0.99)]
    pub percentile: f64,
    /// Seconds from a ready server being allocated to its replacement being ready (the
    /// FleetAutoscaler's sync and a pod's start); 0: servers start at once.
    #[arg(long, default_value_t = 60.0)]
    pub start_s: f64,
    /// Print one JSON object instead of lines.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Clone, clap::Args)]
pub struct SimulateArgs {
    #[command(flatten)]
    pub fleet: ProjectArgs,
    /// Hours simulated after the warm-up.
    #[arg(long, default_value_t = 24.0)]
    pub hours: f64,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// How long each visitor stays: exactly --visit-minutes, or an exponential time of that
    /// mean (the projection is the same for both).
    #[arg(long, value_enum, default_value_t = Stay::Fixed)]
    pub stay: Stay,
}

/// The capacity entry a run used.
#[derive(Debug, Clone, Serialize)]
pub struct CapacityUsed {
    pub file: String,
    pub adapter: String,
    pub scene: String,
    pub width: u32,
    pub height: u32,
    pub users_per_device: u32,
    pub fps: f64,
}

#[derive(Debug, Serialize)]
struct ProjectReport {
    capacity: CapacityUsed,
    projection: Projection,
}

#[derive(Debug, Serialize)]
struct SimulateReport {
    capacity: CapacityUsed,
    simulation: Simulation,
    projection: Projection,
    /// (projection − simulation) / simulation, of the servers at the percentile and of the
    /// mean servers.
    servers_difference: Option<f64>,
    mean_servers_difference: Option<f64>,
}

/// The inputs `args` give, with the capacity file's users per device.
///
/// # Errors
/// A capacity file that does not load or lacks the scene and size asked for.
pub fn inputs(args: &ProjectArgs) -> anyhow::Result<(FleetInputs, CapacityUsed)> {
    let file = CapacityFile::load(&args.capacity)?;
    let entry = file.entry(args.scene.as_deref(), args.size)?;
    anyhow::ensure!(
        entry.users_per_device > 0,
        "{} at {}x{}: one device ({}) sustains no user at {} fps, so no fleet of them serves it{}",
        entry.scene,
        entry.width,
        entry.height,
        file.adapter,
        file.fps,
        if args.scene.is_none() {
            " (it is the file's most demanding scene at that size: name one with --scene)"
        } else {
            ""
        }
    );
    let used = CapacityUsed {
        file: args.capacity.display().to_string(),
        adapter: file.adapter.clone(),
        scene: entry.scene.clone(),
        width: entry.width,
        height: entry.height,
        users_per_device: entry.users_per_device,
        fps: file.fps,
    };
    let inputs = FleetInputs {
        domes: args.domes,
        visitors_per_hour: args.visitors_per_hour,
        visit_minutes: args.visit_minutes,
        users_per_device: entry.users_per_device,
        gpus_per_server: args.gpus_per_server,
        server_cost_per_hour: args.server_cost_per_hour,
        buffer: args.buffer,
        percentile: args.percentile,
        start_s: args.start_s,
    };
    Ok((inputs, used))
}

/// `mrdome fleet ...`.
///
/// # Errors
/// As [`inputs`], inputs out of range, or stdout that cannot be written.
pub fn run(args: &FleetArgs) -> anyhow::Result<()> {
    match &args.which {
        FleetCommand::Project(args) => {
            let (inputs, capacity) = inputs(args)?;
            let projection = model::project(&inputs)?;
            let report = ProjectReport {
                capacity,
                projection,
            };
            print_report(&report, args.json, || {
                capacity_line(&report.capacity) + &projection_lines(&report.projection)
            })
        }
        FleetCommand::Simulate(args) => {
            let (inputs, capacity) = inputs(&args.fleet)?;
            let settings = SimulationSettings {
                hours: args.hours,
                seed: args.seed,
                stay: args.stay,
            };
            let projection = model::project(&inputs)?;
            let simulation = simulate::simulate(&inputs, &settings).context("simulation")?;
            let report = SimulateReport {
                capacity,
                servers_difference: difference(
                    f64::from(projection.servers_at_percentile),
                    f64::from(simulation.servers_at_percentile),
                ),
                mean_servers_difference: difference(
                    projection.mean_servers,
                    simulation.mean_servers,
                ),
                simulation,
                projection,
            };
            print_report(&report, args.fleet.json, || {
                capacity_line(&report.capacity) + &comparison_lines(&report)
            })
        }
    }
}

/// `(projected − simulated) / simulated`, where the simulation allocated anything.
pub fn difference(projected: f64, simulated: f64) -> Option<f64> {
    (simulated > 0.0).then(|| (projected - simulated) / simulated)
}

fn capacity_line(c: &CapacityUsed) -> String {
    format!(
        "capacity: {} at {}x{}: {} users per device at {} fps ({}, {})\n",
        c.scene, c.width, c.height, c.users_per_device, c.fps, c.adapter, c.file
    )
}

fn percent(p: f64) -> String {
    format!("p{}", (p * 100.0 * 100.0).round() / 100.0)
}

fn money(x: f64) -> String {
    format!("{x:.2}")
}

fn projection_lines(p: &Projection) -> String {
    let i = &p.inputs;
    let q = percent(i.percentile);
    format!(
        "{} domes, {} visitors an hour, {} minutes each: {:.2} present in a dome on average \
         (Little's law), {} at {q} (Poisson)\n\
         a session holds at most {} users: {:.2} % of visitors refused (Erlang B), {:.1} served an hour\n\
         at {q}: {} sessions, {} users on devices (mean {:.1}); packing allowance {:.2} users a device\n\
         devices: {} at {q} (mean {:.2}); servers of {} GPU(s): {} at {q} (mean {:.2})\n\
         {:.1} sessions start an hour: a buffer of {} covers those within a server's start ({} s) \
         at {q}\n\
         fleet: {} servers ({} + buffer {}); cost an hour {} held at {q}, {} following the load; \
         per visitor {}\n",
        i.domes,
        i.visitors_per_hour,
        i.visit_minutes,
        p.concurrent_per_dome,
        p.dome_peak_users,
        i.users_per_device,
        p.refused_fraction * 100.0,
        p.served_visitors_per_hour,
        p.sessions_at_percentile,
        p.users_at_percentile,
        p.mean_users,
        p.packing_allowance,
        p.devices_at_percentile,
        p.mean_devices,
        i.gpus_per_server,
        p.servers_at_percentile,
        p.mean_servers,
        p.session_starts_per_hour,
        p.buffer_covering_starts,
        i.start_s,
        p.fleet_servers,
        p.servers_at_percentile,
        i.buffer,
        money(p.cost_per_hour_at_percentile),
        money(p.mean_cost_per_hour),
        p.cost_per_visitor.map_or_else(|| "-".into(), money),
    )
}

fn comparison_lines(r: &SimulateReport) -> String {
    let (s, p) = (&r.simulation, &r.projection);
    let q = percent(s.inputs.percentile);
    let diff = |d: Option<f64>| d.map_or_else(|| "-".into(), |d| format!("{:+.1} %", d * 100.0));
    format!(
        "simulated {} h after a {:.1} h warm-up ({:?} stays, seed {}, servers ready {} s after \
         one is taken): {} visitors, {} refused as their session was full, {} for want of a \
         ready server ({:.2} %); {} sessions, {} moves\n\
         {:<28} {:>10} {:>10} {:>10}\n\
         {:<28} {:>10} {:>10} {:>10}\n\
         {:<28} {:>10.2} {:>10.2} {:>10}\n\
         {:<28} {:>10} {:>10} {:>10}\n\
         {:<28} {:>10.2} {:>10.2} {:>10}\n\
         {:<28} {:>10} {:>10} {:>10}\n\
         {:<28} {:>10.2} {:>10.2}\n\
         {:<28} {:>10} {:>10}\n\
         {:<28} {:>10} {:>10}\n",
        s.settings.hours,
        s.warm_up_s / 3600.0,
        s.settings.stay,
        s.settings.seed,
        s.inputs.start_s,
        s.visitors,
        s.refused_full,
        s.refused_no_server,
        s.refused_fraction * 100.0,
        s.sessions_started,
        s.moves,
        "",
        "projected",
        "simulated",
        "difference",
        format!("servers at {q}"),
        p.servers_at_percentile,
        s.servers_at_percentile,
        diff(r.servers_difference),
        "mean servers",
        p.mean_servers,
        s.mean_servers,
        diff(r.mean_servers_difference),
        format!("devices at {q}"),
        p.devices_at_percentile,
        s.devices_at_percentile,
        diff(difference(
            f64::from(p.devices_at_percentile),
            f64::from(s.devices_at_percentile)
        )),
        "mean devices",
        p.mean_devices,
        s.mean_devices,
        diff(difference(p.mean_devices, s.mean_devices)),
        "fleet (with the buffer)",
        p.fleet_servers,
        s.fleet_servers,
        diff(difference(
            f64::from(p.fleet_servers),
            f64::from(s.fleet_servers)
        )),
        "refused %",
        p.refused_fraction * 100.0,
        s.refused_fraction * 100.0,
        format!("cost an hour at {q}"),
        money(p.cost_per_hour_at_percentile),
        money(s.cost_per_hour_at_percentile),
        "cost per visitor",
        p.cost_per_visitor.map_or_else(|| "-".into(), money),
        s.cost_per_visitor.map_or_else(|| "-".into(), money),
    )
}
