//! `eph-solve collect`: imitation-learning data for `models/train.py` (see `eph::imitation`).

use std::path::PathBuf;
use std::sync::Arc;

use clap::Args;
use eph::imitation::dataset::Writer;
use eph::imitation::sampler::RandomFocus;
use eph::imitation::{collect, CollectOptions};
use eph::{Error, Result};

#[derive(Args, Debug)]
pub struct CollectArgs {
    /// The current model (its weights run on the native engine).
    #[arg(long, value_name = "FILE.onnx")]
    pub model: PathBuf,
    /// Output folder (created; files in it are replaced).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Seed of the episode distribution.
    #[arg(long, value_name = "S", default_value_t = 0)]
    pub seed: u64,
    /// First episode index (rounds use disjoint ranges so no instance repeats).
    #[arg(long, value_name = "I", default_value_t = 0)]
    pub first: u64,
    /// Number of episodes.
    #[arg(long, value_name = "E")]
    pub episodes: u64,
    /// Largest team size drawn.
    #[arg(long, value_name = "N", default_value_t = 64)]
    pub max_agents: usize,
    /// Fraction of episodes driven by the expert's plan instead of the model.
    #[arg(long, value_name = "F", default_value_t = 1.0)]
    pub expert_share: f64,
    /// LaCAM node limit per search (states whose search gives up are left unlabelled).
    #[arg(long, value_name = "K", default_value_t = 20_000)]
    pub max_nodes: usize,
    /// Fraction of episodes whose goals are rewritten into dead-end pockets (one agent's goal
    /// behind another's), so the expert's labels often ask a parked agent to make way.
    #[arg(long, value_name = "F", default_value_t = 0.0)]
    pub pockets: f64,
    /// Share of pocket pairs that are deep: the blocker's goal inside the corridor, one to
    /// three cells short of the junction, so it must back out several steps to make way.
    #[arg(long, value_name = "F", default_value_t = 0.0)]
    pub deep_pockets: f64,
    /// Expert searches use PIBT's swap operation: an agent parked deep in a corridor backs out
    /// for another (most such searches fail without it).
    #[arg(long)]
    pub swap: bool,
    /// Expert searches draw PIBT's tie-breakers per candidate instead of once per cell: far
    /// fewer failed searches where a parked agent must make way (see the model card).
    #[arg(long)]
    pub fresh_ties: bool,
    /// Where the expert's plan moves an agent into the cell a parked agent (one on its goal) is
    /// leaving, label it to wait one step instead, so the parked agent makes way first. Its
    /// label then depends on the parked agent, which lets the communication mask pair them.
    #[arg(long)]
    pub make_way_first: bool,
    /// Only random maps of this side and obstacle density, e.g. 40,0.3 (the paper's random test
    /// maps), for a stage aimed at congested random maps; teams from --min-agents up.
    #[arg(long, value_name = "SIZE,DENSITY", value_parser = parse_focus)]
    pub random_only: Option<(usize, f64)>,
    /// Smallest team size drawn with --random-only.
    #[arg(long, value_name = "N", default_value_t = 4, requires = "random_only")]
    pub min_agents: usize,
    /// Worker threads [default: all cores].
    #[arg(long, value_name = "T")]
    pub threads: Option<usize>,
}

pub fn run(args: &CollectArgs) -> Result<()> {
    if !(0.0..=1.0).contains(&args.expert_share) {
        return Err(Error::usage(
            format!("--expert-share {} is not in [0, 1]", args.expert_share),
            "pass a fraction such as 0.2",
        ));
    }
    if !(0.0..=1.0).contains(&args.pockets) {
        return Err(Error::usage(
            format!("--pockets {} is not in [0, 1]", args.pockets),
            "pass a fraction such as 0.5",
        ));
    }
    if !(0.0..=1.0).contains(&args.deep_pockets) {
        return Err(Error::usage(
            format!("--deep-pockets {} is not in [0, 1]", args.deep_pockets),
            "pass a fraction such as 0.5",
        ));
    }
    // Zero of any of these runs and writes an empty or unlabelled dataset: say so instead.
    for (flag, zero, example) in [
        ("--episodes", args.episodes == 0, "--episodes 1000"),
        ("--max-agents", args.max_agents == 0, "--max-agents 64"),
        ("--min-agents", args.min_agents == 0, "--min-agents 4"),
        ("--max-nodes", args.max_nodes == 0, "--max-nodes 20000"),
    ] {
        if zero {
            return Err(Error::usage(
                format!("{flag} must be at least 1"),
                format!("pass e.g. {example}"),
            ));
        }
    }
    if args.random_only.is_some() && args.min_agents > args.max_agents {
        return Err(Error::usage(
            format!(
                "--min-agents {} is above --max-agents {}",
                args.min_agents, args.max_agents
            ),
            "pass e.g. --min-agents 16 --max-agents 64",
        ));
    }
    let bytes = std::fs::read(&args.model).map_err(|e| Error::io(&args.model, e))?;
    let net = Arc::new(eph::network::native::load(&args.model, &bytes)?);
    let options = CollectOptions {
        seed: args.seed,
        first: args.first,
        episodes: args.episodes,
        max_agents: args.max_agents,
        expert_share: args.expert_share,
        max_nodes: args.max_nodes,
        pockets: args.pockets,
        deep_pockets: args.deep_pockets,
        swap: args.swap,
        fresh_ties: args.fresh_ties,
        make_way_first: args.make_way_first,
        focus: args.random_only.map(|(size, density)| RandomFocus {
            size,
            density,
            min_agents: args.min_agents,
        }),
    };
    let mut writer = Writer::create(&args.out)?;
    let started = std::time::Instant::now();
    let mut lines = String::new();
    let work = || -> Result<_> {
        collect(&net, &options, &mut writer, |s| {
            lines.push_str(&serde_json::to_string(s).expect("summary serialises"));
            lines.push('\n');
        })
    };
    let summaries = eph::ensemble::with_threads(args.threads, work)?;
    let path = args.out.join("episodes.jsonl");
    std::fs::write(&path, &lines).map_err(|e| Error::write(&path, e))?;
    let solved = summaries.iter().filter(|s| s.solved).count();
    let mut meta = serde_json::json!({
        "format": 1,
        "model": args.model.display().to_string(),
        "seed": args.seed,
        "first": args.first,
        "episodes": args.episodes,
        "max_agents": args.max_agents,
        "expert_share": args.expert_share,
        "max_nodes": args.max_nodes,
        "make_way_first": args.make_way_first,
        "hidden": net.hidden_size(),
        "samples": writer.samples,
        "labelled": writer.labelled,
        "teams": writer.teams,
        "edges": writer.edges,
        "solved_episodes": solved,
        "seconds": started.elapsed().as_secs_f64(),
    });
    // Only when used, so earlier runs' meta files are unchanged.
    if args.deep_pockets > 0.0 {
        meta["deep_pockets"] = args.deep_pockets.into();
    }
    if args.swap {
        meta["swap"] = true.into();
    }
    if let Some((size, density)) = args.random_only {
        meta["random_only"] = serde_json::json!({
            "size": size, "density": density, "min_agents": args.min_agents,
        });
    }
    let path = args.out.join("meta.json");
    std::fs::write(&path, serde_json::to_string_pretty(&meta).expect("json"))
        .map_err(|e| Error::write(&path, e))?;
    writer.finish()?;
    super::print_json(&meta)
}

/// `--random-only SIZE,DENSITY`: a side of at least 4 cells and a density in [0, 0.9].
fn parse_focus(text: &str) -> std::result::Result<(usize, f64), String> {
    let bad = || format!("{text:?}: give SIZE,DENSITY such as 40,0.3");
    let (a, b) = text.split_once(',').ok_or_else(bad)?;
    let size: usize = a.trim().parse().map_err(|_| bad())?;
    let density: f64 = b.trim().parse().map_err(|_| bad())?;
    if size < 4 || !(0.0..=0.9).contains(&density) {
        return Err(format!(
            "{text:?}: the side must be at least 4 and the density in [0, 0.9]"
        ));
    }
    Ok((size, density))
}
