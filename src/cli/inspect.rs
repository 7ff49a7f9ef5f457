//! `eph-solve inspect`: one JSON object describing an instance.

use clap::Args;
use serde::Serialize;

use super::source::InstanceArgs;

#[derive(Args, Debug)]
pub struct InspectArgs {
    #[command(flatten)]
    pub instance: InstanceArgs,
}

/// The printed summary. The bounds come from 4-connected shortest start–goal distances:
/// the makespan is at least their maximum and the sum of costs at least their sum.
#[derive(Serialize, Debug, PartialEq, Eq)]
pub struct Summary {
    pub height: usize,
    pub width: usize,
    pub free_cells: usize,
    pub agents: usize,
    pub makespan_lower_bound: u64,
    pub soc_lower_bound: u64,
}

pub fn summarize(inst: &eph::instance::Instance) -> eph::Result<Summary> {
    let dist = inst.check_reachable()?;
    Ok(Summary {
        height: inst.grid.height(),
        width: inst.grid.width(),
        free_cells: inst.grid.free_cells(),
        agents: inst.num_agents(),
        makespan_lower_bound: dist.iter().copied().max().unwrap_or(0) as u64,
        soc_lower_bound: dist.iter().map(|&d| d as u64).sum(),
    })
}

pub fn run(args: &InspectArgs) -> eph::Result<()> {
    let inst = args.instance.source()?.load()?;
    super::print_json(&summarize(&inst)?)
}
