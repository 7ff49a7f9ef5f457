//! Benchmark suites: solve every instance of a setting, validate, and summarise the numbers the
//! EPH paper reports (success rate, episode length with failures counted at the cap, sum of
//! costs) together with speed (wall time per instance, agent-steps per second, the network's
//! share of the time).

use std::time::Instant;

use serde::Serialize;

use crate::ensemble::Backend;
use crate::error::Result;
use crate::planner::{Planner, Problem, SolveOptions};

/// One instance's result.
#[derive(Clone, Debug, Serialize)]
pub struct InstanceResult {
    pub name: String,
    pub agents: usize,
    pub success: bool,
    /// Makespan of the selected plan; the cap for failures (as the paper counts them).
    pub episode_length: usize,
    pub sum_of_costs: usize,
    pub makespan_lower_bound: u32,
    pub seconds: f64,
    /// Process CPU time (user + system) of the solve: with one thread, the work itself, less
    /// disturbed than wall time by other processes on a shared machine.
    pub cpu_seconds: f64,
    /// Σ over members of agents × steps executed.
    pub agent_steps: u64,
    pub member_steps: u64,
    pub network_seconds: f64,
    pub strategy_seconds: f64,
    pub time_limited: bool,
    /// Failures only: the agents that the closest member left off goal, and how many of them
    /// are walled in by agents parked on their goals (`solution::diagnose`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub left: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub walled_in: Option<usize>,
    /// Set when LaCAM finished the plan (`SolveOptions::finish`): every member failed (then
    /// `left` and `walled_in` describe the members' own closest episode), or it was shorter than
    /// the ensemble's plan (`finish.shortened`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub finish: Option<crate::ensemble::finish::Finish>,
    /// Leave-one-out passes (self passes included) over all member steps, before sharing: the
    /// ONNX graph's K summed (native engine only).
    pub passes: Option<u64>,
    /// Agent evaluations the native engine needed / agents over all member steps.
    pub shared_agent_fraction: Option<f64>,
    /// The native engine's counters and time split (native engine only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub network_profile: Option<crate::network::native::NetStats>,
    /// Each model's own result, where it is known exactly (several models, run with
    /// `per_model` or the full ensemble; see `Outcome::model_selection`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub per_model: Option<Vec<ModelResult>>,
}

/// What one model of a multi-model ensemble alone gives on an instance.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct ModelResult {
    pub success: bool,
    /// Makespan of the model's own selection; the cap for failures.
    pub episode_length: usize,
}

/// A setting's numbers for one model of a multi-model ensemble, alone.
#[derive(Clone, Debug, Serialize)]
pub struct ModelSummary {
    pub model: usize,
    pub success_rate: f64,
    pub mean_episode_length: f64,
    pub mean_el_over_lower_bound: f64,
}

/// A setting's summary (the JSON `settings` entries).
#[derive(Clone, Debug, Serialize)]
pub struct SettingSummary {
    pub name: String,
    pub backend: Backend,
    pub instances: usize,
    pub agents: usize,
    pub max_steps: usize,
    pub success_rate: f64,
    pub mean_episode_length: f64,
    pub mean_sum_of_costs: f64,
    pub mean_makespan_lower_bound: f64,
    /// Mean over instances of episode length / makespan lower bound.
    pub mean_el_over_lower_bound: f64,
    pub mean_seconds: f64,
    pub median_seconds: f64,
    pub median_cpu_seconds: f64,
    pub agent_steps_per_second: f64,
    /// Milliseconds per member step (wall time / member steps).
    pub ms_per_member_step: f64,
    /// Mean leave-one-out passes per member step (K), where known.
    pub mean_passes_per_step: Option<f64>,
    /// Wall microseconds per pass (wall time / Σ K), where known.
    pub us_per_pass: Option<f64>,
    /// Network time / wall time.
    pub network_share: f64,
    /// Strategy time (A*, resolution, AEP, bookkeeping, summed over members) / wall time.
    pub strategy_share: f64,
    pub time_limited: usize,
    /// Failed instances whose closest member leaves at least one agent walled in.
    pub failures_walled_in: usize,
    /// Instances that LaCAM finished after every member failed (counted as successes).
    pub finished: usize,
    /// Instances where LaCAM's continuation was shorter than the ensemble's successful plan.
    pub shortened: usize,
    /// Each model alone, where every instance has [`InstanceResult::per_model`].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub per_model: Option<Vec<ModelSummary>>,
    pub results: Vec<InstanceResult>,
}

/// Solves one problem and measures it (the planner validates the plan).
pub fn run_instance(
    planner: &Planner,
    problem: &Problem,
    options: &SolveOptions,
) -> Result<InstanceResult> {
    let started = Instant::now();
    let cpu0 = cpu_seconds();
    let out = planner.solve(problem, options)?;
    let seconds = started.elapsed().as_secs_f64();
    let cpu = cpu_seconds() - cpu0;
    let n = problem.instance().num_agents();
    let member_steps: u64 = out.runs.iter().map(|r| r.steps as u64).sum();
    let net = &out.profile.net;
    let models = planner.models().len();
    let per_model = (models > 1 && (options.per_model || options.full_ensemble)).then(|| {
        (0..models)
            .map(|m| match out.model_selection(m) {
                Some(k) => ModelResult {
                    success: true,
                    episode_length: out.runs[k].steps,
                },
                None => ModelResult {
                    success: false,
                    episode_length: out.max_steps,
                },
            })
            .collect()
    });
    Ok(InstanceResult {
        name: problem.instance().name.clone(),
        agents: n,
        success: out.solution.success,
        episode_length: if out.solution.success {
            out.solution.makespan
        } else {
            out.max_steps
        },
        sum_of_costs: out.solution.sum_of_costs,
        makespan_lower_bound: problem.makespan_lower_bound(),
        seconds,
        cpu_seconds: cpu,
        agent_steps: member_steps * n as u64,
        member_steps,
        network_seconds: out.profile.network,
        strategy_seconds: out.profile.strategies,
        time_limited: out.time_limited,
        left: out.solution.diagnosis.as_ref().map(|d| d.left.len()),
        walled_in: out.solution.diagnosis.as_ref().map(|d| d.walled_in()),
        finish: out.solution.finish.clone(),
        passes: (net.passes_unshared > 0).then_some(net.passes_unshared),
        shared_agent_fraction: (net.agents > 0)
            .then(|| net.agent_evaluations as f64 / net.agents as f64),
        network_profile: (net.member_steps > 0).then(|| net.clone()),
        per_model,
    })
}

fn mean(v: impl Iterator<Item = f64>) -> f64 {
    let (s, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    if n == 0 {
        0.0
    } else {
        s / n as f64
    }
}

/// Median (mean of the middle two for an even count).
pub fn median(v: &[f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let m = s.len() / 2;
    if s.len() % 2 == 1 {
        s[m]
    } else {
        (s[m - 1] + s[m]) / 2.0
    }
}

/// Summarises a setting's results.
pub fn summarise(
    name: &str,
    backend: Backend,
    max_steps: usize,
    results: Vec<InstanceResult>,
) -> SettingSummary {
    let k = results.len();
    let wall: f64 = results.iter().map(|r| r.seconds).sum();
    let div = |x: f64| if wall > 0.0 { x / wall } else { 0.0 };
    let secs: Vec<f64> = results.iter().map(|r| r.seconds).collect();
    SettingSummary {
        name: name.to_string(),
        backend,
        instances: k,
        agents: results.first().map_or(0, |r| r.agents),
        max_steps,
        success_rate: mean(results.iter().map(|r| r.success as u8 as f64)),
        mean_episode_length: mean(results.iter().map(|r| r.episode_length as f64)),
        mean_sum_of_costs: mean(results.iter().map(|r| r.sum_of_costs as f64)),
        mean_makespan_lower_bound: mean(results.iter().map(|r| r.makespan_lower_bound as f64)),
        mean_el_over_lower_bound: mean(
            results
                .iter()
                .map(|r| r.episode_length as f64 / (r.makespan_lower_bound.max(1)) as f64),
        ),
        mean_seconds: mean(secs.iter().copied()),
        median_seconds: median(&secs),
        median_cpu_seconds: median(&results.iter().map(|r| r.cpu_seconds).collect::<Vec<_>>()),
        agent_steps_per_second: div(results.iter().map(|r| r.agent_steps as f64).sum()),
        ms_per_member_step: {
            let ms: u64 = results.iter().map(|r| r.member_steps).sum();
            if ms > 0 {
                wall * 1e3 / ms as f64
            } else {
                0.0
            }
        },
        mean_passes_per_step: {
            let ms: u64 = results.iter().map(|r| r.member_steps).sum();
            let k: Option<u64> = results.iter().map(|r| r.passes).sum();
            k.filter(|_| ms > 0).map(|k| k as f64 / ms as f64)
        },
        us_per_pass: {
            let k: Option<u64> = results.iter().map(|r| r.passes).sum();
            k.filter(|&k| k > 0).map(|k| wall * 1e6 / k as f64)
        },
        network_share: div(results.iter().map(|r| r.network_seconds).sum()),
        strategy_share: div(results.iter().map(|r| r.strategy_seconds).sum()),
        time_limited: results.iter().filter(|r| r.time_limited).count(),
        failures_walled_in: results
            .iter()
            .filter(|r| !r.success && r.walled_in.is_some_and(|w| w > 0))
            .count(),
        finished: results
            .iter()
            .filter(|r| r.finish.as_ref().is_some_and(|f| f.shortened.is_none()))
            .count(),
        shortened: results
            .iter()
            .filter(|r| r.finish.as_ref().is_some_and(|f| f.shortened.is_some()))
            .count(),
        per_model: per_model_summary(&results),
        results,
    }
}

fn per_model_summary(results: &[InstanceResult]) -> Option<Vec<ModelSummary>> {
    let rows: Vec<&[ModelResult]> = results
        .iter()
        .map(|r| r.per_model.as_deref())
        .collect::<Option<_>>()?;
    let models = rows.first()?.len();
    Some(
        (0..models)
            .map(|m| ModelSummary {
                model: m,
                success_rate: mean(rows.iter().map(|r| r[m].success as u8 as f64)),
                mean_episode_length: mean(rows.iter().map(|r| r[m].episode_length as f64)),
                mean_el_over_lower_bound: mean(results.iter().zip(&rows).map(|(x, r)| {
                    r[m].episode_length as f64 / (x.makespan_lower_bound.max(1)) as f64
                })),
            })
            .collect(),
    )
}

/// The EPH paper's structured-map results (Table II), as listed in
/// `shared/benchmarks/eph-testsets/README.md`: (setting, EL, SR).
pub const PAPER_TABLE: [(&str, f64, f64); 10] = [
    ("den312d_4agents", 79.05, 1.0),
    ("den312d_8agents", 91.42, 1.0),
    ("den312d_16agents", 104.87, 1.0),
    ("den312d_32agents", 110.78, 1.0),
    ("den312d_64agents", 121.66, 1.0),
    ("warehouse_4agents", 134.56, 1.0),
    ("warehouse_8agents", 151.94, 1.0),
    ("warehouse_16agents", 164.05, 1.0),
    ("warehouse_32agents", 176.35, 1.0),
    ("warehouse_64agents", 189.58, 1.0),
];

/// The paper's (EL, SR) for a setting name, if it has them.
pub fn paper(setting: &str) -> Option<(f64, f64)> {
    PAPER_TABLE
        .iter()
        .find(|(n, ..)| *n == setting)
        .map(|&(_, el, sr)| (el, sr))
}

/// What the machine was doing (for the JSON): CPU model, cores, load averages.
#[derive(Clone, Debug, Serialize)]
pub struct Machine {
    pub cpu: String,
    pub cores: usize,
    pub threads: Option<usize>,
    pub load_average_start: String,
    pub load_average_end: String,
}

pub fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|x| x.trim().to_string())
        })
        .unwrap_or_else(|| "unknown".into())
}

/// This process's CPU time (user + system) in seconds, 0 where unknown.
pub fn cpu_seconds() -> f64 {
    let Ok(s) = std::fs::read_to_string("/proc/self/stat") else {
        return 0.0;
    };
    let fields: Vec<&str> = s
        .rsplit(')')
        .next()
        .unwrap_or("")
        .split_whitespace()
        .collect();
    let tick = |i: usize| {
        fields
            .get(i)
            .and_then(|x| x.parse::<f64>().ok())
            .unwrap_or(0.0)
    };
    (tick(11) + tick(12)) / 100.0
}

pub fn load_average() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_default()
}
