//! The projection: how many game servers a fleet needs for `N` domes and `V` visitors an hour,
//! each staying `M` minutes, from the users one device sustains (`c`, from a capacity file).
//!
//! The model, step by step (every quantity is per dome unless it says otherwise):
//!
//! 1. **Arrivals.** Visitors arrive as a Poisson process of rate `V` an hour, each at a dome
//!    chosen uniformly, so each dome sees a Poisson stream of rate `λ = V / N`.
//! 2. **Little's law.** A dome holds on average `a = λ · M / 60` visitors at once. With
//!    Poisson arrivals the number present is Poisson(`a`) whatever the distribution of the
//!    stays (the M/G/∞ queue is insensitive to it), so fixed and exponential stays give the
//!    same figures; the simulation offers both.
//! 3. **The peak of each dome.** A dome's concurrency at the percentile `p` of the time is the
//!    Poisson(`a`) quantile: `dome_peak_users`. A dome's users all stay on one device, so a
//!    session holds at most `c`: past it a visitor is refused, and a refused visitor leaves.
//!    That makes each dome an Erlang loss system, M/G/c/c: its users are Poisson(`a`)
//!    truncated to `0..=c`, and the share of visitors refused is Erlang's B(`c`, `a`).
//! 4. **Sessions.** A dome's session exists while it has a visitor: with probability
//!    `q = 1 − P(0 users)`. The number of sessions `A` is Binomial(`N`, `q`); given `A = j`,
//!    the users on devices `U` are the sum of `j` sessions' sizes (the truncated Poisson
//!    conditioned on at least one user), computed exactly by convolution.
//! 5. **Whole domes packed onto devices.** Sessions do not split, and a session that grows on
//!    a full device moves, whole, to one with room, so a device is never filled to `c`: it
//!    keeps free about what a visitor's session holds besides that visitor, so that the
//!    sessions on it can grow in place. The model takes that packing allowance as
//!    `w = E[s²] / E[s] − 1`, an active session's size-biased mean size less one, so that a
//!    device holds `c − w` users, and the devices in use are `D = min(A, ⌈U / (c − w)⌉)`
//!    (never more than one per session). The allowance is empirical: of the forms tried (the
//!    mean size, the size-biased mean, their average, each scaled by the share of busy
//!    domes), it agreed best with the allocation simulation (`simulate`) over random
//!    scenarios (figures in `BENCHMARKS.md`). With many small sessions it tends to the fluid
//!    bound `U / c`; with sessions of a device's size, to one device per dome.
//! 6. **Servers.** With `g` GPUs a server, the servers in use are `⌈D / g⌉`; their quantile at
//!    `p` and their mean come from the exact distribution of `(A, U)`. The fleet adds the
//!    FleetAutoscaler's buffer of ready servers; cost is per server-hour: an hour of the fleet
//!    held at the percentile, and per visitor served by it; beside it, an hour of a fleet
//!    that follows the load (the mean servers plus the buffer).
//! 7. **The buffer.** A ready server taken is replaced `start_s` later. Sessions start when a
//!    visitor finds their dome empty (rate `V · P(0 users)`, by PASTA); the Poisson quantile
//!    of the starts within `start_s` is a buffer that never runs dry even were each start to
//!    need a fresh server (it does where a device holds one user; with several sessions a
//!    device most find room, and moves, not counted, rarely need a fresh one).

use serde::Serialize;

/// The most domes a projection takes: the exact distribution costs `N²` steps.
pub const MAX_DOMES: u32 = 1000;
/// The most users per device a projection takes.
pub const MAX_USERS_PER_DEVICE: u32 = 4096;
/// The most visitors an hour and minutes a visit a projection takes.
pub const MAX_VISITORS_PER_HOUR: f64 = 1e6;
pub const MAX_VISIT_MINUTES: f64 = 24.0 * 60.0;
/// Probability mass below which a distribution's tails are dropped.
const TAIL: f64 = 1e-16;

/// What a projection (and a simulation) is asked.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FleetInputs {
    pub domes: u32,
    /// Visitors an hour over all domes.
    pub visitors_per_hour: f64,
    /// How long each visitor stays.
    pub visit_minutes: f64,
    /// Users one render device sustains (from the capacity file).
    pub users_per_device: u32,
    pub gpus_per_server: u32,
    pub server_cost_per_hour: f64,
    /// Ready servers the FleetAutoscaler keeps beside the allocated ones.
    pub buffer: u32,
    /// The share of the time the fleet must suffice, in (0, 1).
    pub percentile: f64,
    /// Seconds from a ready server being allocated to its replacement being ready (the
    /// FleetAutoscaler's sync and a pod's start); 0: servers start at once.
    pub start_s: f64,
}

/// Inputs a projection or simulation refuses.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct FleetError(pub String);

impl FleetInputs {
    /// Checks every input, naming the flag of the first one out of range.
    ///
    /// # Errors
    /// An input out of its range, or a device that sustains no user.
    pub fn check(&self) -> Result<(), FleetError> {
        let fail = |m: String| Err(FleetError(m));
        if self.domes == 0 || self.domes > MAX_DOMES {
            return fail(format!(
                "--domes must be in 1..={MAX_DOMES}, not {}",
                self.domes
            ));
        }
        if !(self.visitors_per_hour.is_finite()
            && (0.0..=MAX_VISITORS_PER_HOUR).contains(&self.visitors_per_hour))
        {
            return fail(format!(
                "--visitors-per-hour must be in 0..={MAX_VISITORS_PER_HOUR}, not {}",
                self.visitors_per_hour
            ));
        }
        if !(self.visit_minutes.is_finite()
            && self.visit_minutes > 0.0
            && self.visit_minutes <= MAX_VISIT_MINUTES)
        {
            return fail(format!(
                "--visit-minutes must be in (0, {MAX_VISIT_MINUTES}], not {}",
                self.visit_minutes
            ));
        }
        if self.users_per_device == 0 {
            return fail(
                "the capacity file says one device sustains no user at this scene and size: \
                 no fleet of these devices can serve it"
                    .into(),
            );
        }
        if self.users_per_device > MAX_USERS_PER_DEVICE {
            return fail(format!(
                "users per device must be at most {MAX_USERS_PER_DEVICE}, not {}",
                self.users_per_device
            ));
        }
        if self.gpus_per_server == 0 || self.gpus_per_server > 64 {
            return fail(format!(
                "--gpus-per-server must be in 1..=64, not {}",
                self.gpus_per_server
            ));
        }
        if !(self.server_cost_per_hour.is_finite() && self.server_cost_per_hour >= 0.0) {
            return fail(format!(
                "--server-cost-per-hour must be a number of at least 0, not {}",
                self.server_cost_per_hour
            ));
        }
        if self.buffer > 10_000 {
            return fail(format!(
                "--buffer must be at most 10000, not {}",
                self.buffer
            ));
        }
        if !(self.start_s.is_finite() && (0.0..=86_400.0).contains(&self.start_s)) {
            return fail(format!(
                "--start-s must be in 0..=86400, not {}",
                self.start_s
            ));
        }
        if !(self.percentile > 0.0 && self.percentile < 1.0) {
            return fail(format!(
                "--percentile must be in (0, 1), not {}",
                self.percentile
            ));
        }
        Ok(())
    }

    /// Mean visitors present in one dome (Little's law).
    pub fn concurrent_per_dome(&self) -> f64 {
        self.visitors_per_hour / f64::from(self.domes) * self.visit_minutes / 60.0
    }
}

/// What the projection says.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Projection {
    pub inputs: FleetInputs,
    /// `a`: mean visitors present in one dome.
    pub concurrent_per_dome: f64,
    /// The Poisson(`a`) quantile at the percentile: one dome's peak, before any refusal.
    pub dome_peak_users: u32,
    /// The same, within a device: the most users a session holds at the percentile.
    pub session_peak_users: u32,
    /// Erlang's B(`c`, `a`): the share of visitors refused because their dome's session is as
    /// large as a device.
    pub refused_fraction: f64,
    pub served_visitors_per_hour: f64,
    /// Sessions (domes with visitors) and users on devices: at the percentile, and the mean.
    pub sessions_at_percentile: u32,
    pub users_at_percentile: u32,
    pub mean_users: f64,
    /// `w`: the room a device keeps free on average, in users.
    pub packing_allowance: f64,
    pub devices_at_percentile: u32,
    pub mean_devices: f64,
    /// Servers in use (`⌈devices / g⌉`).
    pub servers_at_percentile: u32,
    pub mean_servers: f64,
    /// Sessions started an hour (visitors who find their dome empty), and the most of them
    /// that start within one server's start time at the percentile: a buffer that large never
    /// leaves a session without a ready server, even were each to need a fresh one (as where
    /// a device holds one user).
    pub session_starts_per_hour: f64,
    pub buffer_covering_starts: u32,
    /// Servers at the percentile plus the buffer: the fleet to provision.
    pub fleet_servers: u32,
    /// `fleet_servers` an hour, and the mean servers in use plus the buffer an hour.
    pub cost_per_hour_at_percentile: f64,
    pub mean_cost_per_hour: f64,
    /// `cost_per_hour_at_percentile` over the visitors served an hour (none served: none).
    pub cost_per_visitor: Option<f64>,
}

/// Projects the fleet for `inputs`.
///
/// # Errors
/// Inputs out of range ([`FleetInputs::check`]).
pub fn project(inputs: &FleetInputs) -> Result<Projection, FleetError> {
    inputs.check()?;
    let c = inputs.users_per_device;
    let a = inputs.concurrent_per_dome();
    let p = inputs.percentile;
    let dome_peak_users = poisson_quantile(a, p);
    let users = truncated_poisson(a, c);
    let refused_fraction = erlang_b(c, a);
    let idle = users.p[0];
    let active = 1.0 - idle;
    // An active session's size: at least one user.
    let session = if active > 0.0 {
        let mut s = users.clone();
        s.p[0] = 0.0;
        s.scale(1.0 / active);
        s.trim();
        s
    } else {
        Dist::point(1)
    };
    let mean_size = session.mean();
    let size_biased = session.moment2() / mean_size;
    let packing_allowance = if active > 0.0 {
        (size_biased - 1.0).max(0.0)
    } else {
        0.0
    };
    let room = f64::from(c) - packing_allowance;
    let domes = inputs.domes as usize;
    let g = inputs.gpus_per_server as usize;
    let sessions = binomial(domes, active, idle);
    // The joint distribution of (sessions, users), reduced to devices and users.
    let mut devices = Dist::zeros(domes + 1);
    let mut users_on = Dist::zeros(domes * c as usize + 1);
    let mut sum = Dist::point(0);
    for j in 0..=domes {
        if j > 0 {
            sum = sum.convolve(&session);
        }
        let pj = sessions.at(j);
        if pj == 0.0 {
            continue;
        }
        for (u, pu) in sum.iter() {
            let d = if room > 0.0 {
                ((u as f64 / room).ceil() as usize).min(j)
            } else {
                j
            };
            devices.p[d] += pj * pu;
            users_on.p[u] += pj * pu;
        }
    }
    let servers = devices.map(|d| d.div_ceil(g));
    let devices_at_percentile = as_u32(devices.quantile(p));
    let servers_at_percentile = as_u32(servers.quantile(p));
    let mean_servers = servers.mean();
    let fleet_servers = servers_at_percentile + inputs.buffer;
    let served_visitors_per_hour = inputs.visitors_per_hour * (1.0 - refused_fraction);
    // PASTA: an arrival finds its dome as the time average has it, empty with P(0).
    let session_starts_per_hour = inputs.visitors_per_hour * idle;
    let buffer_covering_starts =
        poisson_quantile(session_starts_per_hour / 3600.0 * inputs.start_s, p);
    let mean_cost_per_hour =
        (mean_servers + f64::from(inputs.buffer)) * inputs.server_cost_per_hour;
    Ok(Projection {
        inputs: *inputs,
        concurrent_per_dome: a,
        dome_peak_users,
        session_peak_users: dome_peak_users.min(c),
        refused_fraction,
        served_visitors_per_hour,
        sessions_at_percentile: as_u32(sessions.quantile(p)),
        users_at_percentile: as_u32(users_on.quantile(p)),
        mean_users: users_on.mean(),
        packing_allowance,
        devices_at_percentile,
        mean_devices: devices.mean(),
        servers_at_percentile,
        mean_servers,
        session_starts_per_hour,
        buffer_covering_starts,
        fleet_servers,
        cost_per_hour_at_percentile: f64::from(fleet_servers) * inputs.server_cost_per_hour,
        mean_cost_per_hour,
        cost_per_visitor: (served_visitors_per_hour > 0.0).then(|| {
            f64::from(fleet_servers) * inputs.server_cost_per_hour / served_visitors_per_hour
        }),
    })
}

fn as_u32(n: usize) -> u32 {
    u32::try_from(n).unwrap_or(u32::MAX)
}

/// The smallest `k` with P(Poisson(`a`) ≤ `k`) ≥ `p`.
pub fn poisson_quantile(a: f64, p: f64) -> u32 {
    if a <= 0.0 {
        return 0;
    }
    let (ln_a, mut ln_pk, mut cdf) = (a.ln(), -a, 0.0);
    // Far past the mean the remaining mass is below any percentile asked.
    let last = (a + 40.0 * a.sqrt() + 40.0).ceil() as u32;
    for k in 0..last {
        if k > 0 {
            ln_pk += ln_a - f64::from(k).ln();
        }
        cdf += ln_pk.exp();
        if cdf >= p - 1e-12 {
            return k;
        }
    }
    last
}

/// Erlang's B formula: the share of arrivals a loss system of `c` servers and offered load `a`
/// refuses, by its stable recurrence.
pub fn erlang_b(c: u32, a: f64) -> f64 {
    (1..=c).fold(1.0, |b, k| a * b / (f64::from(k) + a * b))
}

/// Poisson(`a`) truncated to `0..=c` and renormalised, computed in logs so that neither a large
/// `a` nor a large `c` overflows.
pub fn truncated_poisson(a: f64, c: u32) -> Dist {
    let n = c as usize + 1;
    if a <= 0.0 {
        let mut d = Dist::zeros(n);
        d.p[0] = 1.0;
        return d;
    }
    let ln_a = a.ln();
    let mut ln_w = Vec::with_capacity(n);
    let mut acc = 0.0;
    for k in 0..n {
        if k > 0 {
            acc += ln_a - (k as f64).ln();
        }
        ln_w.push(acc);
    }
    let top = ln_w.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let mut d = Dist {
        offset: 0,
        p: ln_w.iter().map(|w| (w - top).exp()).collect(),
    };
    let total: f64 = d.p.iter().sum();
    d.scale(1.0 / total);
    d
}

/// Binomial(`n`, `q`) with `1 − q` given as `idle` (exact where `q` is close to 1), in logs.
fn binomial(n: usize, q: f64, idle: f64) -> Dist {
    let mut d = Dist::zeros(n + 1);
    if q <= 0.0 {
        d.p[0] = 1.0;
        return d;
    }
    if idle <= 0.0 {
        d.p[n] = 1.0;
        return d;
    }
    let (ln_q, ln_idle) = (q.ln(), idle.ln());
    let mut ln_choose = 0.0;
    for j in 0..=n {
        if j > 0 {
            ln_choose += ((n - j + 1) as f64).ln() - (j as f64).ln();
        }
        d.p[j] = (ln_choose + j as f64 * ln_q + (n - j) as f64 * ln_idle).exp();
    }
    d
}

/// A distribution on the integers `offset..offset + p.len()`.
#[derive(Debug, Clone, PartialEq)]
pub struct Dist {
    offset: usize,
    p: Vec<f64>,
}

impl Dist {
    fn zeros(n: usize) -> Self {
        Self {
            offset: 0,
            p: vec![0.0; n],
        }
    }

    fn point(k: usize) -> Self {
        Self {
            offset: k,
            p: vec![1.0],
        }
    }

    /// P(X = k).
    pub fn at(&self, k: usize) -> f64 {
        k.checked_sub(self.offset)
            .and_then(|i| self.p.get(i))
            .copied()
            .unwrap_or(0.0)
    }

    fn iter(&self) -> impl Iterator<Item = (usize, f64)> + '_ {
        self.p
            .iter()
            .enumerate()
            .map(|(i, &p)| (i + self.offset, p))
    }

    fn scale(&mut self, by: f64) {
        for p in &mut self.p {
            *p *= by;
        }
    }

    /// Drops the tails whose mass is below [`TAIL`].
    fn trim(&mut self) {
        let mut lo = 0;
        let mut mass = 0.0;
        while lo + 1 < self.p.len() && mass + self.p[lo] < TAIL {
            mass += self.p[lo];
            lo += 1;
        }
        let mut hi = self.p.len();
        let mut mass = 0.0;
        while hi > lo + 1 && mass + self.p[hi - 1] < TAIL {
            mass += self.p[hi - 1];
            hi -= 1;
        }
        self.p.truncate(hi);
        self.p.drain(..lo);
        self.offset += lo;
    }

    /// The distribution of the sum of independent draws of `self` and `other`.
    fn convolve(&self, other: &Dist) -> Dist {
        let mut p = vec![0.0; self.p.len() + other.p.len() - 1];
        for (i, &x) in self.p.iter().enumerate() {
            if x == 0.0 {
                continue;
            }
            for (j, &y) in other.p.iter().enumerate() {
                p[i + j] += x * y;
            }
        }
        let mut d = Dist {
            offset: self.offset + other.offset,
            p,
        };
        d.trim();
        d
    }

    /// The distribution of `f(X)` for a non-decreasing `f`.
    fn map(&self, f: impl Fn(usize) -> usize) -> Dist {
        let top = self.iter().map(|(k, _)| f(k)).max().unwrap_or(0);
        let mut d = Dist::zeros(top + 1);
        for (k, p) in self.iter() {
            d.p[f(k)] += p;
        }
        d
    }

    pub fn mean(&self) -> f64 {
        self.iter().map(|(k, p)| k as f64 * p).sum()
    }

    fn moment2(&self) -> f64 {
        self.iter().map(|(k, p)| (k * k) as f64 * p).sum()
    }

    /// The smallest `k` with P(X ≤ `k`) ≥ `q`.
    pub fn quantile(&self, q: f64) -> usize {
        let mut cdf = 0.0;
        for (k, p) in self.iter() {
            cdf += p;
            if cdf >= q - 1e-12 {
                return k;
            }
        }
        self.offset + self.p.len().saturating_sub(1)
    }
}

/// Inputs for tests: one GPU a server at 2 an hour, a buffer of one, the 99th percentile.
#[cfg(test)]
pub(crate) fn inputs(domes: u32, visitors: f64, minutes: f64, c: u32) -> FleetInputs {
    FleetInputs {
        domes,
        visitors_per_hour: visitors,
        visit_minutes: minutes,
        users_per_device: c,
        gpus_per_server: 1,
        server_cost_per_hour: 2.0,
        buffer: 1,
        percentile: 0.99,
        start_s: 60.0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn poisson_quantiles_and_erlang_b_match_tables() {
        assert_eq!(poisson_quantile(0.0, 0.99), 0);
        // P(Poisson(10) <= 17) = 0.98572, <= 18: 0.99281.
        assert_eq!(poisson_quantile(10.0, 0.99), 18);
        assert_eq!(poisson_quantile(10.0, 0.5), 10);
        // Large means do not underflow: the quantile is near a + 2.326 sqrt(a).
        let q = poisson_quantile(10_000.0, 0.99);
        assert!((10_230..10_236).contains(&q), "{q}");
        // Erlang B(1, a) = a / (1 + a); B(5, 3) = 0.11005 (tables).
        assert!((erlang_b(1, 1.0) - 0.5).abs() < 1e-12);
        assert!((erlang_b(5, 3.0) - 0.110_054).abs() < 1e-6);
        assert_eq!(erlang_b(4, 0.0), 0.0);
        // B is the truncated Poisson's top state.
        let t = truncated_poisson(3.0, 5);
        assert!((t.at(5) - erlang_b(5, 3.0)).abs() < 1e-12);
        assert!((t.p.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        // Far more load than the servers: nearly all refused, nothing overflows.
        let b = erlang_b(4096, 1e6);
        assert!(b.is_finite() && b > 0.99, "{b}");
        let t = truncated_poisson(1e6, 4096);
        assert!(t.p.iter().all(|p| p.is_finite()));
    }

    #[test]
    fn no_visitors_need_no_servers_and_cost_only_the_buffer() {
        let p = project(&inputs(5, 0.0, 20.0, 8)).expect("projects");
        assert_eq!(p.concurrent_per_dome, 0.0);
        assert_eq!(p.dome_peak_users, 0);
        assert_eq!(p.servers_at_percentile, 0);
        assert_eq!(p.mean_servers, 0.0);
        assert_eq!(p.fleet_servers, 1);
        assert_eq!(p.refused_fraction, 0.0);
        assert_eq!(p.cost_per_hour_at_percentile, 2.0);
        assert_eq!(p.cost_per_visitor, None);
    }

    #[test]
    fn a_device_of_one_user_holds_one_dome_and_refuses_the_rest() {
        // One user a device: every session is one user, each dome needs its own device, and a
        // dome refuses a / (1 + a) of its visitors.
        let p = project(&inputs(4, 40.0, 15.0, 1)).expect("projects");
        let a = 40.0 / 4.0 * 15.0 / 60.0;
        assert!((p.concurrent_per_dome - a).abs() < 1e-12);
        assert!((p.refused_fraction - a / (1.0 + a)).abs() < 1e-12);
        assert_eq!(p.session_peak_users, 1);
        assert_eq!(p.packing_allowance, 0.0);
        // 4 domes each busy with probability a / (1 + a) = 0.714: at p99, all four.
        assert_eq!(p.devices_at_percentile, 4);
        assert!((p.mean_devices - 4.0 * a / (1.0 + a)).abs() < 1e-9);
    }

    #[test]
    fn more_concurrent_visitors_than_a_device_holds_fill_one_device_per_dome() {
        // 30 visitors at once in each dome, 8 a device: each dome's session is a full device
        // nearly always, and most visitors are refused.
        let p = project(&inputs(20, 1800.0, 20.0, 8)).expect("projects");
        assert_eq!(p.dome_peak_users, 43);
        assert_eq!(p.session_peak_users, 8);
        assert_eq!(p.devices_at_percentile, 20);
        assert!(p.refused_fraction > 0.7, "{}", p.refused_fraction);
        assert!((p.served_visitors_per_hour - 1800.0 * (1.0 - p.refused_fraction)).abs() < 1e-9);
    }

    #[test]
    fn many_small_sessions_pack_close_to_the_fluid_bound() {
        // 100 domes with one visitor on average, 40 users a device: the devices are near
        // users / c, far below one a dome.
        let p = project(&inputs(100, 300.0, 20.0, 40)).expect("projects");
        let fluid = (f64::from(p.users_at_percentile) / 40.0).ceil() as u32;
        assert!(p.devices_at_percentile >= fluid, "{p:?}");
        assert!(p.devices_at_percentile <= fluid + 1, "{p:?}");
        assert!(p.sessions_at_percentile > 60);
    }

    #[test]
    fn gpus_per_server_divide_the_devices_and_costs_follow() {
        let one = project(&inputs(20, 600.0, 20.0, 40)).expect("projects");
        let mut four = inputs(20, 600.0, 20.0, 40);
        four.gpus_per_server = 4;
        let four = project(&four).expect("projects");
        assert_eq!(
            four.servers_at_percentile,
            one.devices_at_percentile.div_ceil(4)
        );
        assert_eq!(four.fleet_servers, four.servers_at_percentile + 1);
        assert!(
            (four.cost_per_hour_at_percentile - 2.0 * f64::from(four.fleet_servers)).abs() < 1e-12
        );
        let per_visitor = four.cost_per_visitor.expect("visitors served");
        let held = four.cost_per_hour_at_percentile / four.served_visitors_per_hour;
        assert!((per_visitor - held).abs() < 1e-12);
    }

    #[test]
    fn invalid_inputs_are_refused_naming_the_flag() {
        type Edit = fn(&mut FleetInputs);
        let cases: [(Edit, &str); 10] = [
            (|i| i.domes = 0, "--domes"),
            (|i| i.domes = MAX_DOMES + 1, "--domes"),
            (|i| i.visitors_per_hour = -1.0, "--visitors-per-hour"),
            (|i| i.visitors_per_hour = f64::NAN, "--visitors-per-hour"),
            (|i| i.visit_minutes = 0.0, "--visit-minutes"),
            (|i| i.users_per_device = 0, "sustains no user"),
            (|i| i.gpus_per_server = 0, "--gpus-per-server"),
            (
                |i| i.server_cost_per_hour = f64::INFINITY,
                "--server-cost-per-hour",
            ),
            (|i| i.percentile = 1.0, "--percentile"),
            (|i| i.start_s = -1.0, "--start-s"),
        ];
        for (edit, flag) in cases {
            let mut i = inputs(4, 100.0, 20.0, 8);
            edit(&mut i);
            let err = project(&i).expect_err(flag);
            assert!(err.to_string().contains(flag), "{err} should name {flag}");
        }
    }

    #[test]
    fn the_largest_inputs_stay_finite() {
        let mut i = inputs(MAX_DOMES, MAX_VISITORS_PER_HOUR, 60.0, 64);
        i.percentile = 0.999;
        let p = project(&i).expect("projects");
        assert_eq!(p.devices_at_percentile, MAX_DOMES);
        assert!(p.mean_cost_per_hour.is_finite());
    }
}
