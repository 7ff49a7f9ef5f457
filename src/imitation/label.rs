//! Expert labels: the first step of a LaCAM plan from the current joint configuration.
//!
//! Replanning at every visited state is the DAgger labelling rule. A plan is kept while the
//! rollout follows it (the remaining plan is still a valid plan from the state reached), so a
//! policy that imitates well needs few searches. The search is limited by node count, not by
//! time, so labels are reproducible.

use crate::expert::lacam::{lacam, Limits};
use crate::grid::{Action, Grid, Pos};
use crate::observe::GoalFields;

/// Labels for one state.
pub struct Label<'a> {
    /// The expert's action per agent.
    pub actions: &'a [Action],
    /// Steps until each agent is on its goal for good, in the expert's plan.
    pub cost_to_go: &'a [u32],
}

/// Keeps the current expert plan and answers label queries.
pub struct Labeller {
    max_nodes: usize,
    fresh_ties: bool,
    seed: u64,
    plan: Vec<Vec<Pos>>,
    /// Per agent, the first plan index from which it stays on its goal.
    arrival: Vec<u32>,
    at: usize,
    actions: Vec<Action>,
    ctg: Vec<u32>,
    /// Searches run and searches that failed (limit hit).
    pub searches: u64,
    pub failures: u64,
}

impl Labeller {
    /// `fresh_ties`: see [`Limits::fresh_ties`].
    pub fn new(max_nodes: usize, fresh_ties: bool, seed: u64) -> Labeller {
        Labeller {
            max_nodes,
            fresh_ties,
            seed,
            plan: Vec::new(),
            arrival: Vec::new(),
            at: 0,
            actions: Vec::new(),
            ctg: Vec::new(),
            searches: 0,
            failures: 0,
        }
    }

    /// The expert's labels at `pos`, or `None` when the search gave up.
    pub fn label(
        &mut self,
        grid: &Grid,
        fields: &GoalFields,
        pos: &[Pos],
        goals: &[Pos],
    ) -> Option<Label<'_>> {
        let follows = self.at + 1 < self.plan.len() && self.plan[self.at + 1] == pos;
        if follows {
            self.at += 1;
        } else if !(self.at < self.plan.len() && self.plan[self.at] == pos) {
            self.searches += 1;
            let limits = Limits {
                max_nodes: self.max_nodes,
                deadline: None,
                seed: self.seed.wrapping_add(self.searches),
                fresh_ties: self.fresh_ties,
            };
            match lacam(grid, fields, pos, goals, &limits) {
                Some(plan) => self.set_plan(plan, goals),
                None => {
                    self.failures += 1;
                    self.plan.clear();
                    return None;
                }
            }
        }
        let now = &self.plan[self.at];
        let next = self.plan.get(self.at + 1).unwrap_or(now);
        self.actions.clear();
        self.actions.extend(
            now.iter()
                .zip(next)
                .map(|(&a, &b)| Action::between(a, b).expect("plans move by unit steps")),
        );
        self.ctg.clear();
        let at = self.at as u32;
        self.ctg
            .extend(self.arrival.iter().map(|&t| t.saturating_sub(at)));
        Some(Label {
            actions: &self.actions,
            cost_to_go: &self.ctg,
        })
    }

    fn set_plan(&mut self, plan: Vec<Vec<Pos>>, goals: &[Pos]) {
        self.arrival.clear();
        for (i, &g) in goals.iter().enumerate() {
            let last_off = plan.iter().rposition(|c| c[i] != g);
            self.arrival.push(last_off.map_or(0, |t| t as u32 + 1));
        }
        self.plan = plan;
        self.at = 0;
    }
}
