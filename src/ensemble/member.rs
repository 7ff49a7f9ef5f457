//! One ensemble member's episode (the reference's `test_one_case`, spec §4.1).

use serde::Serialize;

use super::MemberConfig;
use crate::error::Result;
use crate::grid::{Action, Pos};
use crate::instance::Instance;
use crate::network::{NetOutput, Policy, StepInput};
use crate::observe::{observe, GoalFields, Occupancy};
use crate::record::log::{StepLog, Tee};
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
    /// Set when the ensemble ended this member early (early stop or time limit).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cut: Option<Cut>,
    /// Every step, when the solve was asked to log them (for recordings without a replay).
    #[serde(skip)]
    pub log: Option<StepLog>,
}

/// Why a member's episode was cut short by the ensemble (not by the member itself).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Cut {
    /// Lockstep early stop: after step `decided_at` (1-based count of steps) member `by_member`
    /// (an index in the ensemble's member list) had succeeded, so this member could no longer be
    /// selected; its state is the one after `decided_at` steps.
    NotNeeded { decided_at: usize, by_member: usize },
    /// The solve's time limit ran out before this member finished.
    TimeLimit,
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
    let mut state = MemberState::new(instance, fields, config, max_steps);
    policy.reset(instance.num_agents());
    while state.live() {
        state.network_step(policy)?;
        state.advance(observer);
    }
    Ok(state.finish())
}

/// One member's episode as a state machine, so that an ensemble can advance its members in
/// lockstep: [`MemberState::live`] → the network's output for this member (e.g. through
/// [`MemberState::network_step`]) → [`MemberState::advance`] → … → [`MemberState::finish`].
pub struct MemberState<'a> {
    instance: &'a Instance,
    fields: &'a GoalFields,
    max_steps: usize,
    pos: Vec<Pos>,
    next: Vec<Pos>,
    occupancy: Occupancy,
    obs: Vec<f32>,
    last_act: Vec<Option<Action>>,
    act: Vec<Action>,
    executed: Vec<Action>,
    reasons: Vec<Reason>,
    net: NetOutput,
    settings: InferSettings,
    infer: Option<InferScratch>,
    history: History,
    report: InferReport,
    plain_report: PlainReport,
    trajectory: Vec<Vec<Pos>>,
    num_comm: u64,
    stopped: Option<Stopped>,
    done: bool,
    cut: Option<Cut>,
    log: Option<StepLog>,
    /// Hidden state for batched (native) evaluation; unused with a [`Policy`].
    pub hidden: Vec<f32>,
    /// Seconds spent in [`MemberState::advance`] (strategies and bookkeeping).
    pub strategy_seconds: f64,
}

impl<'a> MemberState<'a> {
    pub fn new(
        instance: &'a Instance,
        fields: &'a GoalFields,
        config: &MemberConfig,
        max_steps: usize,
    ) -> MemberState<'a> {
        let grid = &*instance.grid;
        let n = instance.num_agents();
        let pos = instance.starts.clone();
        let mut occupancy = Occupancy::new(grid);
        occupancy.set(grid, &pos);
        MemberState {
            instance,
            fields,
            max_steps,
            next: Vec::with_capacity(n),
            occupancy,
            obs: Vec::new(),
            last_act: vec![None; n],
            act: Vec::with_capacity(n),
            executed: Vec::with_capacity(n),
            reasons: Vec::with_capacity(n),
            net: NetOutput::default(),
            settings: InferSettings {
                guidance: config.guidance,
                radius: config.radius,
                aep: config.escape,
            },
            infer: config.step_infer.then(|| InferScratch::new(grid, n)),
            history: History::new(n),
            report: InferReport::default(),
            plain_report: PlainReport {
                forced_stay: Vec::new(),
            },
            trajectory: vec![pos.clone()],
            pos,
            num_comm: 0,
            stopped: None,
            done: false,
            cut: None,
            log: None,
            hidden: Vec::new(),
            strategy_seconds: 0.0,
        }
    }

    /// Whether another step is to be taken. At least one step is always taken, even if every
    /// agent starts on its goal (spec §5).
    pub fn live(&self) -> bool {
        !self.done
            && self.stopped.is_none()
            && self.cut.is_none()
            && self.trajectory.len() <= self.max_steps
    }

    /// Steps executed so far.
    pub fn steps(&self) -> usize {
        self.trajectory.len() - 1
    }

    /// All agents on their goals after the last step.
    pub fn succeeded(&self) -> bool {
        self.pos == self.instance.goals
    }

    pub fn positions(&self) -> &[Pos] {
        &self.pos
    }

    pub fn occupancy(&self) -> &Occupancy {
        &self.occupancy
    }

    pub fn last_act(&self) -> &[Option<Action>] {
        &self.last_act
    }

    /// Ends the episode here (see [`Cut`]).
    pub fn cut(&mut self, cut: Cut) {
        self.cut = Some(cut);
    }

    /// The parts a batched network step needs: positions, occupancy, last actions, and the
    /// hidden state and output to fill.
    pub fn batch_parts(
        &mut self,
    ) -> (
        &[Pos],
        &Occupancy,
        &[Option<Action>],
        &mut Vec<f32>,
        &mut NetOutput,
    ) {
        (
            &self.pos,
            &self.occupancy,
            &self.last_act,
            &mut self.hidden,
            &mut self.net,
        )
    }

    /// Builds the observations and runs `policy` for the current step.
    pub fn network_step(&mut self, policy: &mut dyn Policy) -> Result<()> {
        observe(self.fields, &self.pos, &self.occupancy, &mut self.obs);
        policy.step(
            &StepInput {
                grid: &self.instance.grid,
                obs: &self.obs,
                last_act: &self.last_act,
                pos: &self.pos,
                occupancy: &self.occupancy,
            },
            &mut self.net,
        )
    }

    /// Keeps a copy of every following step in the finished run ([`MemberRun::log`]).
    pub fn keep_log(&mut self) {
        self.log.get_or_insert_with(StepLog::default);
    }

    /// The decision loop for the current step, from the network output already in place.
    pub fn advance(&mut self, observer: &mut dyn StepObserver) {
        match self.log.take() {
            Some(mut log) => {
                self.advance_with(&mut Tee(observer, &mut log));
                self.log = Some(log);
            }
            None => self.advance_with(observer),
        }
    }

    fn advance_with(&mut self, observer: &mut dyn StepObserver) {
        let started = std::time::Instant::now();
        let grid = &*self.instance.grid;
        let goals = &self.instance.goals;
        let t = self.trajectory.len() - 1;
        let net = &self.net;
        let (conflicts, escapes) = match self.infer.as_mut() {
            Some(scratch) => {
                let r = infer_step(
                    grid,
                    &self.pos,
                    goals,
                    &net.q,
                    self.settings,
                    scratch,
                    &mut self.history,
                    &mut self.next,
                    &mut self.act,
                    &mut self.report,
                );
                if let Err(stuck) = r {
                    let reason = format!("step {t}: {stuck} (spec quirk Q2)");
                    observer.on_stopped(&StoppedRecord {
                        t,
                        positions: &self.pos,
                        q_values: &net.q,
                        greedy_actions: &net.greedy,
                        last_act_in: &self.last_act,
                        reason: &reason,
                    });
                    self.stopped = Some(Stopped { step: t, reason });
                    self.strategy_seconds += started.elapsed().as_secs_f64();
                    return;
                }
                infer_reasons(&self.report, &self.pos, &self.next, &mut self.reasons)
            }
            None => {
                plain_step(
                    grid,
                    &self.pos,
                    &net.greedy,
                    &mut self.next,
                    &mut self.plain_report,
                );
                self.act.clear();
                self.act.extend_from_slice(&net.greedy);
                self.reasons.clear();
                self.reasons
                    .extend(self.plain_report.forced_stay.iter().map(|&f| {
                        if f {
                            Reason::ForcedStay
                        } else {
                            Reason::Network
                        }
                    }));
                (0, 0)
            }
        };
        self.executed.clear();
        self.executed.extend(
            self.pos
                .iter()
                .zip(&self.next)
                .map(|(&a, &b)| Action::between(a, b).expect("resolution produces unit moves")),
        );
        observer.on_step(&StepRecord {
            t,
            positions: &self.pos,
            q_values: &net.q,
            greedy_actions: &net.greedy,
            last_act_in: &self.last_act,
            last_act_out: &self.act,
            executed_moves: &self.executed,
            next: &self.next,
            reasons: &self.reasons,
            comm_pairs: &net.comm_pairs,
            conflicts,
            escapes,
        });
        self.num_comm += net.comm_pairs.len() as u64;
        std::mem::swap(&mut self.pos, &mut self.next);
        self.occupancy.set(grid, &self.pos);
        for (l, &a) in self.last_act.iter_mut().zip(&self.act) {
            *l = Some(a);
        }
        self.trajectory.push(self.pos.clone());
        self.done = self.pos == *goals;
        self.strategy_seconds += started.elapsed().as_secs_f64();
    }

    /// Time of the `step_infer` phases so far (zero for the plain step).
    pub fn step_seconds(&self) -> crate::step::StepSeconds {
        self.infer.as_ref().map(|s| s.seconds).unwrap_or_default()
    }

    pub fn finish(self) -> MemberRun {
        let goals = &self.instance.goals;
        let arrived = crate::solution::arrived(&self.pos, goals);
        MemberRun {
            success: self.pos == *goals,
            steps: self.trajectory.len() - 1,
            num_comm: self.num_comm,
            arrived,
            trajectory: self.trajectory,
            stopped: self.stopped,
            cut: self.cut,
            log: self.log,
        }
    }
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
