//! Solutions: the selected member's paths, the metrics users compare (makespan, sum of costs),
//! the per-member table, the diagnosis of a failure, and the text plan format of Kei18's
//! mapf-visualizer.

pub mod diagnose;
pub mod validate;

use std::fmt::Write as _;

use serde::Serialize;

use crate::ensemble::finish::Finish;
use crate::ensemble::{Cut, MemberConfig, MemberRun, Stopped};
use crate::grid::Pos;

/// One member's line in the solution.
#[derive(Clone, Debug, Serialize)]
pub struct MemberSummary {
    pub index: usize,
    /// The model it ran (an index into `Solution::models`; 0 with one model).
    pub model: usize,
    pub config: MemberConfig,
    pub success: bool,
    pub episode_length: usize,
    pub arrived: usize,
    pub num_comm: u64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub stopped: Option<Stopped>,
    /// "success", "step cap", "stopped" (see `stopped`), "not needed" (lockstep early stop:
    /// another member's success decided the selection first) or "time limit".
    pub status: &'static str,
    /// Set with status "not needed".
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cut: Option<Cut>,
}

/// What `eph-solve --out` writes.
#[derive(Clone, Debug, Serialize)]
pub struct Solution {
    pub instance: String,
    pub num_agents: usize,
    pub max_steps: usize,
    pub success: bool,
    /// Steps executed by the selected member.
    pub makespan: usize,
    pub sum_of_costs: usize,
    pub selected_member: usize,
    /// "success", "no success", "time limit" (the solve's time limit ran out; the plan is the
    /// best found so far), "finished" or "shortened" (see `finish`).
    pub status: &'static str,
    /// Per agent, `[row, col]` at t = 0..=makespan.
    pub paths: Vec<Vec<[i32; 2]>>,
    /// The model files, where the ensemble ran on several (empty with one model).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub models: Vec<String>,
    pub members: Vec<MemberSummary>,
    /// Set when no member succeeded: the agents the closest member left and why (see
    /// [`diagnose`]); `member` is an index in `members`' numbering.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub diagnosis: Option<diagnose::Diagnosis>,
    /// Set when LaCAM finished the plan (`--finish`): the plan is the member `finish.member`'s
    /// first `finish.handover` steps, then LaCAM's. Status "finished" where every member failed,
    /// "shortened" where the ensemble's own plan (`finish.shortened` steps) was longer.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub finish: Option<Finish>,
}

impl Solution {
    pub fn new(
        instance: &str,
        goals: &[Pos],
        max_steps: usize,
        members: &[MemberConfig],
        runs: &[MemberRun],
        selected: usize,
    ) -> Solution {
        let best = &runs[selected];
        let paths = agent_paths(&best.trajectory);
        Solution {
            instance: instance.to_string(),
            num_agents: goals.len(),
            max_steps,
            success: best.success,
            makespan: best.steps,
            sum_of_costs: sum_of_costs(&paths, goals),
            selected_member: selected,
            status: if best.success {
                "success"
            } else {
                "no success"
            },
            paths: cells(&paths),
            models: Vec::new(),
            members: runs
                .iter()
                .zip(members)
                .enumerate()
                .map(|(index, (r, c))| MemberSummary {
                    index,
                    model: 0,
                    config: *c,
                    success: r.success,
                    episode_length: r.steps,
                    arrived: r.arrived,
                    num_comm: r.num_comm,
                    stopped: r.stopped.clone(),
                    status: member_status(r),
                    cut: r.cut.filter(|c| *c != Cut::TimeLimit),
                })
                .collect(),
            diagnosis: None,
            finish: None,
        }
    }

    /// Makes the finisher's plan this solution's; `member` is the continued member in `members`'
    /// numbering (the member table and diagnosis stay those of the members' own episodes).
    pub fn finished(&mut self, goals: &[Pos], mut done: Finish, member: usize) {
        let paths = agent_paths(&done.trajectory);
        self.success = true;
        self.status = if done.shortened.is_some() {
            "shortened"
        } else {
            "finished"
        };
        self.makespan = done.trajectory.len() - 1;
        self.sum_of_costs = sum_of_costs(&paths, goals);
        self.paths = cells(&paths);
        self.selected_member = member;
        done.member = member;
        self.finish = Some(done);
    }

    /// Paths as positions, `[agent][t]`.
    pub fn positions(&self) -> Vec<Vec<Pos>> {
        self.paths
            .iter()
            .map(|p| p.iter().map(|&[r, c]| Pos::new(r, c)).collect())
            .collect()
    }
}

/// Paths as `[row, col]` pairs, the JSON form.
fn cells(paths: &[Vec<Pos>]) -> Vec<Vec<[i32; 2]>> {
    paths
        .iter()
        .map(|p| p.iter().map(|q| [q.row, q.col]).collect())
        .collect()
}

/// A member's status word in the solution.
pub fn member_status(r: &MemberRun) -> &'static str {
    match (r.cut, &r.stopped) {
        (Some(Cut::NotNeeded { .. }), _) => "not needed",
        (Some(Cut::TimeLimit), _) => "time limit",
        (None, Some(_)) => "stopped",
        (None, None) if r.success => "success",
        (None, None) => "step cap",
    }
}

/// Transposes a `[t][agent]` trajectory into `[agent][t]` paths.
pub fn agent_paths(trajectory: &[Vec<Pos>]) -> Vec<Vec<Pos>> {
    let n = trajectory.first().map_or(0, Vec::len);
    (0..n)
        .map(|a| trajectory.iter().map(|step| step[a]).collect())
        .collect()
}

/// How many agents of `at` are on their goals.
pub fn arrived(at: &[Pos], goals: &[Pos]) -> usize {
    at.iter().zip(goals).filter(|(p, g)| p == g).count()
}

/// Σ over agents of the time after which the agent stays on its goal for good (the path length
/// if it never does).
pub fn sum_of_costs(paths: &[Vec<Pos>], goals: &[Pos]) -> usize {
    paths
        .iter()
        .zip(goals)
        .map(|(p, g)| {
            let last_off = p.iter().rposition(|q| q != g);
            match last_off {
                None => 0,
                Some(t) => t + 1,
            }
        })
        .sum()
}

/// Kei18's mapf-visualizer plan: one line `t:(x,y),(x,y),...` per time step, x = column.
pub fn plan_text(paths: &[Vec<Pos>]) -> String {
    let steps = paths.first().map_or(0, Vec::len);
    let mut s = String::new();
    for t in 0..steps {
        let _ = write!(s, "{t}:");
        for p in paths {
            let _ = write!(s, "({},{}),", p[t].col, p[t].row);
        }
        s.push('\n');
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sum_of_costs_counts_last_arrival() {
        let g = [Pos::new(0, 2), Pos::new(1, 1)];
        let paths = vec![
            vec![
                Pos::new(0, 0),
                Pos::new(0, 1),
                Pos::new(0, 2),
                Pos::new(0, 2),
            ],
            // On its goal, pushed off, back: cost 3.
            vec![
                Pos::new(1, 1),
                Pos::new(1, 0),
                Pos::new(1, 1),
                Pos::new(1, 1),
            ],
        ];
        assert_eq!(sum_of_costs(&paths, &g), 2 + 2);
        assert_eq!(plan_text(&paths).lines().next(), Some("0:(0,0),(1,1),"));
    }

    #[test]
    fn a_finished_plan_says_whether_it_rescued_or_shortened() {
        let goals = [Pos::new(0, 1)];
        let at = |c| vec![Pos::new(0, c)];
        // The member succeeds in 3 steps; LaCAM's continuation takes 1.
        let run = MemberRun {
            success: true,
            steps: 3,
            num_comm: 0,
            arrived: 1,
            trajectory: vec![at(0), at(0), at(0), at(1)],
            stopped: None,
            cut: None,
            log: None,
        };
        let plan = Finish {
            member: 0,
            handover: 0,
            planned: 1,
            searches: 1,
            gave_up: 0,
            shortened: None,
            trajectory: vec![at(0), at(1)],
        };
        for (shortened, status) in [(Some(3), "shortened"), (None, "finished")] {
            let runs = std::slice::from_ref(&run);
            let mut s = Solution::new("t", &goals, 8, &[MemberConfig::PLAIN], runs, 0);
            assert_eq!((s.status, s.makespan), ("success", 3));
            s.finished(
                &goals,
                Finish {
                    shortened,
                    ..plan.clone()
                },
                0,
            );
            assert_eq!((s.status, s.makespan, s.success), (status, 1, true));
            assert_eq!(s.paths, vec![vec![[0, 0], [0, 1]]]);
        }
    }
}
