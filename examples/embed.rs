//! Embedding eph: plan for a custom in-memory warehouse, then re-plan from where the robots are.
//! Run with `cargo run --example embed` (uses the repository's default, models/eph.models).
use eph::planner::{Planner, Problem, SolveOptions};
use eph::{Grid, Pos};

fn main() -> eph::Result<()> {
    // Nine rows: aisles ('.') alternating with shelf rows ('@') that have three gaps.
    let (aisle, shelves) = ("......................", ".@@@@@@.@@@@@@.@@@@@@.");
    let rows: Vec<&str> = (0..9)
        .map(|r| if r % 2 == 0 { aisle } else { shelves })
        .collect();
    let cells = rows.iter().flat_map(|r| r.chars().map(|c| c == '@'));
    let grid = Grid::new(rows.len(), aisle.len(), cells.collect());
    // Robots wait at the four corners; each fetches from a pick face (row, col) in an aisle.
    let at = |cells: [(i32, i32); 4]| cells.map(|(r, c)| Pos::new(r, c)).to_vec();
    let robots = at([(0, 0), (8, 0), (0, 21), (8, 21)]);
    let picks = at([(2, 6), (6, 6), (2, 15), (6, 15)]);

    // Load the models once (the shipped list: three networks, four conflict priorities each; a
    // single .onnx works the same with Planner::load); a Problem keeps the per-goal data for every
    // later solve.
    let list = concat!(env!("CARGO_MANIFEST_DIR"), "/models/eph.models");
    let planner = Planner::load_all(&eph::network::set::model_files(&[list])?)?;
    let problem = Problem::from_grid("my-warehouse", grid, robots, picks)?;
    let options = SolveOptions::for_problem(&problem).max_steps(64);
    let outcome = planner.solve(&problem, &options)?;
    let plan = &outcome.solution;
    let (ok, steps, member) = (plan.success, plan.makespan, plan.selected_member);
    println!(
        "success {ok} in {steps} steps (member {member} of {})",
        outcome.runs.len()
    );
    for (robot, path) in plan.positions().iter().enumerate() {
        println!("robot {robot}: {} -> {}", path[0], path[path.len() - 1]);
    }
    // Seconds later, re-plan from where the robots are now (the goal fields are reused).
    let now = plan
        .positions()
        .iter()
        .map(|p| p[p.len().min(4) - 1])
        .collect();
    let again = planner
        .solve(&problem.with_starts(now)?, &options)?
        .solution;
    println!(
        "re-plan: success {} in {} steps",
        again.success, again.makespan
    );
    Ok(())
}
