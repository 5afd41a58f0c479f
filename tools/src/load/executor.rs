//! From a scenario file to client plans, and the plans to running clients: each executor's
//! schedule is a pure function of its parameters ([`ramp_schedule`] and the others), and
//! [`launch`] starts each plan at its join time on tokio's clock, which a test can pause and
//! move.

use std::future::Future;
use std::time::Duration;

use mrdome_protocol::{KeyColor, OutputFormat};
use serde::{Deserialize, Serialize};

use super::client::DRAIN;
use super::record::ClientRecord;
use super::script::{Behaviour, ClientSpec, Executor, Scenario, Script, ScriptControl, ScriptPath};
use super::script::{Stage, default_key};

/// The most clients one run may plan: a typo in a rate should not open a million sockets.
pub const MAX_CLIENTS: usize = 10_000;

/// One client's whole part in a run: who it is, when it is connected, what it sends. Plans are
/// what a coordinator hands its agents.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Plan {
    /// Its place among the run's clients (key colours and agents are assigned by it).
    pub index: usize,
    pub name: String,
    pub session: String,
    /// Since the run's start.
    pub join: Duration,
    pub leave: Duration,
    pub fps: f64,
    pub size: (u32, u32),
    pub seed: u64,
    pub key_color: KeyColor,
    pub output: OutputFormat,
    pub quality: u8,
    pub path: Option<ScriptPath>,
    pub controls: Vec<ScriptControl>,
    pub behaviour: Behaviour,
    pub frames: Option<u64>,
}

/// The plans of every client of `script`, its listed clients first, then each scenario's.
pub fn plans(script: &Script, quality: u8) -> anyhow::Result<Vec<Plan>> {
    anyhow::ensure!(
        !script.clients.is_empty() || !script.scenarios.is_empty(),
        "the script has no clients and no scenarios"
    );
    let mut plans = Vec::new();
    let mut explicit = Vec::new();
    for spec in &script.clients {
        explicit.push(spec.key_color.is_some());
        let index = plans.len();
        let name = spec
            .name
            .clone()
            .unwrap_or_else(|| format!("client-{index}"));
        let join = spec.join_s.unwrap_or(0.0);
        let Some(leave) = spec.leave_s else {
            anyhow::bail!("client {name}: needs leave_s");
        };
        let seed = spec.seed.unwrap_or(index as u64 + 1);
        plans.push(plan(script, spec, index, name, seed, join, leave, quality)?);
    }
    for scenario in &script.scenarios {
        let schedule = schedule(scenario)?;
        anyhow::ensure!(
            plans.len() + schedule.len() <= MAX_CLIENTS,
            "scenario {}: the run would plan more than {MAX_CLIENTS} clients",
            scenario.name
        );
        for (i, (client, join, leave)) in schedule.into_iter().enumerate() {
            explicit.push(scenario.client.key_color.is_some());
            let index = plans.len();
            // A client of a ramp that rejoins is the same camera (seed) under a new name.
            let name = format!("{}-{i}", scenario.name);
            let (join, leave) = (scenario.start_s + join, scenario.start_s + leave);
            let seed = scenario.client.seed.unwrap_or(1) + client as u64;
            plans.push(plan(
                script,
                &scenario.client,
                index,
                name,
                seed,
                join,
                leave,
                quality,
            )?);
        }
    }
    assign_key_colors(&mut plans, &explicit);
    Ok(plans)
}

/// Gives each client without a key colour of its own the first colour of the default palette
/// that no client of its session connected at the same time has, so that a session does not
/// refuse it for a conflicting key. Where all are taken it takes its index's colour (and the
/// session says so).
fn assign_key_colors(plans: &mut [Plan], explicit: &[bool]) {
    use mrdome_model::chroma_key::palette::DEFAULT_PALETTE;
    let mut order: Vec<usize> = (0..plans.len()).collect();
    order.sort_by_key(|&i| (plans[i].join, i));
    let mut assigned: Vec<usize> = (0..plans.len()).filter(|&i| explicit[i]).collect();
    for i in order {
        if explicit[i] {
            continue;
        }
        let p = &plans[i];
        // A client is still connected for the drain after its leave time, and its close.
        let pad = DRAIN + Duration::from_secs(1);
        let taken: Vec<KeyColor> = assigned
            .iter()
            .map(|&j| &plans[j])
            .filter(|q| q.session == p.session && q.join < p.leave + pad && p.join < q.leave + pad)
            .map(|q| q.key_color)
            .collect();
        let free = DEFAULT_PALETTE.iter().find(|c| !taken.contains(c));
        plans[i].key_color = free.copied().unwrap_or_else(|| default_key(i));
        assigned.push(i);
    }
}

#[allow(clippy::too_many_arguments)] // one call per source of plans; a struct would only rename them
fn plan(
    script: &Script,
    spec: &ClientSpec,
    index: usize,
    name: String,
    seed: u64,
    join_s: f64,
    leave_s: f64,
    quality: u8,
) -> anyhow::Result<Plan> {
    anyhow::ensure!(
        join_s >= 0.0 && leave_s > join_s && leave_s.is_finite(),
        "client {name}: need 0 <= join_s < leave_s (got {join_s} and {leave_s})"
    );
    anyhow::ensure!(
        spec.fps > 0.0 && spec.fps <= 240.0,
        "client {name}: fps must be in (0, 240]"
    );
    match spec.behaviour {
        Behaviour::SlowReader { fraction } => anyhow::ensure!(
            fraction > 0.0 && fraction <= 1.0,
            "client {name}: a slow reader's fraction must be in (0, 1]"
        ),
        Behaviour::Churn {
            connected_s,
            away_s,
        } => anyhow::ensure!(
            connected_s > 0.0 && away_s >= 0.0 && connected_s.is_finite() && away_s.is_finite(),
            "client {name}: churn needs connected_s > 0 and away_s >= 0"
        ),
        Behaviour::FixedRate | Behaviour::OneInFlight => {}
    }
    anyhow::ensure!(
        spec.frames != Some(0),
        "client {name}: frames must be at least 1"
    );
    Ok(Plan {
        index,
        name,
        session: spec
            .session
            .clone()
            .unwrap_or_else(|| script.session.clone()),
        join: Duration::from_secs_f64(join_s),
        leave: Duration::from_secs_f64(leave_s),
        fps: spec.fps,
        size: spec.size,
        seed,
        key_color: spec.key_color.unwrap_or_else(|| default_key(index)),
        output: spec.output,
        quality,
        path: spec.path.clone(),
        controls: spec.controls.clone(),
        behaviour: spec.behaviour,
        frames: spec.frames,
    })
}

/// A scenario's clients as (client number, join, leave), seconds after the scenario starts.
pub fn schedule(scenario: &Scenario) -> anyhow::Result<Vec<(usize, f64, f64)>> {
    let name = &scenario.name;
    let finite = |v: f64| v.is_finite() && v >= 0.0;
    anyhow::ensure!(
        finite(scenario.start_s),
        "scenario {name}: start_s must be >= 0"
    );
    anyhow::ensure!(
        scenario.client.name.is_none()
            && scenario.client.join_s.is_none()
            && scenario.client.leave_s.is_none(),
        "scenario {name}: its client sets no name, join_s or leave_s (the executor does)"
    );
    let too_many = |n: usize| n > MAX_CLIENTS;
    match &scenario.executor {
        Executor::ConstantClients {
            clients,
            duration_s,
        } => {
            anyhow::ensure!(
                *clients >= 1 && !too_many(*clients),
                "scenario {name}: clients must be in 1..={MAX_CLIENTS}"
            );
            anyhow::ensure!(
                finite(*duration_s) && *duration_s > 0.0,
                "scenario {name}: duration_s must be positive"
            );
            Ok((0..*clients).map(|i| (i, 0.0, *duration_s)).collect())
        }
        Executor::RampingClients {
            start_clients,
            stages,
        } => {
            anyhow::ensure!(!stages.is_empty(), "scenario {name}: a ramp needs stages");
            for (i, s) in stages.iter().enumerate() {
                anyhow::ensure!(
                    finite(s.duration_s),
                    "scenario {name}: stage {i}'s duration_s must be >= 0"
                );
                anyhow::ensure!(
                    !too_many(s.target),
                    "scenario {name}: stage {i}'s target is over {MAX_CLIENTS}"
                );
            }
            anyhow::ensure!(
                !too_many(*start_clients),
                "scenario {name}: start_clients is over {MAX_CLIENTS}"
            );
            Ok(ramp_schedule(*start_clients, stages))
        }
        Executor::JoinRate {
            rate_per_s,
            duration_s,
            stay_s,
        } => {
            anyhow::ensure!(
                rate_per_s.is_finite() && *rate_per_s > 0.0,
                "scenario {name}: rate_per_s must be positive"
            );
            anyhow::ensure!(
                finite(*duration_s) && finite(*stay_s) && *stay_s > 0.0,
                "scenario {name}: duration_s must be >= 0 and stay_s positive"
            );
            anyhow::ensure!(
                duration_s * rate_per_s <= MAX_CLIENTS as f64,
                "scenario {name}: {} joins is over {MAX_CLIENTS}",
                duration_s * rate_per_s
            );
            // Every join strictly before the end (a product rounded up would add one).
            Ok((0..=MAX_CLIENTS)
                .map(|k| (k, k as f64 / rate_per_s))
                .take_while(|(_, join)| join < duration_s)
                .map(|(k, join)| (k, join, join + stay_s))
                .collect())
        }
    }
}

/// Client `i` is connected while the ramp's count is at least `i + 1`: it joins when a rising
/// stage passes that level and leaves when a falling one drops below it. The count moves
/// linearly within a stage (a stage of no duration jumps). Clients still connected at the end
/// leave then. Output is in order of joining.
pub fn ramp_schedule(start_clients: usize, stages: &[Stage]) -> Vec<(usize, f64, f64)> {
    let most = stages
        .iter()
        .map(|s| s.target)
        .max()
        .unwrap_or(0)
        .max(start_clients);
    // The join time of each client while it is connected.
    let mut joined: Vec<Option<f64>> = (0..most)
        .map(|i| (i < start_clients).then_some(0.0))
        .collect();
    let mut out = Vec::new();
    let (mut t0, mut c0) = (0.0_f64, start_clients as f64);
    for stage in stages {
        let (t1, c1) = (t0 + stage.duration_s, stage.target as f64);
        let at = |level: f64| {
            if (c1 - c0).abs() < f64::EPSILON {
                t0
            } else {
                t0 + (level - c0) / (c1 - c0) * stage.duration_s
            }
        };
        if c1 > c0 {
            for (i, j) in joined.iter_mut().enumerate() {
                let level = (i + 1) as f64;
                if c0 < level && level <= c1 && j.is_none() {
                    *j = Some(at(level));
                }
            }
        } else if c1 < c0 {
            // Highest first: the last to join leaves first.
            for i in (0..most).rev() {
                let level = (i + 1) as f64;
                if c1 < level
                    && level <= c0
                    && let Some(join) = joined[i].take()
                    && at(level) > join
                {
                    out.push((i, join, at(level)));
                }
            }
        }
        (t0, c0) = (t1, c1);
    }
    for (i, j) in joined.iter().enumerate() {
        if let Some(join) = j
            && *join < t0
        {
            out.push((i, *join, t0));
        }
    }
    out.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
    out
}

/// Runs every plan, each started by `run` at `start` plus its join time (tokio's clock), and
/// returns their records in the plans' order.
pub async fn launch<F, Fut>(
    plans: Vec<Plan>,
    start: tokio::time::Instant,
    run: F,
) -> Vec<ClientRecord>
where
    F: Fn(Plan) -> Fut,
    Fut: Future<Output = ClientRecord> + Send + 'static,
{
    let tasks: Vec<_> = plans
        .into_iter()
        .map(|plan| {
            let name = plan.name.clone();
            let join = start + plan.join;
            let client = run(plan);
            let task = tokio::spawn(async move {
                tokio::time::sleep_until(join).await;
                client.await
            });
            (name, task)
        })
        .collect();
    let mut records = Vec::new();
    for (name, task) in tasks {
        records.push(task.await.unwrap_or_else(|err| {
            let mut record = ClientRecord::named(&name);
            record.errors.push(format!("client task failed: {err}"));
            record
        }));
    }
    records
}

#[cfg(test)]
mod tests {
    use std::sync::{Arc, Mutex, PoisonError};

    use super::*;

    fn stage(duration_s: f64, target: usize) -> Stage {
        Stage { duration_s, target }
    }

    #[test]
    fn a_ramp_joins_at_each_level_and_the_last_in_leaves_first() {
        let s = ramp_schedule(
            0,
            &[
                stage(10.0, 4),
                stage(10.0, 4),
                stage(5.0, 0),
                stage(0.0, 2),
                stage(5.0, 2),
            ],
        );
        assert_eq!(
            s,
            vec![
                (0, 2.5, 23.75),
                (1, 5.0, 22.5),
                (2, 7.5, 21.25),
                (3, 10.0, 20.0),
                // A stage of no duration jumps: two rejoin at 25 and stay to the end.
                (0, 25.0, 30.0),
                (1, 25.0, 30.0),
            ]
        );
    }

    #[test]
    fn a_ramp_from_a_start_count_keeps_those_clients_from_zero() {
        let s = ramp_schedule(2, &[stage(4.0, 1)]);
        // Client 1 leaves as the ramp starts down: it was never connected.
        assert_eq!(s, vec![(0, 0.0, 4.0)]);
    }

    fn scenario(executor: Executor) -> Scenario {
        Scenario {
            name: "s".into(),
            start_s: 1.0,
            executor,
            client: ClientSpec::default(),
        }
    }

    #[test]
    fn each_executor_plans_its_clients_and_bad_ones_are_refused() -> anyhow::Result<()> {
        let rate = Executor::JoinRate {
            rate_per_s: 2.0,
            duration_s: 2.0,
            stay_s: 3.0,
        };
        assert_eq!(
            schedule(&scenario(rate))?,
            vec![(0, 0.0, 3.0), (1, 0.5, 3.5), (2, 1.0, 4.0), (3, 1.5, 4.5)]
        );
        let awkward = Executor::JoinRate {
            rate_per_s: 30.0,
            duration_s: 8.3,
            stay_s: 1.0,
        };
        assert_eq!(schedule(&scenario(awkward))?.len(), 249);
        let script = Script {
            scenarios: vec![scenario(Executor::ConstantClients {
                clients: 3,
                duration_s: 5.0,
            })],
            ..Script::default()
        };
        let plans = plans(&script, 80)?;
        assert_eq!(plans.len(), 3);
        assert!(plans.iter().all(|p| p.join == Duration::from_secs(1)));
        assert_eq!(plans[2].leave, Duration::from_secs(6));
        assert_ne!(plans[0].key_color, plans[1].key_color);
        let bad = [
            Executor::ConstantClients {
                clients: 0,
                duration_s: 1.0,
            },
            Executor::JoinRate {
                rate_per_s: 1e9,
                duration_s: 10.0,
                stay_s: 1.0,
            },
            Executor::RampingClients {
                start_clients: 0,
                stages: vec![],
            },
        ];
        for executor in bad {
            let err = schedule(&scenario(executor.clone()));
            assert!(err.is_err(), "{executor:?} was accepted");
        }
        Ok(())
    }

    #[test]
    fn clients_connected_together_get_different_keys() -> anyhow::Result<()> {
        let group = |name: &str, start_s: f64, clients: usize| Scenario {
            name: name.into(),
            start_s,
            executor: Executor::ConstantClients {
                clients,
                duration_s: 10.0,
            },
            client: ClientSpec::default(),
        };
        let script = Script {
            scenarios: vec![
                group("early", 0.0, 4),
                group("late", 13.0, 4),
                group("both", 5.0, 2),
            ],
            ..Script::default()
        };
        let plans = plans(&script, 80)?;
        for p in &plans {
            for q in &plans {
                // Connected together, the drain after a leave and the close included.
                let pad = DRAIN + Duration::from_secs(1);
                let together = p.join < q.leave + pad && q.join < p.leave + pad;
                if p.index != q.index && together {
                    assert_ne!(p.key_color, q.key_color, "{} and {}", p.name, q.name);
                }
            }
        }
        Ok(())
    }

    /// The clients join at the times the stages say, on tokio's paused clock.
    #[tokio::test(start_paused = true)]
    async fn the_ramping_executor_joins_clients_when_its_stages_say() -> anyhow::Result<()> {
        let script = Script {
            scenarios: vec![Scenario {
                name: "ramp".into(),
                start_s: 0.5,
                executor: Executor::RampingClients {
                    start_clients: 0,
                    stages: vec![stage(3.0, 3), stage(2.0, 3), stage(1.0, 0)],
                },
                client: ClientSpec::default(),
            }],
            ..Script::default()
        };
        let plans = plans(&script, 80)?;
        let start = tokio::time::Instant::now();
        let joins = Arc::new(Mutex::new(Vec::new()));
        let seen = Arc::clone(&joins);
        launch(plans, start, move |plan| {
            let seen = Arc::clone(&seen);
            async move {
                let at = start.elapsed();
                seen.lock()
                    .unwrap_or_else(PoisonError::into_inner)
                    .push((plan.name.clone(), at));
                ClientRecord::named(&plan.name)
            }
        })
        .await;
        let joins = joins.lock().unwrap_or_else(PoisonError::into_inner).clone();
        let ms = |name: &str| {
            joins
                .iter()
                .find(|(n, _)| n == name)
                .map(|(_, at)| at.as_millis())
        };
        assert_eq!(ms("ramp-0"), Some(1500));
        assert_eq!(ms("ramp-1"), Some(2500));
        assert_eq!(ms("ramp-2"), Some(3500));
        assert_eq!(joins.len(), 3);
        Ok(())
    }
}
