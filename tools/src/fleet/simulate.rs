//! The allocation simulation that checks the projection: a discrete-event simulation of a
//! fleet of game servers as Agones allocates them, with visitors arriving and leaving.
//!
//! - Visitors arrive as a Poisson process of `V` an hour, each at a dome chosen uniformly,
//!   and stay `M` minutes: exactly (`Stay::Fixed`, the default: a dome's programme has a
//!   length) or for an exponential time of mean `M` (`Stay::Exponential`).
//! - A dome's first visitor allocates its session onto a server with room for one user:
//!   of the servers with a device that has room, the one with the most users (Agones'
//!   `Packed` strategy), and on it the fullest device that has room. Where no server has
//!   room, a ready server from the buffer is allocated; the FleetAutoscaler starts a
//!   replacement at once, which is ready `start_s` later. With no ready server the visitor
//!   is refused (`refused_no_server`).
//! - A later visitor joins their dome's session while its device has room. On a full device
//!   the session moves, with every user, to a device with room for one more (found the same
//!   way, the same server included); a session already as large as a device refuses the
//!   visitor (`refused_full`).
//! - A visitor leaves after their stay; a session ends with its last visitor, and a server
//!   with no session left shuts down.
//!
//! It reports the servers allocated at the percentile of the time, their mean, the fleet
//! (those plus the buffer) and what it costs, after a warm-up that starts from empty domes
//! (ten stays, at least an hour). It is deterministic for a seed (ChaCha8).

use std::cmp::Ordering;
use std::collections::{BTreeMap, BinaryHeap};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::model::{FleetError, FleetInputs};

/// How long each visitor stays.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Stay {
    /// Exactly the visit's minutes.
    #[default]
    Fixed,
    /// An exponential time with the visit's minutes as its mean.
    Exponential,
}

/// What a simulation runs, beside the projection's inputs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SimulationSettings {
    /// Hours simulated after the warm-up.
    pub hours: f64,
    pub seed: u64,
    pub stay: Stay,
}

/// What the simulation measured.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Simulation {
    pub inputs: FleetInputs,
    pub settings: SimulationSettings,
    /// Seconds simulated before the measurement, from empty domes.
    pub warm_up_s: f64,
    /// Visitors that arrived during the measurement, and what became of them.
    pub visitors: u64,
    pub served: u64,
    /// Refused because their dome's session already held as many users as a device.
    pub refused_full: u64,
    /// Refused because a session needed a server and none was ready.
    pub refused_no_server: u64,
    pub refused_fraction: f64,
    pub sessions_started: u64,
    /// Sessions moved to another device because theirs was full.
    pub moves: u64,
    /// Servers allocated at the percentile of the time, their mean and most.
    pub servers_at_percentile: u32,
    pub mean_servers: f64,
    pub max_servers: u32,
    pub devices_at_percentile: u32,
    pub mean_devices: f64,
    /// Servers at the percentile plus the buffer.
    pub fleet_servers: u32,
    pub cost_per_hour_at_percentile: f64,
    /// The mean servers allocated plus the buffer, an hour.
    pub mean_cost_per_hour: f64,
    /// The fleet held at the percentile for the measurement, over the visitors it served
    /// (none served: none).
    pub cost_per_visitor: Option<f64>,
}

/// Runs the simulation.
///
/// # Errors
/// Inputs out of range ([`FleetInputs::check`]), or settings out of range.
pub fn simulate(
    inputs: &FleetInputs,
    settings: &SimulationSettings,
) -> Result<Simulation, FleetError> {
    inputs.check()?;
    if !(settings.hours.is_finite() && settings.hours > 0.0 && settings.hours <= 24.0 * 366.0) {
        return Err(FleetError(format!(
            "--hours must be in (0, 8784], not {}",
            settings.hours
        )));
    }
    let arrivals = inputs.visitors_per_hour * settings.hours;
    if arrivals > 5e7 {
        return Err(FleetError(format!(
            "{arrivals:.0} visitors is more than this simulation runs (5e7): fewer --hours"
        )));
    }
    Ok(Fleet::new(inputs, settings).run())
}

#[derive(Debug, Clone, Copy)]
enum Event {
    Arrival,
    Departure { dome: usize },
    Ready,
}

/// An event at a time; the heap pops the earliest, the first scheduled among equal times.
#[derive(Debug)]
struct Scheduled {
    at: f64,
    seq: u64,
    event: Event,
}

impl PartialEq for Scheduled {
    fn eq(&self, other: &Self) -> bool {
        self.cmp(other) == Ordering::Equal
    }
}
impl Eq for Scheduled {}
impl PartialOrd for Scheduled {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Scheduled {
    fn cmp(&self, other: &Self) -> Ordering {
        // Reversed: BinaryHeap is a max-heap.
        other
            .at
            .total_cmp(&self.at)
            .then_with(|| other.seq.cmp(&self.seq))
    }
}

#[derive(Debug, Clone, Default)]
struct Device {
    users: u32,
    sessions: u32,
}

#[derive(Debug, Clone)]
struct Server {
    devices: Vec<Device>,
    users: u32,
    sessions: u32,
}

/// Where a dome's session is: server and device.
type Place = (usize, usize);

#[derive(Debug, Clone, Copy, Default)]
struct Dome {
    users: u32,
    place: Option<Place>,
}

#[derive(Debug)]
struct Fleet {
    inputs: FleetInputs,
    settings: SimulationSettings,
    rng: ChaCha8Rng,
    events: BinaryHeap<Scheduled>,
    seq: u64,
    now: f64,
    warm_up_s: f64,
    domes: Vec<Dome>,
    servers: Vec<Option<Server>>,
    /// Indices of `servers` free for reuse.
    free: Vec<usize>,
    allocated: u32,
    devices_in_use: u32,
    ready: u32,
    /// Seconds spent at each count of allocated servers, and of devices in use.
    time_at_servers: BTreeMap<u32, f64>,
    time_at_devices: BTreeMap<u32, f64>,
    measured_since: f64,
    counts: Counts,
}

#[derive(Debug, Default)]
struct Counts {
    visitors: u64,
    served: u64,
    refused_full: u64,
    refused_no_server: u64,
    sessions_started: u64,
    moves: u64,
}

impl Fleet {
    fn new(inputs: &FleetInputs, settings: &SimulationSettings) -> Self {
        let stay_s = inputs.visit_minutes * 60.0;
        Self {
            inputs: *inputs,
            settings: *settings,
            rng: ChaCha8Rng::seed_from_u64(settings.seed),
            events: BinaryHeap::new(),
            seq: 0,
            now: 0.0,
            warm_up_s: (10.0 * stay_s).max(3600.0),
            domes: vec![Dome::default(); inputs.domes as usize],
            servers: Vec::new(),
            free: Vec::new(),
            allocated: 0,
            devices_in_use: 0,
            ready: inputs.buffer,
            time_at_servers: BTreeMap::new(),
            time_at_devices: BTreeMap::new(),
            measured_since: 0.0,
            counts: Counts::default(),
        }
    }

    fn schedule(&mut self, at: f64, event: Event) {
        self.seq += 1;
        self.events.push(Scheduled {
            at,
            seq: self.seq,
            event,
        });
    }

    fn measuring(&self) -> bool {
        self.now >= self.warm_up_s
    }

    fn run(mut self) -> Simulation {
        let end = self.warm_up_s + self.settings.hours * 3600.0;
        let rate = self.inputs.visitors_per_hour / 3600.0;
        if rate > 0.0 {
            let first = self.exponential(1.0 / rate);
            self.schedule(first, Event::Arrival);
        }
        self.measured_since = self.warm_up_s;
        while let Some(next) = self.events.pop() {
            let at = next.at.min(end);
            self.account(at);
            self.now = at;
            if at >= end {
                break;
            }
            match next.event {
                Event::Arrival => {
                    let gap = self.exponential(1.0 / rate);
                    self.schedule(self.now + gap, Event::Arrival);
                    self.arrive();
                }
                Event::Departure { dome } => self.depart(dome),
                Event::Ready => self.ready += 1,
            }
        }
        self.account(end);
        self.report()
    }

    /// Adds the time since the last event to the current counts, once measuring.
    fn account(&mut self, until: f64) {
        let from = self.now.max(self.measured_since);
        if until > from {
            *self.time_at_servers.entry(self.allocated).or_default() += until - from;
            *self.time_at_devices.entry(self.devices_in_use).or_default() += until - from;
        }
    }

    fn exponential(&mut self, mean: f64) -> f64 {
        let u: f64 = self.rng.random();
        -(1.0 - u).ln() * mean
    }

    fn arrive(&mut self) {
        let d = self.rng.random_range(0..self.domes.len());
        let measuring = self.measuring();
        if measuring {
            self.counts.visitors += 1;
        }
        let c = self.inputs.users_per_device;
        let dome = self.domes[d];
        let joined = match dome.place {
            None => match self.place(1) {
                Some(place) => {
                    self.add_session(d, place, 1);
                    self.counts.sessions_started += 1;
                    true
                }
                None => {
                    self.counts.refused_no_server += u64::from(measuring);
                    false
                }
            },
            Some((s, i)) if self.device(s, i).users < c => {
                self.device_mut(s, i).users += 1;
                if let Some(server) = self.servers[s].as_mut() {
                    server.users += 1;
                }
                self.domes[d].users += 1;
                true
            }
            Some(_) if dome.users >= c => {
                self.counts.refused_full += u64::from(measuring);
                false
            }
            Some(from) => match self.place(dome.users + 1) {
                // Its own device is full, so the place found is another; a session alone on
                // its server is alone on its device and was refused above, so moving it off
                // never shuts the server it moves to.
                Some(place) => {
                    self.remove_session(d, from);
                    self.add_session(d, place, dome.users + 1);
                    self.counts.moves += 1;
                    true
                }
                None => {
                    self.counts.refused_no_server += u64::from(measuring);
                    false
                }
            },
        };
        if joined {
            self.counts.served += u64::from(measuring);
            let mean = self.inputs.visit_minutes * 60.0;
            let stay = match self.settings.stay {
                Stay::Fixed => mean,
                Stay::Exponential => self.exponential(mean),
            };
            self.schedule(self.now + stay, Event::Departure { dome: d });
        }
    }

    fn depart(&mut self, d: usize) {
        let Some((s, i)) = self.domes[d].place else {
            return;
        };
        if self.domes[d].users > 1 {
            self.domes[d].users -= 1;
            self.device_mut(s, i).users -= 1;
            if let Some(server) = self.servers[s].as_mut() {
                server.users -= 1;
            }
        } else {
            self.remove_session(d, (s, i));
        }
    }

    fn device(&self, s: usize, i: usize) -> Device {
        self.servers[s]
            .as_ref()
            .and_then(|server| server.devices.get(i))
            .cloned()
            .unwrap_or_default()
    }

    fn device_mut(&mut self, s: usize, i: usize) -> &mut Device {
        let server = self.servers[s].get_or_insert_with(|| Server {
            devices: Vec::new(),
            users: 0,
            sessions: 0,
        });
        if server.devices.len() <= i {
            server.devices.resize_with(i + 1, Device::default);
        }
        &mut server.devices[i]
    }

    /// A device with room for `need` users: the fullest server that has one, its fullest such
    /// device; else a ready server. None where no ready server is left.
    fn place(&mut self, need: u32) -> Option<Place> {
        let c = self.inputs.users_per_device;
        let mut best: Option<(u32, Place)> = None;
        for (s, server) in self.servers.iter().enumerate() {
            let Some(server) = server else { continue };
            let device = server
                .devices
                .iter()
                .enumerate()
                .filter(|(_, dev)| c - dev.users >= need)
                .max_by(|(i, a), (j, b)| a.users.cmp(&b.users).then(j.cmp(i)));
            if let Some((i, _)) = device
                && best.is_none_or(|(users, _)| server.users > users)
            {
                best = Some((server.users, (s, i)));
            }
        }
        if let Some((_, place)) = best {
            return Some(place);
        }
        let instant = self.inputs.start_s == 0.0;
        if self.ready == 0 && !instant {
            return None;
        }
        if !instant {
            self.ready -= 1;
            let at = self.now + self.inputs.start_s;
            self.schedule(at, Event::Ready);
        }
        let server = Server {
            devices: vec![Device::default(); self.inputs.gpus_per_server as usize],
            users: 0,
            sessions: 0,
        };
        let s = match self.free.pop() {
            Some(s) => {
                self.servers[s] = Some(server);
                s
            }
            None => {
                self.servers.push(Some(server));
                self.servers.len() - 1
            }
        };
        self.allocated += 1;
        Some((s, 0))
    }

    fn add_session(&mut self, d: usize, (s, i): Place, users: u32) {
        let device = self.device_mut(s, i);
        if device.sessions == 0 {
            self.devices_in_use += 1;
        }
        let device = self.device_mut(s, i);
        device.users += users;
        device.sessions += 1;
        if let Some(server) = self.servers[s].as_mut() {
            server.users += users;
            server.sessions += 1;
        }
        self.domes[d] = Dome {
            users,
            place: Some((s, i)),
        };
    }

    /// Takes dome `d`'s session off its device; a server left without sessions shuts down.
    fn remove_session(&mut self, d: usize, (s, i): Place) {
        let users = self.domes[d].users;
        self.domes[d] = Dome::default();
        let device = self.device_mut(s, i);
        device.users -= users;
        device.sessions -= 1;
        if device.sessions == 0 {
            self.devices_in_use -= 1;
        }
        let empty = match self.servers[s].as_mut() {
            Some(server) => {
                server.users -= users;
                server.sessions -= 1;
                server.sessions == 0
            }
            None => false,
        };
        if empty {
            self.servers[s] = None;
            self.free.push(s);
            self.allocated -= 1;
        }
    }

    fn report(self) -> Simulation {
        let p = self.inputs.percentile;
        let servers_at_percentile = time_quantile(&self.time_at_servers, p);
        let mean_servers = time_mean(&self.time_at_servers);
        let buffer = f64::from(self.inputs.buffer);
        let cost = self.inputs.server_cost_per_hour;
        let fleet_servers = servers_at_percentile + self.inputs.buffer;
        let mean_cost_per_hour = (mean_servers + buffer) * cost;
        let counts = self.counts;
        let refused = counts.refused_full + counts.refused_no_server;
        Simulation {
            inputs: self.inputs,
            settings: self.settings,
            warm_up_s: self.warm_up_s,
            visitors: counts.visitors,
            served: counts.served,
            refused_full: counts.refused_full,
            refused_no_server: counts.refused_no_server,
            refused_fraction: refused as f64 / counts.visitors.max(1) as f64,
            sessions_started: counts.sessions_started,
            moves: counts.moves,
            servers_at_percentile,
            mean_servers,
            max_servers: self.time_at_servers.keys().copied().max().unwrap_or(0),
            devices_at_percentile: time_quantile(&self.time_at_devices, p),
            mean_devices: time_mean(&self.time_at_devices),
            fleet_servers,
            cost_per_hour_at_percentile: f64::from(fleet_servers) * cost,
            mean_cost_per_hour,
            cost_per_visitor: (counts.served > 0).then(|| {
                f64::from(fleet_servers) * cost * self.settings.hours / counts.served as f64
            }),
        }
    }
}

/// The smallest count held for at least the share `p` of the time.
fn time_quantile(time_at: &BTreeMap<u32, f64>, p: f64) -> u32 {
    let total: f64 = time_at.values().sum();
    let mut acc = 0.0;
    for (&n, &t) in time_at {
        acc += t;
        if acc >= p * total * (1.0 - 1e-12) {
            return n;
        }
    }
    time_at.keys().copied().max().unwrap_or(0)
}

fn time_mean(time_at: &BTreeMap<u32, f64>) -> f64 {
    let total: f64 = time_at.values().sum();
    if total <= 0.0 {
        return 0.0;
    }
    time_at.iter().map(|(&n, &t)| f64::from(n) * t).sum::<f64>() / total
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fleet::model::inputs;

    fn settings(hours: f64, seed: u64) -> SimulationSettings {
        SimulationSettings {
            hours,
            seed,
            stay: Stay::Fixed,
        }
    }

    #[test]
    fn a_seed_gives_the_same_run_and_another_seed_another() {
        let i = inputs(6, 200.0, 20.0, 10);
        let a = simulate(&i, &settings(5.0, 7)).expect("runs");
        let b = simulate(&i, &settings(5.0, 7)).expect("runs");
        assert_eq!(a, b);
        let c = simulate(&i, &settings(5.0, 8)).expect("runs");
        assert_ne!(a.visitors, c.visitors);
    }

    #[test]
    fn no_visitors_allocate_nothing() {
        let s = simulate(&inputs(3, 0.0, 20.0, 4), &settings(2.0, 1)).expect("runs");
        assert_eq!(
            (s.visitors, s.servers_at_percentile, s.max_servers),
            (0, 0, 0)
        );
        assert_eq!(s.fleet_servers, 1);
        assert_eq!(s.mean_cost_per_hour, 2.0);
        assert_eq!(s.cost_per_visitor, None);
    }

    #[test]
    fn visitors_are_counted_once_each() {
        let s = simulate(&inputs(4, 300.0, 30.0, 6), &settings(10.0, 3)).expect("runs");
        assert_eq!(s.visitors, s.served + s.refused_full + s.refused_no_server);
        // About 3000 visitors in 10 hours.
        assert!((2700..3300).contains(&s.visitors), "{}", s.visitors);
        assert!(
            s.max_servers <= 4,
            "one device per dome at most: {}",
            s.max_servers
        );
    }

    #[test]
    fn a_device_of_one_user_refuses_as_erlang_b_says() {
        // One user a device: a dome refuses a / (1 + a) of its visitors, however long they
        // stay (Erlang's B is insensitive to the stay's distribution).
        let mut i = inputs(2, 60.0, 30.0, 1);
        // A ready server for each dome, so that none is refused for want of one.
        i.buffer = 2;
        let a = i.concurrent_per_dome();
        for stay in [Stay::Fixed, Stay::Exponential] {
            let s = simulate(
                &i,
                &SimulationSettings {
                    stay,
                    ..settings(400.0, 5)
                },
            )
            .expect("runs");
            let b = a / (1.0 + a);
            assert!(
                (s.refused_fraction - b).abs() < 0.02,
                "{stay:?}: {} against {b}",
                s.refused_fraction
            );
            assert_eq!(s.refused_no_server, 0);
            assert_eq!(s.moves, 0);
        }
    }

    #[test]
    fn without_a_buffer_and_with_a_slow_start_sessions_are_refused() {
        let mut i = inputs(10, 600.0, 10.0, 4);
        i.buffer = 0;
        let s = simulate(&i, &settings(2.0, 1)).expect("runs");
        assert_eq!(s.served, 0);
        assert_eq!(s.refused_no_server, s.visitors);
        // Servers that start at once need no buffer.
        i.start_s = 0.0;
        let s = simulate(&i, &settings(2.0, 1)).expect("runs");
        assert_eq!(s.refused_no_server, 0);
        assert!(s.served > 0);
    }

    #[test]
    fn the_projections_buffer_keeps_sessions_from_waiting_for_a_server() {
        // One user a device: every visit that finds its dome empty takes a fresh server. A
        // buffer of one, replaced a minute later, runs dry; the buffer the projection names
        // for the starts within a minute does not.
        let mut i = inputs(20, 600.0, 20.0, 1);
        let dry = simulate(&i, &settings(24.0, 1)).expect("runs");
        assert!(
            dry.refused_no_server as f64 > 0.05 * dry.visitors as f64,
            "{dry:?}"
        );
        i.buffer = crate::fleet::model::project(&i)
            .expect("projects")
            .buffer_covering_starts;
        assert!(i.buffer > 1);
        let covered = simulate(&i, &settings(24.0, 1)).expect("runs");
        assert!(
            (covered.refused_no_server as f64) < 0.005 * covered.visitors as f64,
            "buffer {}: {covered:?}",
            i.buffer
        );
    }

    #[test]
    fn bad_settings_are_refused() {
        let i = inputs(2, 10.0, 20.0, 4);
        let no_time = SimulationSettings {
            hours: 0.0,
            ..settings(1.0, 1)
        };
        assert!(simulate(&i, &no_time).is_err());
        let mut big = i;
        big.visitors_per_hour = 1e6;
        let err = simulate(&big, &settings(1000.0, 1)).expect_err("too many");
        assert!(err.to_string().contains("--hours"), "{err}");
    }
}
