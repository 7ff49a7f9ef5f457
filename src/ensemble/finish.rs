//! Finishing an ensemble's plan with LaCAM: opt-in, and not part of the reference or the paper.
//!
//! When no member reaches the goals within the cap, the usual end is a few agents walled in by
//! agents parked on their own goals (`solution::diagnose`): the learned policy has done most of
//! the work and stalls on the last moves, because conflict resolution never displaces an agent
//! that stays. The finisher takes each failed member's state at the step where its count of
//! agents on goal first reached its maximum (where it stopped making progress), plans the rest
//! with LaCAM (whose PIBT pushes parked agents aside and lets them come back) and keeps the
//! shortest whole plan that fits the cap.
//!
//! The same stall can make a member that does succeed late: one member frees the walled-in agent
//! after a long wait while the others stall. So where some member succeeded, the finisher runs
//! too and replaces the selected plan only with a strictly shorter one ("shortened"); where the
//! selected plan is already at its lower bound no search can be shorter, and none runs. With it
//! a solve never succeeds less often, nor later. It is deterministic: no randomness beyond
//! LaCAM's fixed seed, and node limits rather than time decide when a search gives up (unless the
//! solve itself has a time limit).

use std::collections::HashSet;
use std::time::Instant;

use serde::Serialize;

use super::MemberRun;
use crate::expert::lacam::{lacam, Limits};
use crate::grid::{Grid, Pos};
use crate::observe::GoalFields;
use crate::solution::arrived;

/// What the finisher did, in the solution JSON.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct Finish {
    /// The member whose episode was continued (an index into the runs given to [`finish`]).
    pub member: usize,
    /// The steps of that member's own episode that were kept: LaCAM starts from its state after
    /// `handover` steps.
    pub handover: usize,
    /// The steps LaCAM added (the makespan is `handover + planned`).
    pub planned: usize,
    /// LaCAM searches run, and how many of them gave up at the node limit.
    pub searches: usize,
    pub gave_up: usize,
    /// The steps of the ensemble's own selected plan, where some member succeeded and the
    /// finisher found a shorter one (None: every member failed).
    pub shortened: Option<usize>,
    /// Positions at t = 0..=handover + planned, `[t][agent]`.
    #[serde(skip)]
    pub trajectory: Vec<Vec<Pos>>,
}

/// Memory the search of one LaCAM call may take, roughly (its nodes keep a few words per agent).
const SEARCH_BYTES: usize = 256 << 20;
/// Bytes per agent of one LaCAM node: configuration, priorities, order and the explored key.
const NODE_BYTES_PER_AGENT: usize = 24;
/// Searches that may give up before the finisher stops trying (each costs a full node budget).
const MAX_GAVE_UP: usize = 8;

/// Continues the failed runs with LaCAM (see the module doc) and returns the shortest whole plan
/// within `max_steps` and, where some run succeeded, strictly shorter than the shortest success;
/// ties to the earliest hand-over, then to the lowest member index. None when no search found
/// such a plan.
///
/// ```
/// use std::sync::Arc;
/// use eph::ensemble::finish::finish;
/// use eph::ensemble::MemberRun;
/// use eph::observe::GoalFields;
/// use eph::{Grid, Pos};
///
/// // A 2×3 room. Agent 1 parks on its goal (0, 1), the only way on for agent 0, which waits:
/// // every way to (0, 2) crosses the parked agent, and resolution never moves an agent that stays.
/// let grid = Arc::new(Grid::new(2, 3, vec![false, false, false, false, false, true]));
/// let goals = vec![Pos::new(0, 2), Pos::new(0, 1)];
/// let fields = GoalFields::new(grid.clone(), &goals);
/// let stuck = vec![Pos::new(0, 0), Pos::new(0, 1)];
/// let run = MemberRun {
///     success: false,
///     steps: 4,
///     num_comm: 0,
///     arrived: 1,
///     trajectory: vec![stuck.clone(); 5],
///     stopped: None,
///     cut: None,
///     log: None,
/// };
/// let done = finish(&grid, &fields, &goals, &[run], 4, None).expect("LaCAM finishes it");
/// // Agent 1 steps down into (1, 1) as agent 0 follows into (0, 1), and back up behind it as
/// // agent 0 moves on to its goal: 2 steps from t = 0.
/// assert_eq!((done.handover, done.planned), (0, 2));
/// assert_eq!(done.trajectory.last().unwrap(), &goals);
/// ```
pub fn finish(
    grid: &Grid,
    fields: &GoalFields,
    goals: &[Pos],
    runs: &[MemberRun],
    max_steps: usize,
    deadline: Option<Instant>,
) -> Option<Finish> {
    if goals.is_empty() {
        return None;
    }
    // What a plan must beat: the ensemble's own choice (the shortest success, within the cap by
    // definition), else the cap.
    let own = runs.iter().filter(|r| r.success).map(|r| r.steps).min();
    let beat = own.unwrap_or(max_steps + 1);
    // One candidate per run: its hand-over step and a lower bound on the whole makespan from
    // there (the farthest agent's distance), tried in order of that bound so that the search
    // can stop once no later candidate can be shorter.
    let mut candidates: Vec<(usize, usize, usize)> = runs
        .iter()
        .enumerate()
        .filter(|(_, r)| !r.success)
        .filter_map(|(k, r)| {
            let h = handover(&r.trajectory, goals)?;
            let far = r.trajectory[h]
                .iter()
                .enumerate()
                .map(|(i, &p)| fields.distance(i, p) as usize)
                .max()
                .unwrap_or(0);
            Some((h + far, h, k))
        })
        .collect();
    candidates.sort_unstable();
    let limits = limits(goals.len(), deadline);
    let mut seen: HashSet<&[Pos]> = HashSet::new();
    let (mut searches, mut gave_up) = (0, 0);
    let mut best: Option<(usize, usize, usize, Vec<Vec<Pos>>)> = None;
    for (bound, h, k) in candidates {
        let limit = best.as_ref().map_or(beat, |b| b.0);
        if bound >= limit || gave_up >= MAX_GAVE_UP {
            break;
        }
        if deadline.is_some_and(|d| Instant::now() >= d) {
            break;
        }
        // Members often reach the same state; an earlier or equal hand-over of it was tried.
        if !seen.insert(&runs[k].trajectory[h]) {
            continue;
        }
        searches += 1;
        match lacam(grid, fields, &runs[k].trajectory[h], goals, &limits) {
            Some(plan) => {
                let total = h + plan.len() - 1;
                if total < limit {
                    best = Some((total, h, k, plan));
                }
            }
            None => gave_up += 1,
        }
    }
    let (total, h, k, plan) = best?;
    let mut trajectory = runs[k].trajectory[..h].to_vec();
    trajectory.extend(plan);
    Some(Finish {
        member: k,
        handover: h,
        planned: total - h,
        searches,
        gave_up,
        shortened: own,
        trajectory,
    })
}

/// The search limits of every finishing LaCAM call for `agents` agents: a node budget that keeps
/// one search near `SEARCH_BYTES`, seed 0, fresh tie-breakers and the swap operation. Public so
/// that a baseline of LaCAM alone (`examples/lacam_alone.rs`) runs exactly the same search.
pub fn limits(agents: usize, deadline: Option<Instant>) -> Limits {
    Limits {
        max_nodes: (SEARCH_BYTES / (NODE_BYTES_PER_AGENT * agents.max(1))).clamp(1_000, 200_000),
        deadline,
        seed: 0,
        // Fresh tie-breakers and the swap operation: what the parked agent must do (step aside
        // into a side cell, or back out of a corridor) is what plain PIBT gets stuck on.
        fresh_ties: true,
        swap: true,
    }
}

/// The first step at which the most agents of the episode are on their goals (None for an
/// empty trajectory).
fn handover(trajectory: &[Vec<Pos>], goals: &[Pos]) -> Option<usize> {
    // max_by_key keeps the last maximum; scanning in reverse makes ties go to the first step.
    trajectory
        .iter()
        .enumerate()
        .rev()
        .max_by_key(|(_, cfg)| arrived(cfg, goals))
        .map(|(t, _)| t)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::solution::agent_paths;
    use crate::solution::validate::validate;
    use std::sync::Arc;

    fn stuck_run(traj: Vec<Vec<Pos>>, goals: &[Pos]) -> MemberRun {
        let end = traj.last().unwrap();
        MemberRun {
            success: false,
            steps: traj.len() - 1,
            num_comm: 0,
            arrived: arrived(end, goals),
            trajectory: traj,
            stopped: None,
            cut: None,
            log: None,
        }
    }

    #[test]
    fn keeps_the_progress_and_hands_over_where_it_stopped() {
        // A 1×5 corridor with a side cell below (1, 2). Agent 1 walks to its goal (0, 2) and
        // parks; agent 0 follows to (0, 1) and waits there until the cap (step 8).
        let mut blocked = vec![true; 10];
        for c in [0, 1, 2, 3, 4, 7] {
            blocked[c] = false;
        }
        let grid = Arc::new(Grid::new(2, 5, blocked));
        let goals = vec![Pos::new(0, 4), Pos::new(0, 2)];
        let fields = GoalFields::new(grid.clone(), &goals);
        let mut traj = vec![
            vec![Pos::new(0, 0), Pos::new(0, 1)],
            vec![Pos::new(0, 0), Pos::new(0, 2)],
        ];
        traj.extend(std::iter::repeat_n(vec![Pos::new(0, 1), Pos::new(0, 2)], 7));
        let run = stuck_run(traj, &goals);
        let done =
            finish(&grid, &fields, &goals, std::slice::from_ref(&run), 8, None).expect("finished");
        assert_eq!(done.handover, 1, "agent 1 first parks after one step");
        assert_eq!(&done.trajectory[..=1], &run.trajectory[..=1]);
        assert_eq!(done.trajectory.last().unwrap(), &goals);
        assert_eq!(done.trajectory.len(), done.handover + done.planned + 1);
        validate(
            &grid,
            &run.trajectory[0],
            &goals,
            &agent_paths(&done.trajectory),
            true,
        )
        .expect("a valid plan");
        // With a cap below the hand-over plus agent 0's 4 steps, nothing fits.
        assert_eq!(finish(&grid, &fields, &goals, &[run], 4, None), None);
    }

    #[test]
    fn takes_the_shortest_whole_plan_and_beats_a_success_only_strictly() {
        let grid = Arc::new(Grid::open(3, 3));
        let goals = vec![Pos::new(2, 2), Pos::new(0, 0)];
        let fields = GoalFields::new(grid.clone(), &goals);
        let start = vec![Pos::new(0, 0), Pos::new(2, 2)];
        // `wander` puts agent 1 on its goal at step 4 (its best count, so its hand-over) while
        // agent 0 strays to (0, 2); `still` never moves (hand-over at step 0, 4 steps to go).
        let still = stuck_run(vec![start.clone(); 6], &goals);
        let mut wander = still.clone();
        wander.trajectory = vec![
            start.clone(),
            vec![Pos::new(0, 1), Pos::new(2, 1)],
            vec![Pos::new(0, 2), Pos::new(1, 1)],
            vec![Pos::new(0, 2), Pos::new(1, 0)],
            vec![Pos::new(0, 2), Pos::new(0, 0)],
            vec![Pos::new(0, 2), Pos::new(0, 0)],
        ];
        for run in [&still, &wander] {
            validate(&grid, &start, &goals, &agent_paths(&run.trajectory), false)
                .expect("valid runs");
        }
        let total = |runs: &[MemberRun]| {
            finish(&grid, &fields, &goals, runs, 10, None).map(|f| (f.handover + f.planned, f))
        };
        let (a, fa) = total(&[wander.clone()]).expect("finishes the wanderer");
        let (b, fb) = total(std::slice::from_ref(&still)).expect("finishes the still one");
        assert_eq!((fa.handover, fb.handover), (4, 0));
        assert_eq!((a, b), (6, 4), "4 + 2 steps against 0 + 4");
        // Together: the shortest whole plan, whichever member it continues.
        let (both, f) = total(&[wander, still.clone()]).unwrap();
        assert_eq!((both, f.member), (b, 1));
        // The same state reached by two members is searched once (ties to the first).
        let (_, f) = total(&[still.clone(), still.clone()]).unwrap();
        assert_eq!((f.member, f.searches), (0, 1));
        assert_eq!(f.shortened, None, "every member failed");
        // A success is replaced only by a strictly shorter plan: `still` continues in 4 steps,
        // which beats a success in 5 but not one in 4.
        let mut ok = still.clone();
        ok.success = true;
        assert_eq!(
            finish(&grid, &fields, &goals, &[ok.clone()], 10, None),
            None
        );
        let f = finish(
            &grid,
            &fields,
            &goals,
            &[ok.clone(), still.clone()],
            10,
            None,
        )
        .expect("shorter than the success in 5");
        assert_eq!(
            (f.member, f.handover + f.planned, f.shortened),
            (1, 4, Some(5))
        );
        ok.steps = 4;
        assert_eq!(finish(&grid, &fields, &goals, &[ok, still], 10, None), None);
    }
}
