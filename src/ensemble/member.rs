//! One ensemble member's episode (the reference's `test_one_case`, spec §4.1).

use serde::Serialize;

use super::MemberConfig;
use crate::error::Result;
use crate::grid::{Action, Pos};
use crate::instance::Instance;
use crate::network::{NetOutput, Policy, StepInput};
use crate::observe::{observe, GoalFields, Occupancy};
use crate::record::{Reason, StepObserver, StepRecord, StoppedRecord};
use crate::step::plain::{plain_step, PlainReport};
use crate::step::{infer_step, InferReport, InferScratch, InferSettings};
use crate::strategies::history::History;

/// Why a member ended before success or the step cap.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct Stopped {
    /// The step (0-based) that could not be completed.
    pub step: usize,
    pub reason: String,
}

/// The outcome of one member's rollout.
#[derive(Clone, Debug, Serialize)]
pub struct MemberRun {
    pub success: bool,
    /// Steps executed (= makespan on success).
    pub steps: usize,
    /// Σ over steps of the true entries of the communication mask.
    pub num_comm: u64,
    /// Agents on their goals at the end.
    pub arrived: usize,
    /// Positions at t = 0..=steps, `[t][agent]`.
    #[serde(skip)]
    pub trajectory: Vec<Vec<Pos>>,
    /// Set when the member ended early (the reference would never finish that step).
    pub stopped: Option<Stopped>,
}

/// Runs one member until all agents are on their goals together or `max_steps` steps ran.
pub fn run_member(
    instance: &Instance,
    fields: &GoalFields,
    config: &MemberConfig,
    max_steps: usize,
    policy: &mut dyn Policy,
    observer: &mut dyn StepObserver,
) -> Result<MemberRun> {
    let grid = &*instance.grid;
    let goals = &instance.goals;
    let n = instance.num_agents();
    let mut pos = instance.starts.clone();
    let mut next = Vec::with_capacity(n);
    let mut occupancy = Occupancy::new(grid);
    occupancy.set(grid, &pos);
    let mut obs = Vec::new();
    let mut last_act: Vec<Option<Action>> = vec![None; n];
    let mut act: Vec<Action> = Vec::with_capacity(n);
    let mut executed: Vec<Action> = Vec::with_capacity(n);
    let mut reasons: Vec<Reason> = Vec::with_capacity(n);
    let mut net = NetOutput::default();
    let settings = InferSettings {
        guidance: config.guidance,
        radius: config.radius,
        aep: config.escape,
    };
    let mut infer = config.step_infer.then(|| InferScratch::new(grid, n));
    let mut history = History::new(n);
    let mut report = InferReport::default();
    let mut plain_report = PlainReport {
        forced_stay: Vec::new(),
    };
    let mut trajectory = vec![pos.clone()];
    let mut num_comm = 0u64;
    let mut stopped = None;
    let mut done = false;
    policy.reset(n);
    // At least one step is always taken, even if every agent starts on its goal (spec §5).
    while !done && trajectory.len() <= max_steps {
        let t = trajectory.len() - 1;
        observe(fields, &pos, &occupancy, &mut obs);
        policy.step(
            &StepInput {
                grid,
                obs: &obs,
                last_act: &last_act,
                pos: &pos,
                occupancy: &occupancy,
            },
            &mut net,
        )?;
        let (conflicts, escapes) = match infer.as_mut() {
            Some(scratch) => {
                let r = infer_step(
                    grid,
                    &pos,
                    goals,
                    &net.q,
                    settings,
                    scratch,
                    &mut history,
                    &mut next,
                    &mut act,
                    &mut report,
                );
                if let Err(stuck) = r {
                    let reason = format!(
                        "conflict resolution cannot finish step {t}: {stuck} (the reference loops forever here, spec quirk Q2)"
                    );
                    observer.on_stopped(&StoppedRecord {
                        t,
                        positions: &pos,
                        q_values: &net.q,
                        greedy_actions: &net.greedy,
                        last_act_in: &last_act,
                        reason: &reason,
                    });
                    stopped = Some(Stopped { step: t, reason });
                    break;
                }
                infer_reasons(&report, &pos, &next, &mut reasons)
            }
            None => {
                plain_step(grid, &pos, &net.greedy, &mut next, &mut plain_report);
                act.clear();
                act.extend_from_slice(&net.greedy);
                reasons.clear();
                reasons.extend(plain_report.forced_stay.iter().map(|&f| {
                    if f {
                        Reason::ForcedStay
                    } else {
                        Reason::Network
                    }
                }));
                (0, 0)
            }
        };
        executed.clear();
        executed.extend(
            pos.iter()
                .zip(&next)
                .map(|(&a, &b)| Action::between(a, b).expect("resolution produces unit moves")),
        );
        observer.on_step(&StepRecord {
            t,
            positions: &pos,
            q_values: &net.q,
            greedy_actions: &net.greedy,
            last_act_in: &last_act,
            last_act_out: &act,
            executed_moves: &executed,
            next: &next,
            reasons: &reasons,
            comm_pairs: &net.comm_pairs,
            conflicts,
            escapes,
        });
        num_comm += net.comm_pairs.len() as u64;
        std::mem::swap(&mut pos, &mut next);
        occupancy.set(grid, &pos);
        for (l, &a) in last_act.iter_mut().zip(&act) {
            *l = Some(a);
        }
        trajectory.push(pos.clone());
        done = pos == *goals;
    }
    let arrived = pos.iter().zip(goals).filter(|(p, g)| p == g).count();
    Ok(MemberRun {
        success: pos == *goals,
        steps: trajectory.len() - 1,
        num_comm,
        arrived,
        trajectory,
        stopped,
    })
}

/// Why each agent moved, from what `step_infer` reports; returns (conflicts, escapes).
fn infer_reasons(
    report: &InferReport,
    pos: &[Pos],
    next: &[Pos],
    reasons: &mut Vec<Reason>,
) -> (usize, usize) {
    let first = &report.first;
    let mut conflicts = first.swap_rechoices + first.vertex_rechoices;
    let mut escapes = 0;
    reasons.clear();
    for a in 0..pos.len() {
        let mut r = if first.forced_stay[a] {
            Reason::ForcedStay
        } else if first.rechosen[a] {
            Reason::Rechosen
        } else if report.guided[a] {
            Reason::AstarGuidance
        } else {
            Reason::Network
        };
        if let Some(aep) = &report.aep {
            if aep.second.forced_stay[a] && next[a] == pos[a] {
                r = Reason::ForcedStay;
            } else if aep.escaped[a] {
                r = Reason::Escape;
            }
        }
        reasons.push(r);
    }
    if let Some(aep) = &report.aep {
        conflicts += aep.second.swap_rechoices + aep.second.vertex_rechoices;
        escapes = aep.escaped.iter().filter(|&&e| e).count();
    }
    (conflicts, escapes)
}
