//! `eph-solve bench`: run a suite (test-set files or MovingAI scen files), print a table per
//! setting and write the numbers as JSON.

use std::path::{Path, PathBuf};

use eph::bench::{self, InstanceResult, Machine, SettingSummary};
use eph::ensemble::{Backend, Preset};
use eph::instance::testset::TestSet;
use eph::instance::Source;
use eph::planner::{default_preset, Planner, Problem, SolveOptions};
use eph::{Error, Result};
use indicatif::{ProgressBar, ProgressStyle};

#[derive(Debug, clap::Args)]
pub struct BenchArgs {
    /// EPH test-set JSON files, one setting each (repeat the flag or separate with commas).
    #[arg(long, value_name = "FILE.json", value_delimiter = ',')]
    pub instances: Vec<PathBuf>,

    /// MovingAI scen files, e.g. 'DIR/warehouse-*.scen' (`*` matches within the file name).
    #[arg(long, value_name = "GLOB")]
    pub scen_glob: Option<String>,

    /// Agents per scen instance; several values give one setting each (e.g. 64,128,256).
    #[arg(long, value_name = "N", value_delimiter = ',', requires = "scen_glob")]
    pub agents: Vec<usize>,

    /// At most this many instances per setting (the first ones after --skip).
    #[arg(long, value_name = "N")]
    pub limit: Option<usize>,

    /// Leave out the first N instances of each setting; instances keep their own names and
    /// indices, so a long setting can run in pieces (`--skip 50 --limit 25`) and be merged.
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub skip: usize,

    /// Ensemble preset (default by map kind, as for a solve).
    #[arg(long, value_enum)]
    pub ensemble: Option<Preset>,

    /// Run only member K of the ensemble.
    #[arg(long, value_name = "K")]
    pub member: Option<usize>,

    /// The ONNX model, or several (comma-separated, or a `.models` list) run as one ensemble,
    /// as for a solve (default: models/eph.models).
    #[arg(long, value_name = "FILE.onnx|FILE.models", value_delimiter = ',')]
    pub model: Vec<PathBuf>,

    /// Step cap for every instance (default: each instance's own cap).
    #[arg(long, value_name = "T")]
    pub max_steps: Option<usize>,

    /// Worker threads (default: all cores).
    #[arg(long, value_name = "N")]
    pub threads: Option<usize>,

    /// Engines to run; `both` solves every instance with each, side by side.
    #[arg(long, value_enum, default_value = "native")]
    pub backend: BackendChoice,

    /// Keep every member running to its own end (no early stop).
    #[arg(long)]
    pub full_ensemble: bool,

    /// With several models: stop each model's members at its own first success, and report
    /// each model's own results too (`per_model` in the JSON). Same union results.
    #[arg(long)]
    pub per_model: bool,

    /// Per-instance time limit in seconds.
    #[arg(long, value_name = "SECONDS")]
    pub time_limit: Option<f64>,

    /// Finish the plan with LaCAM from where members stopped making progress, when every member
    /// fails or when that is shorter than the ensemble's plan (not in the reference or the
    /// paper; results say which instances it finished and which it shortened).
    #[arg(long)]
    pub finish: bool,

    /// Print the EPH paper's Table II numbers next to ours.
    #[arg(long)]
    pub compare_paper: bool,

    /// Write the results as JSON here.
    #[arg(long, value_name = "FILE.json")]
    pub out: Option<PathBuf>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum BackendChoice {
    Native,
    Ort,
    Both,
}

/// A setting: a name and its instance sources.
struct Setting {
    name: String,
    sources: Vec<Source>,
    testset: Option<TestSet>,
}

fn glob(pattern: &str) -> Result<Vec<PathBuf>> {
    let path = Path::new(pattern);
    let dir = path
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let pat = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
    let parts: Vec<&str> = pat.split('*').collect();
    let matches = |name: &str| -> bool {
        if parts.len() == 1 {
            return name == pat;
        }
        let (first, last) = (parts[0], parts[parts.len() - 1]);
        if !name.starts_with(first)
            || !name.ends_with(last)
            || name.len() < first.len() + last.len()
        {
            return false;
        }
        let mut rest = &name[first.len()..name.len() - last.len()];
        for p in &parts[1..parts.len() - 1] {
            match rest.find(p) {
                Some(i) => rest = &rest[i + p.len()..],
                None => return false,
            }
        }
        true
    };
    let mut out: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| Error::io(dir, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.file_name().and_then(|n| n.to_str()).is_some_and(matches))
        .collect();
    // Natural order: random-2 before random-10.
    out.sort_by_key(|p| {
        let s = p.to_string_lossy().into_owned();
        let digits: String = s
            .chars()
            .rev()
            .skip_while(|c| !c.is_ascii_digit())
            .take_while(|c| c.is_ascii_digit())
            .collect();
        let num: u64 = digits
            .chars()
            .rev()
            .collect::<String>()
            .parse()
            .unwrap_or(0);
        (
            s.trim_end_matches(|c: char| !c.is_ascii_digit())
                .trim_end_matches(|c: char| c.is_ascii_digit())
                .to_string(),
            num,
        )
    });
    if out.is_empty() {
        return Err(Error::usage(
            format!("--scen-glob {pattern} matches no file"),
            "give a pattern like 'maps/warehouse-*.scen'",
        ));
    }
    Ok(out)
}

fn settings(args: &BenchArgs) -> Result<Vec<Setting>> {
    let mut out = Vec::new();
    for path in &args.instances {
        let ts = TestSet::load(path)?;
        let name = path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        let (from, to) = window(&name, ts.len(), args)?;
        out.push(Setting {
            name,
            sources: (from..to)
                .map(|index| Source::TestSet {
                    path: path.clone(),
                    index,
                })
                .collect(),
            testset: Some(ts),
        });
    }
    if let Some(pattern) = &args.scen_glob {
        let mut files = glob(pattern)?;
        let (from, to) = window(pattern, files.len(), args)?;
        files.truncate(to);
        files.drain(..from);
        let agents: Vec<Option<usize>> = if args.agents.is_empty() {
            vec![None]
        } else {
            args.agents.iter().map(|&a| Some(a)).collect()
        };
        let stem = Path::new(pattern)
            .file_name()
            .and_then(|n| n.to_str())
            .unwrap_or("scen");
        for a in agents {
            out.push(Setting {
                name: match a {
                    Some(a) => format!("{stem} {a} agents"),
                    None => stem.to_string(),
                },
                sources: files
                    .iter()
                    .map(|f| Source::Scen {
                        path: f.clone(),
                        agents: a,
                        map: None,
                    })
                    .collect(),
                testset: None,
            });
        }
    }
    if out.is_empty() {
        return Err(Error::usage(
            "nothing to benchmark",
            "give --instances FILE.json or --scen-glob 'DIR/*.scen' --agents 64",
        ));
    }
    Ok(out)
}

/// The instance indices `from..to` that --skip and --limit leave of a setting of `len`
/// instances; none left is an error (an empty table would read as a result).
fn window(name: &str, len: usize, args: &BenchArgs) -> Result<(usize, usize)> {
    let from = args.skip.min(len);
    let to = args.limit.map_or(len, |l| from.saturating_add(l).min(len));
    if from == to {
        return Err(Error::usage(
            format!(
                "{name} has {len} instances: none left after --skip {}{}",
                args.skip,
                args.limit
                    .map_or(String::new(), |l| format!(" --limit {l}"))
            ),
            "give a --skip below the instance count and a --limit of at least 1",
        ));
    }
    Ok((from, to))
}

pub fn run(args: &BenchArgs) -> Result<()> {
    let settings = settings(args)?;
    let load_start = bench::load_average();
    let models = super::solve::model_files(&args.model)?;
    let planner = Planner::load_all(&models)?;
    let backends: Vec<Backend> = match args.backend {
        BackendChoice::Native => vec![Backend::Native],
        BackendChoice::Ort => vec![Backend::Ort],
        BackendChoice::Both => vec![Backend::Native, Backend::Ort],
    };
    let planners: Vec<Planner> = backends
        .iter()
        .map(|&b| Planner::load_all(&models)?.with_backend(b))
        .collect::<Result<_>>()?;
    drop(planner);
    let time_limit = super::solve::time_limit(args.time_limit)?;
    let total: usize = settings.iter().map(|s| s.sources.len()).sum::<usize>() * backends.len();
    let bar = ProgressBar::new(total as u64);
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} {msg} (eta {eta})")
            .expect("valid template")
            .progress_chars("=> "),
    );
    let mut summaries: Vec<SettingSummary> = Vec::new();
    let mut ensemble_name = String::new();
    for setting in &settings {
        let mut results: Vec<Vec<InstanceResult>> = vec![Vec::new(); backends.len()];
        let mut cap = 0;
        for source in &setting.sources {
            let instance = match (&setting.testset, source) {
                (Some(ts), Source::TestSet { index, .. }) => ts.instance(*index)?,
                _ => source.load()?,
            };
            let problem = Problem::new(instance)?;
            let preset = args
                .ensemble
                .unwrap_or_else(|| default_preset(problem.instance()));
            ensemble_name = match args.member {
                Some(k) => format!("{} member {k}", preset.name()),
                None => preset.name().to_string(),
            };
            let options = SolveOptions {
                members: preset.members(),
                only_member: args.member,
                max_steps: args.max_steps,
                threads: args.threads,
                full_ensemble: args.full_ensemble,
                per_model: args.per_model,
                time_limit,
                log_steps: false,
                finish: args.finish,
            };
            cap = Planner::step_cap(&problem, &options)?;
            // Side by side: each engine solves the instance in turn.
            for (k, p) in planners.iter().enumerate() {
                bar.set_message(format!("{} {:?}", problem.instance().name, backends[k]));
                results[k].push(bench::run_instance(p, &problem, &options)?);
                bar.inc(1);
            }
        }
        for (k, r) in results.into_iter().enumerate() {
            let name = if backends.len() > 1 {
                format!("{} [{:?}]", setting.name, backends[k]).to_lowercase()
            } else {
                setting.name.clone()
            };
            summaries.push(bench::summarise(&name, backends[k], cap, r));
        }
    }
    bar.finish_and_clear();
    print_table(&summaries, args.compare_paper);
    if backends.len() == 2 {
        println!();
        println!("side by side (same instances, same process): ort / native");
        for pair in summaries.chunks(2) {
            let (n, o) = (&pair[0], &pair[1]);
            let meds: Vec<f64> = n
                .results
                .iter()
                .zip(&o.results)
                .map(|(a, b)| b.seconds / a.seconds.max(1e-9))
                .collect();
            let same = n.results.iter().zip(&o.results).all(|(a, b)| {
                (a.success, a.episode_length, a.sum_of_costs)
                    == (b.success, b.episode_length, b.sum_of_costs)
            });
            println!(
                "  {:<34} median speed-up {:>6.1}x (min {:.1}x, max {:.1}x); ms/member-step {:.2} vs {:.2}; results identical: {same}",
                n.name.trim_end_matches(" [native]"),
                bench::median(&meds),
                meds.iter().copied().fold(f64::INFINITY, f64::min),
                meds.iter().copied().fold(0.0, f64::max),
                n.ms_per_member_step,
                o.ms_per_member_step,
            );
        }
    }
    if let Some(path) = &args.out {
        let json = serde_json::json!({
            "settings": summaries,
            "machine": Machine {
                cpu: bench::cpu_model(),
                cores: std::thread::available_parallelism().map_or(1, |n| n.get()),
                threads: args.threads,
                load_average_start: load_start,
                load_average_end: bench::load_average(),
            },
            "model": models.iter().map(|m| m.display().to_string()).collect::<Vec<_>>().join(","),
            "models": models.iter().map(|m| m.display().to_string()).collect::<Vec<_>>(),
            "ensemble": ensemble_name,
            "max_steps": args.max_steps,
            "full_ensemble": args.full_ensemble,
            "finish": args.finish,
        });
        let text = serde_json::to_string_pretty(&json).map_err(|e| Error::Runtime {
            message: format!("cannot serialise the results: {e}"),
            fix: "this is a bug in eph".into(),
        })?;
        std::fs::write(path, text).map_err(|e| Error::io(path, e))?;
    }
    Ok(())
}

fn print_table(summaries: &[SettingSummary], paper: bool) {
    println!(
        "{:<34} {:>5} {:>6} {:>7} {:>9} {:>7} {:>6} {:>8} {:>8} {:>8} {:>10} {:>8} {:>7} {:>7} {:>5} {:>5}{}",
        "setting",
        "inst",
        "SR",
        "EL",
        "SoC",
        "LB",
        "EL/LB",
        "mean s",
        "median s",
        "med cpu",
        "agent-st/s",
        "ms/m-st",
        "K/step",
        "us/pass",
        "net",
        "strat",
        if paper { "   paper EL   SR" } else { "" }
    );
    for s in summaries {
        let base = s.name.split(" [").next().unwrap_or(&s.name);
        let p = if paper {
            match bench::paper(base) {
                Some((el, sr)) => format!("   {el:>8.2} {:>4.0}%", sr * 100.0),
                None => "          -     -".into(),
            }
        } else {
            String::new()
        };
        println!(
            "{:<34} {:>5} {:>5.0}% {:>7.2} {:>9.1} {:>7.2} {:>6.2} {:>8.3} {:>8.3} {:>8.3} {:>10.0} {:>8.2} {:>7} {:>7} {:>4.0}% {:>4.0}%{}",
            s.name,
            s.instances,
            s.success_rate * 100.0,
            s.mean_episode_length,
            s.mean_sum_of_costs,
            s.mean_makespan_lower_bound,
            s.mean_el_over_lower_bound,
            s.mean_seconds,
            s.median_seconds,
            s.median_cpu_seconds,
            s.agent_steps_per_second,
            s.ms_per_member_step,
            s.mean_passes_per_step.map_or("-".into(), |k| format!("{k:.0}")),
            s.us_per_pass.map_or("-".into(), |u| format!("{u:.1}")),
            s.network_share * 100.0,
            s.strategy_share * 100.0,
            p
        );
        for m in s.per_model.iter().flatten() {
            println!(
                "  {:<32} {:>5} {:>5.0}% {:>7.2} {:>9} {:>7} {:>6.2}",
                format!("model {} alone", m.model),
                s.instances,
                m.success_rate * 100.0,
                m.mean_episode_length,
                "-",
                "-",
                m.mean_el_over_lower_bound
            );
        }
        let failed = short_names(&s.results, |r| !r.success);
        if !failed.is_empty() {
            println!(
                "  {} failed ({}), {} of them ending with an agent walled in by parked agents",
                failed.len(),
                failed.join(" "),
                s.failures_walled_in
            );
        }
        // LaCAM's plans: those it completed after every member failed, and those it shortened.
        for (shortened, what) in [
            (false, "finished by LaCAM after every member failed"),
            (true, "shortened by LaCAM"),
        ] {
            let names = short_names(&s.results, |r| {
                r.finish
                    .as_ref()
                    .is_some_and(|f| f.shortened.is_some() == shortened)
            });
            if !names.is_empty() {
                println!("  {} {what} ({})", names.len(), names.join(" "));
            }
        }
    }
}

/// The names of the results that `keep` picks, shortened to the instance number where a test set
/// numbers them (`…#70` → `70`).
fn short_names(results: &[InstanceResult], keep: impl Fn(&InstanceResult) -> bool) -> Vec<&str> {
    results
        .iter()
        .filter(|r| keep(r))
        .map(|r| r.name.rsplit('#').next().unwrap_or(&r.name))
        .collect()
}
