//! Rerun recordings of solves (`eph-solve --rerun FILE.rrd`, `--rerun-connect`, `--rerun-spawn`).
//!
//! The only module that knows about Rerun (cargo feature `rerun`, on by default). A
//! [`MemberRecorder`] is a [`StepObserver`]: it is fed by [`Planner::replay`], which re-runs a
//! member exactly, so recording never touches a decision. [`record_solve`] does the whole job for
//! the CLI: it replays the chosen members, checks that each replay reproduces the solve, logs the
//! scene, the steps, a summary and a blueprint, and flushes.
//!
//! What is logged, on the `step` sequence timeline (x = column + 0.5, y = row + 0.5, one cell =
//! one scene unit; row 0 at the top, as in the map file):
//!
//! | entity | archetype | when |
//! |---|---|---|
//! | `map` | Image (free cells light, obstacles dark) | static |
//! | `goals` | Boxes2D, one outlined cell per agent in its colour, label = agent | static |
//! | `summary` | TextDocument (markdown): instance, outcome, selected member, member table | static |
//! | `members` | AnnotationContext: the colour and name of each move reason | static |
//! | `members/<k>_<config>/agents` | Points2D: positions at `t`; colours, radii, labels static | t = 0..=steps |
//! | `.../reasons` | Points2D, class id = why the agent makes the move from `t` to `t+1` | t = 0..steps |
//! | `.../moves` | Arrows2D: the moves executed from `t`, coloured by reason | t = 0..steps |
//! | `.../trail` | LineStrips2D: only the segments entered at `t` (visible range −∞..cursor) | t = 1..=steps |
//! | `.../plan` | LineStrips2D: every agent's whole path, faint | static |
//! | `.../comm` | LineStrips2D: the communicating pairs of step `t` | t = 0..steps |
//! | `.../stats/{at_goal,conflicts,escapes,comm_pairs}` | Scalars | per step |
//! | `.../stats/reasons/<reason>` | Scalars: how many agents moved for that reason | per step |
//! | `.../events` | TextLog: the stop reason, the final result | at the end |
//! | `.../summary` | TextDocument: this member's result | static |
//!
//! The path so far is drawn from per-step segments rather than re-logged whole at every step, so a
//! recording grows linearly with the number of steps; the blueprint sets the visible time range of
//! `trail` to everything up to the cursor.

use std::path::{Path, PathBuf};
use std::str::FromStr as _;
use std::time::{Duration, Instant};

use ::rerun as rr;
use rayon::prelude::*;
use rr::blueprint::components::{
    ActiveTab, ColumnShare, ContainerKind, IncludedContent, PanelState, PlayState, QueryExpression,
    RootContainer, RowShare, TimelineName, ViewClass, VisibleTimeRange,
};
use rr::external::re_log_types::{BlueprintActivationCommand, LogMsg};
use rr::external::re_sdk_types::blueprint::archetypes::{
    ContainerBlueprint, PanelBlueprint, TimePanelBlueprint, ViewBlueprint, ViewContents,
    ViewportBlueprint, VisibleTimeRanges, VisualBounds2D,
};
use rr::external::re_sdk_types::datatypes::{self as dt, TimeRange, TimeRangeBoundary};
use rr::external::uuid::Uuid;
use rr::{Color, RecordingStream};

use super::{Reason, StepObserver, StepRecord, StoppedRecord};
use crate::ensemble::config::paper_name;
use crate::ensemble::{MemberConfig, MemberRun};
use crate::error::{Error, Result};
use crate::grid::{Grid, Pos};
use crate::planner::{Outcome, Planner, Problem};
use crate::solution::arrived;

/// The sequence timeline every step is logged on.
pub const TIMELINE: &str = "step";
/// The Rerun application id of eph recordings.
pub const APPLICATION_ID: &str = "eph";
/// The viewer address `--rerun-connect` uses without a URL.
pub const DEFAULT_CONNECT_URL: &str = "rerun+http://127.0.0.1:9876/proxy";

/// Where a recording goes; several can be combined.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Sink {
    /// Save to an `.rrd` file.
    File(PathBuf),
    /// Stream over gRPC to a running viewer (`rerun`), e.g. [`DEFAULT_CONNECT_URL`].
    Connect(String),
    /// Start a viewer (the `rerun` executable on `PATH`) and stream to it.
    Spawn,
}

impl Sink {
    /// Checks a sink before the (slow) solve: a file's folder must exist, a connect URL must be
    /// a Rerun proxy URL.
    pub fn check(&self) -> Result<()> {
        match self {
            Sink::Connect(url) => {
                proxy_uri(url)?;
            }
            Sink::File(path) => {
                let dir = path.parent().filter(|d| !d.as_os_str().is_empty());
                if let Some(dir) = dir.filter(|d| !d.is_dir()) {
                    return Err(Error::usage(
                        format!(
                            "--rerun {}: folder {} does not exist",
                            path.display(),
                            dir.display()
                        ),
                        "create the folder first, or give another path",
                    ));
                }
            }
            Sink::Spawn => {}
        }
        Ok(())
    }
}

fn proxy_uri(url: &str) -> Result<rr::external::re_uri::ProxyUri> {
    rr::external::re_uri::ProxyUri::from_str(url).map_err(|e| {
        Error::usage(
            format!("--rerun-connect {url}: not a Rerun viewer address: {e}"),
            format!("give a proxy URL such as {DEFAULT_CONNECT_URL}, or omit the URL"),
        )
    })
}

/// The reasons in class-id order (the annotation context of `members`).
pub const REASONS: [(Reason, &str, &str, [u8; 3]); 5] = [
    (
        Reason::Network,
        "network",
        "network argmax",
        [235, 235, 235],
    ),
    (
        Reason::AstarGuidance,
        "astar_guidance",
        "A* guidance",
        [59, 130, 246],
    ),
    (
        Reason::Rechosen,
        "rechosen",
        "conflict re-choice",
        [245, 158, 11],
    ),
    (
        Reason::Escape,
        "escape",
        "escape policy (AEP)",
        [217, 70, 239],
    ),
    (
        Reason::ForcedStay,
        "forced_stay",
        "forced stay",
        [239, 68, 68],
    ),
];

/// The class id of a reason in the annotation context.
pub fn reason_class(r: Reason) -> u16 {
    REASONS.iter().position(|x| x.0 == r).unwrap_or(0) as u16
}

/// A short, entity-path-safe name of a member config, e.g. `astar2_rho4_aep_astar2`.
pub fn member_slug(config: &MemberConfig) -> String {
    if !config.step_infer {
        return "plain".into();
    }
    let k = |k| paper_name(k).replace("A*", "astar");
    let mut s = match config.guidance {
        Some(g) => format!("{}_rho{}", k(g), config.radius),
        None => "noguide".into(),
    };
    if let Some(e) = config.escape {
        s.push_str("_aep_");
        s.push_str(&k(e));
    }
    s
}

/// The entity path under which member `index` is recorded, e.g. `members/05_astar2_rho4`.
pub fn member_entity(index: usize, config: &MemberConfig) -> String {
    format!("members/{index:02}_{}", member_slug(config))
}

/// Cell centre in scene units.
#[inline]
fn xy(p: Pos) -> [f32; 2] {
    [p.col as f32 + 0.5, p.row as f32 + 0.5]
}

/// A distinct, deterministic colour per agent (golden-ratio hue steps).
pub fn agent_color(a: usize) -> [u8; 3] {
    let h = (a as f32 * 0.618_034 + 0.11).fract() * 6.0;
    let (s, v) = if a.is_multiple_of(2) {
        (0.80, 0.95)
    } else {
        (0.65, 0.80)
    };
    let c = v * s;
    let x = c * (1.0 - ((h % 2.0) - 1.0).abs());
    let (r, g, b) = match h as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    let m = v - c;
    let q = |f: f32| ((f + m) * 255.0).round() as u8;
    [q(r), q(g), q(b)]
}

fn rgb(c: [u8; 3]) -> Color {
    Color::from_rgb(c[0], c[1], c[2])
}

fn rgba(c: [u8; 3], a: u8) -> Color {
    Color::from_unmultiplied_rgba(c[0], c[1], c[2], a)
}

/// 64-bit FNV-1a, for recording and blueprint ids that depend only on the inputs.
#[derive(Clone, Copy)]
struct Fnv(u64);

impl Fnv {
    fn new() -> Fnv {
        Fnv(0xcbf2_9ce4_8422_2325)
    }
    fn bytes(mut self, b: &[u8]) -> Fnv {
        for &x in b {
            self.0 ^= x as u64;
            self.0 = self.0.wrapping_mul(0x0100_0000_01b3);
        }
        // A separator, so that ("ab", "c") and ("a", "bc") differ.
        self.0 ^= 0xff;
        self.0 = self.0.wrapping_mul(0x0100_0000_01b3);
        self
    }
    fn str(self, s: &str) -> Fnv {
        self.bytes(s.as_bytes())
    }
    fn num(self, n: u64) -> Fnv {
        self.bytes(&n.to_le_bytes())
    }
}

/// The recording id of a solve: the same instance, model file, members, step cap and recorded
/// members always give the same id (so re-sending a solve to a viewer replaces it), different
/// inputs give different ids.
pub fn recording_id(
    problem: &Problem,
    models: &[&Path],
    members: &[MemberConfig],
    max_steps: usize,
    recorded: &[usize],
) -> String {
    let i = problem.instance();
    let mut h = Fnv::new()
        .str(&i.name)
        .num(i.grid.height() as u64)
        .num(i.grid.width() as u64);
    let cells: Vec<u8> = i.grid.cells().iter().map(|&b| b as u8).collect();
    h = h.bytes(&cells);
    for p in i.starts.iter().chain(&i.goals) {
        h = h.num(p.row as u64).num(p.col as u64);
    }
    for m in models {
        h = h.str(
            &m.file_name()
                .map(|f| f.to_string_lossy())
                .unwrap_or_default(),
        );
        h = h.num(std::fs::metadata(m).map_or(0, |md| md.len()));
    }
    for m in members {
        h = h.str(&m.reference_tuple());
    }
    h = h.num(max_steps as u64);
    for &k in recorded {
        h = h.num(k as u64);
    }
    let slug: String = i
        .name
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '-' })
        .take(40)
        .collect();
    format!("eph-{slug}-{:016x}", h.0)
}

fn rerun_error(what: &str, e: impl std::fmt::Display) -> Error {
    Error::usage(
        format!("Rerun recording: {what}: {e}"),
        "check the --rerun path or viewer address; record to a file with --rerun FILE.rrd",
    )
}

/// An open recording: the scene (map, goals) is logged when it starts.
pub struct Recording {
    rec: RecordingStream,
    id: String,
    files: Vec<PathBuf>,
    streams: bool,
    grid_size: [usize; 2],
    goals: Vec<Pos>,
}

impl std::fmt::Debug for Recording {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recording")
            .field("id", &self.id)
            .field("files", &self.files)
            .finish_non_exhaustive()
    }
}

impl Recording {
    /// Opens the sinks and logs the static scene of `problem`.
    pub fn start(sinks: &[Sink], problem: &Problem, recording_id: &str) -> Result<Recording> {
        let mut boxed: Vec<Box<dyn rr::sink::LogSink>> = Vec::new();
        let mut files = Vec::new();
        let mut streams = false;
        for s in sinks {
            match s {
                Sink::File(path) => {
                    let sink = rr::sink::FileSink::new(path.clone())
                        .map_err(|e| rerun_error(&format!("cannot write {}", path.display()), e))?;
                    boxed.push(Box::new(sink));
                    files.push(path.clone());
                }
                Sink::Connect(url) => {
                    boxed.push(Box::new(rr::sink::GrpcSink::new(proxy_uri(url)?)));
                    streams = true;
                }
                Sink::Spawn => {
                    let info = rr::spawn(&rr::SpawnOptions::default()).map_err(|e| {
                        Error::usage(
                            format!("cannot start the Rerun viewer: {e}"),
                            "install it with `pip install rerun-sdk==0.36.3` (puts `rerun` on PATH), \
                             or save with --rerun FILE.rrd and open it later",
                        )
                    })?;
                    let url = format!("rerun+http://127.0.0.1:{}/proxy", info.port);
                    boxed.push(Box::new(rr::sink::GrpcSink::new(proxy_uri(&url)?)));
                    streams = true;
                }
            }
        }
        if boxed.is_empty() {
            return Err(Error::usage(
                "Rerun recording: no sink given",
                "give --rerun FILE.rrd, --rerun-connect [URL] or --rerun-spawn",
            ));
        }
        let instance = problem.instance();
        // Few, large chunks: a chunk carries its own schema, so per-step chunks would make the
        // file several times larger than its data. Streams still flush four times a second.
        let batching = rr::log::ChunkBatcherConfig {
            flush_tick: Duration::from_millis(if streams { 250 } else { 10_000 }),
            flush_num_bytes: 8 << 20,
            ..rr::log::ChunkBatcherConfig::DEFAULT
        };
        let rec = rr::RecordingStreamBuilder::new(APPLICATION_ID)
            .batcher_config(batching)
            .recording_id(recording_id)
            .send_properties(true)
            .recording_name(format!("eph: {}", instance.name))
            .enabled(true)
            .set_sinks(boxed)
            .map_err(|e| rerun_error("cannot start the recording", e))?;
        let recording = Recording {
            rec,
            id: recording_id.to_string(),
            files,
            streams,
            grid_size: [instance.grid.height(), instance.grid.width()],
            goals: instance.goals.clone(),
        };
        recording.log_scene(&instance.grid)?;
        Ok(recording)
    }

    /// The recording id.
    pub fn id(&self) -> &str {
        &self.id
    }

    /// The underlying Rerun stream, to log more.
    pub fn stream(&self) -> &RecordingStream {
        &self.rec
    }

    fn log_scene(&self, grid: &Grid) -> Result<()> {
        let rec = &self.rec;
        let e = |x| rerun_error("cannot log the scene", x);
        let pixels: Vec<u8> = grid
            .cells()
            .iter()
            .map(|&b| if b { 70 } else { 228 })
            .collect();
        rec.log_static(
            "map",
            &rr::Image::from_l8(pixels, [grid.width() as u32, grid.height() as u32])
                .with_draw_order(-10.0),
        )
        .map_err(e)?;
        let n = self.goals.len();
        rec.log_static(
            "goals",
            &rr::Boxes2D::from_centers_and_half_sizes(
                self.goals.iter().map(|&g| xy(g)),
                std::iter::repeat_n([0.36, 0.36], n),
            )
            .with_colors((0..n).map(|a| rgb(agent_color(a))))
            .with_radii([0.07])
            .with_labels((0..n).map(|a| format!("goal {a}")))
            .with_show_labels(false)
            .with_draw_order(5.0),
        )
        .map_err(e)?;
        rec.log_static(
            "members",
            &rr::AnnotationContext::new(REASONS.iter().enumerate().map(|(k, r)| {
                (
                    k as u16,
                    r.2,
                    rr::datatypes::Rgba32::from_rgb(r.3[0], r.3[1], r.3[2]),
                )
            })),
        )
        .map_err(e)?;
        Ok(())
    }

    /// An observer for one member's episode, logged under [`member_entity`]`(index, config)`.
    pub fn member(&self, index: usize, config: &MemberConfig) -> Result<MemberRecorder> {
        let root = member_entity(index, config);
        let rec = self.rec.clone();
        let n = self.goals.len();
        let e = |x| rerun_error("cannot log a member", x);
        rec.log_static(
            format!("{root}/agents"),
            &rr::Points2D::update_fields()
                .with_colors((0..n).map(|a| rgb(agent_color(a))))
                .with_radii([0.42])
                .with_labels((0..n).map(|a| a.to_string()))
                .with_draw_order(30.0),
        )
        .map_err(e)?;
        rec.log_static(
            format!("{root}/reasons"),
            &rr::Points2D::update_fields()
                .with_radii([0.15])
                .with_show_labels(false)
                .with_draw_order(31.0),
        )
        .map_err(e)?;
        rec.log_static(
            format!("{root}/moves"),
            &rr::Arrows2D::update_fields()
                .with_radii([0.06])
                .with_show_labels(false)
                .with_draw_order(32.0),
        )
        .map_err(e)?;
        rec.log_static(
            format!("{root}/comm"),
            &rr::LineStrips2D::update_fields()
                .with_colors([Color::from_unmultiplied_rgba(34, 211, 238, 150)])
                .with_radii([0.05])
                .with_draw_order(25.0),
        )
        .map_err(e)?;
        rec.log_static(
            format!("{root}/trail"),
            &rr::LineStrips2D::update_fields()
                .with_radii([0.12])
                .with_draw_order(20.0),
        )
        .map_err(e)?;
        let series = [
            ("at_goal", "agents at goal", [34, 197, 94]),
            ("conflicts", "conflicts resolved", [245, 158, 11]),
            ("escapes", "escape triggers", [217, 70, 239]),
            ("comm_pairs", "communicating pairs", [34, 211, 238]),
        ];
        for (path, name, c) in series {
            rec.log_static(
                format!("{root}/stats/{path}"),
                &rr::SeriesLines::new()
                    .with_names([name])
                    .with_colors([rgb(c)]),
            )
            .map_err(e)?;
        }
        for r in REASONS {
            rec.log_static(
                format!("{root}/stats/reasons/{}", r.1),
                &rr::SeriesLines::new().with_names([r.2]).with_colors([rgb(
                    if r.0 == Reason::Network {
                        [120, 120, 120]
                    } else {
                        r.3
                    },
                )]),
            )
            .map_err(e)?;
        }
        Ok(MemberRecorder {
            rec,
            root,
            index,
            config: *config,
            goals: self.goals.clone(),
            trajectory: Vec::new(),
            stopped: None,
            error: None,
            logging: Duration::ZERO,
            scratch: Scratch::default(),
        })
    }

    /// Logs the solve's summary (static `summary`).
    pub fn log_summary(&self, markdown: &str) -> Result<()> {
        self.rec
            .log_static("summary", &rr::TextDocument::from_markdown(markdown))
            .map_err(|e| rerun_error("cannot log the summary", e))
    }

    /// Sends the layout: the map with the `shown` member's agents and paths (one tab per
    /// recorded member), its per-step plots and the summary; paused on the `step` timeline.
    pub fn send_blueprint(&self, recorded: &[(usize, MemberConfig)], shown: usize) -> Result<()> {
        let e = |x| rerun_error("cannot build the blueprint", x);
        let bp = BlueprintBuilder::new(&self.id).map_err(e)?;
        let [h, w] = self.grid_size.map(|v| v as f32);
        let mut tabs = Vec::new();
        let mut active = None;
        for &(k, c) in recorded {
            let root = member_entity(k, &c);
            let title = format!("member {k}: {}", c.name());
            let view = bp
                .view(
                    "2D",
                    &title,
                    &[
                        "+ /map".to_string(),
                        "+ /goals".to_string(),
                        format!("+ /{root}/**"),
                        format!("- /{root}/stats/**"),
                        format!("- /{root}/summary"),
                        format!("- /{root}/events"),
                    ],
                    &[format!("{root}/trail")],
                    Some([-1.0, -1.0, w + 1.0, h + 1.0]),
                )
                .map_err(e)?;
            if k == shown {
                active = Some(view.clone());
            }
            tabs.push(view);
        }
        let shown_root = recorded
            .iter()
            .find(|(k, _)| *k == shown)
            .map(|(k, c)| member_entity(*k, c))
            .unwrap_or_default();
        let at_goal: Vec<String> = recorded
            .iter()
            .map(|(k, c)| format!("+ /{}/stats/at_goal", member_entity(*k, c)))
            .collect();
        let plots = [
            bp.view(
                "TimeSeries",
                if recorded.len() > 1 {
                    "agents at goal (every recorded member)"
                } else {
                    "agents at goal"
                },
                &at_goal,
                &[],
                None,
            )
            .map_err(e)?,
            bp.view(
                "TimeSeries",
                "conflicts resolved, escape triggers",
                &[
                    format!("+ /{shown_root}/stats/conflicts"),
                    format!("+ /{shown_root}/stats/escapes"),
                ],
                &[],
                None,
            )
            .map_err(e)?,
            bp.view(
                "TimeSeries",
                "why agents moved (agents per reason)",
                &[format!("+ /{shown_root}/stats/reasons/**")],
                &[],
                None,
            )
            .map_err(e)?,
            bp.view(
                "TextDocument",
                "summary",
                &["+ /summary".to_string()],
                &[],
                None,
            )
            .map_err(e)?,
        ];
        let left = if tabs.len() == 1 {
            tabs.pop().unwrap_or_default()
        } else {
            bp.container(ContainerKind::Tabs, &tabs, &[], active.as_deref())
                .map_err(e)?
        };
        let right = bp
            .container(ContainerKind::Vertical, &plots, &[1.0, 1.0, 1.0, 1.2], None)
            .map_err(e)?;
        let root = bp
            .container(ContainerKind::Horizontal, &[left, right], &[2.6, 1.0], None)
            .map_err(e)?;
        bp.finish(&root, &self.rec).map_err(e)
    }

    /// Flushes everything; for files, writes the footer. Returns the size of each file.
    pub fn finish(self) -> Result<Vec<(PathBuf, u64)>> {
        let flushed = if self.streams {
            self.rec.flush_with_timeout(Duration::from_secs(30))
        } else {
            self.rec.flush_blocking()
        };
        flushed.map_err(|e| {
            Error::usage(
                format!("Rerun recording: could not deliver every message: {e}"),
                "is the viewer still running? check --rerun-connect's address, or save with --rerun FILE.rrd",
            )
        })?;
        self.rec.finalize_deferred_sinks();
        drop(self.rec);
        self.files
            .iter()
            .map(|p| {
                let len = std::fs::metadata(p).map_err(|e| Error::io(p, e))?.len();
                Ok((p.clone(), len))
            })
            .collect()
    }
}

/// Reused per-step buffers (logging allocates nothing per agent beyond these).
#[derive(Default)]
struct Scratch {
    points: Vec<[f32; 2]>,
    classes: Vec<u16>,
    origins: Vec<[f32; 2]>,
    vectors: Vec<[f32; 2]>,
    arrow_classes: Vec<u16>,
    strips: Vec<[[f32; 2]; 2]>,
    strip_colors: Vec<Color>,
    comm: Vec<[[f32; 2]; 2]>,
}

/// Logs one member's episode; feed it with [`Planner::replay`], then call [`MemberRecorder::finish`].
pub struct MemberRecorder {
    rec: RecordingStream,
    root: String,
    index: usize,
    config: MemberConfig,
    goals: Vec<Pos>,
    /// Positions at t = 0..=steps, `[t][agent]` (for the static plan and the summary).
    trajectory: Vec<Vec<Pos>>,
    stopped: Option<(usize, String)>,
    error: Option<String>,
    logging: Duration,
    scratch: Scratch,
}

impl std::fmt::Debug for MemberRecorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MemberRecorder")
            .field("root", &self.root)
            .field("steps", &self.trajectory.len().saturating_sub(1))
            .finish_non_exhaustive()
    }
}

impl MemberRecorder {
    /// The member's entity path.
    pub fn entity(&self) -> &str {
        &self.root
    }

    /// Time spent inside the observer callbacks (building and handing over the log rows).
    pub fn logging_time(&self) -> Duration {
        self.logging
    }

    fn keep<E: std::fmt::Display>(&mut self, r: std::result::Result<(), E>) {
        if let Err(e) = r {
            self.error.get_or_insert_with(|| e.to_string());
        }
    }

    fn path(&self, leaf: &str) -> String {
        format!("{}/{leaf}", self.root)
    }

    fn scalar(&mut self, leaf: &str, v: f64) {
        let r = self.rec.log(self.path(leaf), &rr::Scalars::single(v));
        self.keep(r);
    }

    fn log_positions(&mut self, t: usize, positions: &[Pos]) {
        self.rec.set_time_sequence(TIMELINE, t as i64);
        let path = self.path("agents");
        let s = &mut self.scratch;
        s.points.clear();
        s.points.extend(positions.iter().map(|&p| xy(p)));
        let r = self.rec.log(
            path,
            &rr::Points2D::update_fields().with_positions(s.points.iter().copied()),
        );
        self.keep(r);
        let at_goal = arrived(positions, &self.goals);
        self.scalar("stats/at_goal", at_goal as f64);
    }

    /// Clears the per-step overlays (reasons, moves, communication) at the current time.
    fn clear_overlays(&mut self) {
        let none: [[f32; 2]; 0] = [];
        let r = self.rec.log(
            self.path("reasons"),
            &rr::Points2D::update_fields()
                .with_positions(none)
                .with_class_ids([0u16; 0]),
        );
        self.keep(r);
        let r = self.rec.log(
            self.path("moves"),
            &rr::Arrows2D::update_fields()
                .with_origins(none)
                .with_vectors(none)
                .with_class_ids([0u16; 0]),
        );
        self.keep(r);
        let r = self.rec.log(
            self.path("comm"),
            &rr::LineStrips2D::update_fields().with_strips([[[0f32; 2]; 0]; 0]),
        );
        self.keep(r);
    }

    /// Logs the final state, the static plan, the events and this member's summary; checks the
    /// episode against `run` (the member's result in the solve), when given.
    pub fn finish(mut self, run: Option<&MemberRun>) -> Result<MemberReport> {
        let started = Instant::now();
        if let Some(run) = run {
            if run.trajectory != self.trajectory && !self.trajectory.is_empty() {
                return Err(Error::Runtime {
                    message: format!(
                        "internal error: replaying member {} for the Rerun recording gave a different episode",
                        self.index
                    ),
                    fix: "this is a bug in eph; please report it".into(),
                });
            }
        }
        let steps = self.trajectory.len().saturating_sub(1);
        let last = self.trajectory.last().cloned().unwrap_or_default();
        if self.stopped.is_none() && !last.is_empty() {
            self.log_positions(steps, &last);
            self.clear_overlays();
        }
        // The whole route of every agent, faint and static, so paths are visible at any time.
        let n = self.goals.len();
        let mut strips: Vec<Vec<[f32; 2]>> = vec![Vec::new(); n];
        for (a, strip) in strips.iter_mut().enumerate() {
            let mut prev = None;
            for step in &self.trajectory {
                if prev != Some(step[a]) {
                    strip.push(xy(step[a]));
                    prev = Some(step[a]);
                }
            }
        }
        let r = self.rec.log_static(
            self.path("plan"),
            &rr::LineStrips2D::new(strips)
                .with_colors((0..n).map(|a| rgba(agent_color(a), 110)))
                .with_radii([0.055])
                .with_draw_order(15.0),
        );
        self.keep(r);
        let on_goal = arrived(&last, &self.goals);
        let success = !last.is_empty() && on_goal == n;
        self.rec.set_time_sequence(
            TIMELINE,
            self.stopped.as_ref().map_or(steps, |s| s.0) as i64,
        );
        if let Some((t, reason)) = self.stopped.clone() {
            let r = self.rec.log(
                self.path("events"),
                &rr::TextLog::new(format!("stopped at step {t}: {reason}"))
                    .with_level(rr::TextLogLevel::WARN),
            );
            self.keep(r);
        }
        let result = format!(
            "{}: {on_goal}/{n} agents at their goals after {steps} steps",
            if success { "success" } else { "no success" }
        );
        let r = self.rec.log(
            self.path("events"),
            &rr::TextLog::new(result.clone()).with_level(rr::TextLogLevel::INFO),
        );
        self.keep(r);
        let mut md = format!(
            "## member {}: {}\n\n`{}`\n\n{result}\n",
            self.index,
            self.config.name(),
            self.config.reference_tuple()
        );
        if let Some((t, reason)) = &self.stopped {
            md.push_str(&format!("\nstopped at step {t}: {reason}\n"));
        }
        let r = self
            .rec
            .log_static(self.path("summary"), &rr::TextDocument::from_markdown(md));
        self.keep(r);
        self.logging += started.elapsed();
        if let Some(e) = self.error {
            return Err(rerun_error("cannot log a step", e));
        }
        Ok(MemberReport {
            index: self.index,
            entity: self.root,
            steps,
            success,
            logging: self.logging,
        })
    }
}

/// What one recorded member took.
#[derive(Clone, Debug)]
pub struct MemberReport {
    pub index: usize,
    pub entity: String,
    pub steps: usize,
    pub success: bool,
    /// Time spent building and handing over log rows (inside the observer and `finish`).
    pub logging: Duration,
}

impl StepObserver for MemberRecorder {
    fn on_step(&mut self, s: &StepRecord<'_>) {
        let started = Instant::now();
        let t = s.t;
        if self.trajectory.is_empty() {
            self.trajectory.push(s.positions.to_vec());
        }
        self.trajectory.push(s.next.to_vec());
        self.log_positions(t, s.positions);
        let mut counts = [0usize; REASONS.len()];
        {
            let sc = &mut self.scratch;
            sc.classes.clear();
            sc.origins.clear();
            sc.vectors.clear();
            sc.arrow_classes.clear();
            for (a, &r) in s.reasons.iter().enumerate() {
                let c = reason_class(r);
                counts[c as usize] += 1;
                sc.classes.push(c);
                let (dr, dc) = s.executed_moves[a].delta();
                if (dr, dc) != (0, 0) {
                    sc.origins.push(xy(s.positions[a]));
                    sc.vectors.push([dc as f32 * 0.8, dr as f32 * 0.8]);
                    sc.arrow_classes.push(c);
                }
            }
            sc.comm.clear();
            for &(i, j) in s.comm_pairs {
                // The mask is directed; draw each talking pair once.
                if i < j || !s.comm_pairs.contains(&(j, i)) {
                    sc.comm
                        .push([xy(s.positions[i as usize]), xy(s.positions[j as usize])]);
                }
            }
        }
        let sc = &self.scratch;
        let r = self.rec.log(
            self.path("reasons"),
            &rr::Points2D::update_fields()
                .with_positions(sc.points.iter().copied())
                .with_class_ids(sc.classes.iter().copied()),
        );
        self.keep(r);
        let sc = &self.scratch;
        let r = self.rec.log(
            self.path("moves"),
            &rr::Arrows2D::update_fields()
                .with_origins(sc.origins.iter().copied())
                .with_vectors(sc.vectors.iter().copied())
                .with_class_ids(sc.arrow_classes.iter().copied()),
        );
        self.keep(r);
        let sc = &self.scratch;
        let r = self.rec.log(
            self.path("comm"),
            &rr::LineStrips2D::update_fields().with_strips(sc.comm.iter().copied()),
        );
        self.keep(r);
        self.scalar("stats/conflicts", s.conflicts as f64);
        self.scalar("stats/escapes", s.escapes as f64);
        self.scalar("stats/comm_pairs", s.comm_pairs.len() as f64);
        for (k, r) in REASONS.iter().enumerate() {
            self.scalar(&format!("stats/reasons/{}", r.1), counts[k] as f64);
        }
        // The trail: only the segments entered at t + 1.
        {
            let sc = &mut self.scratch;
            sc.strips.clear();
            sc.strip_colors.clear();
            for (a, (&p, &q)) in s.positions.iter().zip(s.next).enumerate() {
                if p != q {
                    sc.strips.push([xy(p), xy(q)]);
                    sc.strip_colors.push(rgb(agent_color(a)));
                }
            }
        }
        self.rec.set_time_sequence(TIMELINE, t as i64 + 1);
        let sc = &self.scratch;
        let r = self.rec.log(
            self.path("trail"),
            &rr::LineStrips2D::update_fields()
                .with_strips(sc.strips.iter().copied())
                .with_colors(sc.strip_colors.iter().copied()),
        );
        self.keep(r);
        self.logging += started.elapsed();
    }

    fn on_stopped(&mut self, s: &StoppedRecord<'_>) {
        let started = Instant::now();
        if self.trajectory.is_empty() {
            self.trajectory.push(s.positions.to_vec());
        }
        self.log_positions(s.t, s.positions);
        self.clear_overlays();
        self.stopped = Some((s.t, s.reason.to_string()));
        self.logging += started.elapsed();
    }
}

/// Builds a blueprint store by hand (the SDK's Rust API cannot set per-entity time ranges), with
/// ids derived from the recording id.
struct BlueprintBuilder {
    rec: RecordingStream,
    storage: rr::sink::MemorySinkStorage,
    salt: Fnv,
    counter: std::cell::Cell<u64>,
}

impl BlueprintBuilder {
    fn new(recording_id: &str) -> rr::RecordingStreamResult<BlueprintBuilder> {
        let (rec, storage) = rr::RecordingStreamBuilder::new(APPLICATION_ID)
            .recording_id(format!("{recording_id}-blueprint"))
            .enabled(true)
            .blueprint()
            .memory()?;
        rec.set_time_sequence("blueprint", 0);
        Ok(BlueprintBuilder {
            rec,
            storage,
            salt: Fnv::new().str(recording_id),
            counter: std::cell::Cell::new(0),
        })
    }

    fn uuid(&self) -> Uuid {
        let k = self.counter.get();
        self.counter.set(k + 1);
        let a = self.salt.num(k).0;
        let b = Fnv::new().num(a).num(k).0;
        Uuid::from_u64_pair(a, b)
    }

    /// Logs a view and returns its blueprint path (`view/<uuid>`).
    fn view(
        &self,
        class: &str,
        name: &str,
        contents: &[String],
        trails: &[String],
        bounds: Option<[f32; 4]>,
    ) -> rr::RecordingStreamResult<String> {
        let id = self.uuid();
        let path = format!("view/{id}");
        self.rec.log(
            format!("{path}/ViewContents"),
            &ViewContents::new(contents.iter().map(|q| QueryExpression(q.as_str().into()))),
        )?;
        self.rec.log(
            path.as_str(),
            &ViewBlueprint::new(ViewClass(class.into()))
                .with_display_name(name)
                .with_space_origin("/"),
        )?;
        if let Some([x0, y0, x1, y1]) = bounds {
            self.rec.log(
                format!("{path}/VisualBounds2D"),
                &VisualBounds2D::new(rr::blueprint::components::VisualBounds2D(dt::Range2D {
                    x_range: [x0 as f64, x1 as f64].into(),
                    y_range: [y0 as f64, y1 as f64].into(),
                })),
            )?;
        }
        for entity in trails {
            let range = VisibleTimeRange(dt::VisibleTimeRange {
                timeline: TIMELINE.into(),
                range: TimeRange {
                    start: TimeRangeBoundary::Infinite,
                    end: TimeRangeBoundary::AT_CURSOR,
                },
            });
            self.rec.log(
                ViewContents::blueprint_base_visualizer_path_for_entity(
                    id,
                    &rr::EntityPath::from(entity.as_str()),
                ),
                &VisibleTimeRanges::new([range]),
            )?;
        }
        Ok(path)
    }

    /// Logs a container of `children` (blueprint paths) and returns its path.
    fn container(
        &self,
        kind: ContainerKind,
        children: &[String],
        shares: &[f32],
        active: Option<&str>,
    ) -> rr::RecordingStreamResult<String> {
        let id = self.uuid();
        let path = format!("container/{id}");
        let mut c = ContainerBlueprint::new(kind)
            .with_contents(children.iter().map(|p| IncludedContent(p.as_str().into())));
        if !shares.is_empty() {
            if kind == ContainerKind::Vertical {
                c = c.with_row_shares(shares.iter().map(|&s| RowShare(dt::Float32(s))));
            } else {
                c = c.with_col_shares(shares.iter().map(|&s| ColumnShare(dt::Float32(s))));
            }
        }
        if let Some(a) = active {
            c = c.with_active_tab(ActiveTab(dt::EntityPath::from(a)));
        }
        self.rec.log(path.as_str(), &c)?;
        Ok(path)
    }

    fn finish(self, root: &str, target: &RecordingStream) -> rr::RecordingStreamResult<()> {
        let root_id = root.trim_start_matches("container/");
        let root_id = Uuid::parse_str(root_id).unwrap_or_default();
        self.rec.log(
            "viewport",
            &ViewportBlueprint::new()
                .with_root_container(RootContainer(root_id.into()))
                .with_auto_layout(false)
                .with_auto_views(false),
        )?;
        self.rec.log(
            "time_panel",
            &TimePanelBlueprint::new()
                .with_state(PanelState::Collapsed)
                .with_timeline(TimelineName(TIMELINE.into()))
                .with_play_state(PlayState::Paused),
        )?;
        for panel in ["blueprint_panel", "selection_panel"] {
            self.rec.log(
                panel,
                &PanelBlueprint::new().with_state(PanelState::Collapsed),
            )?;
        }
        let msgs: Vec<LogMsg> = self.storage.take();
        let Some(blueprint_id) = msgs.iter().find_map(|m| match m {
            LogMsg::SetStoreInfo(info) => Some(info.info.store_id.clone()),
            _ => None,
        }) else {
            return Ok(());
        };
        target.send_blueprint(
            msgs,
            BlueprintActivationCommand {
                blueprint_id,
                make_active: true,
                make_default: true,
            },
        );
        Ok(())
    }
}

/// Which members [`record_solve`] records.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Members {
    /// The selected member only.
    Best,
    /// Every member that ran.
    All,
}

/// What [`record_solve`] did.
#[derive(Clone, Debug)]
pub struct RecordReport {
    pub recording_id: String,
    pub members: Vec<MemberReport>,
    /// Wall time of replaying and recording (including the flush).
    pub elapsed: Duration,
    /// Each saved file and its size in bytes.
    pub files: Vec<(PathBuf, u64)>,
}

/// Records a finished solve: feeds the selected member (or every member) to a [`MemberRecorder`]
/// from the solve's step logs (`SolveOptions::log_steps`), or by replaying it where the solve kept
/// none; checks each against the solve, and logs scene, summary and blueprint.
pub fn record_solve(
    planner: &Planner,
    problem: &Problem,
    outcome: &Outcome,
    sinks: &[Sink],
    which: Members,
) -> Result<RecordReport> {
    let started = Instant::now();
    let solution = &outcome.solution;
    // Runs in `outcome.runs` are in member order; their ensemble indices are in the solution.
    let indices: Vec<usize> = solution.members.iter().map(|m| m.index).collect();
    let runs: Vec<usize> = match which {
        Members::Best => vec![outcome.selected_run],
        Members::All => (0..outcome.runs.len()).collect(),
    };
    let recorded: Vec<(usize, MemberConfig)> = runs
        .iter()
        .map(|&r| (indices[r], outcome.members[r]))
        .collect();
    let models: Vec<&Path> = planner.models().map(|m| m.path()).collect();
    let id = recording_id(
        problem,
        &models,
        &outcome.members,
        outcome.max_steps,
        &recorded.iter().map(|r| r.0).collect::<Vec<_>>(),
    );
    let recording = Recording::start(sinks, problem, &id)?;
    recording.send_blueprint(&recorded, solution.selected_member)?;
    // Members replay in parallel (`all`); each callback sets the step time before it logs, so
    // Rerun's per-thread time stays right even when rayon interleaves members on one thread.
    let reports = runs
        .par_iter()
        .map(|&r| {
            let mut recorder = recording.member(indices[r], &outcome.members[r])?;
            match &outcome.runs[r].log {
                // The solve kept this member's steps: no second rollout.
                Some(log) => log.replay(&mut recorder),
                None => {
                    planner.replay(
                        problem,
                        outcome.models[r],
                        &outcome.members[r],
                        outcome.max_steps,
                        &mut recorder,
                    )?;
                }
            }
            recorder.finish(Some(&outcome.runs[r]))
        })
        .collect::<Result<Vec<_>>>()?;
    recording.log_summary(&summary_markdown(problem, outcome))?;
    let files = recording.finish()?;
    Ok(RecordReport {
        recording_id: id,
        members: reports,
        elapsed: started.elapsed(),
        files,
    })
}

fn summary_markdown(problem: &Problem, outcome: &Outcome) -> String {
    let s = &outcome.solution;
    let i = problem.instance();
    let chosen = &outcome.members[outcome.selected_run];
    let mut md = format!(
        "# {}\n\n{} agents on a {}×{} grid, step cap {}.\n\n\
         **{}** — makespan {} (lower bound {}), sum of costs {} (lower bound {}).\n\n\
         Selected member **{}**: {} `{}`.\n\n\
         | member | config | success | steps | arrived |\n|---|---|---|---|---|\n",
        i.name,
        i.num_agents(),
        i.grid.height(),
        i.grid.width(),
        outcome.max_steps,
        if s.success { "success" } else { "no success" },
        s.makespan,
        problem.makespan_lower_bound(),
        s.sum_of_costs,
        problem.soc_lower_bound(),
        s.selected_member,
        chosen.name(),
        chosen.reference_tuple(),
    );
    for m in &s.members {
        md.push_str(&format!(
            "| {} | {} | {} | {} | {} |\n",
            m.index,
            if s.models.is_empty() {
                m.config.name()
            } else {
                format!("{} (model {})", m.config.name(), m.model)
            },
            if m.success { "yes" } else { "no" },
            m.episode_length,
            m.arrived
        ));
    }
    if !s.models.is_empty() {
        let list: Vec<String> = s
            .models
            .iter()
            .enumerate()
            .map(|(k, m)| format!("{k}: `{m}`"))
            .collect();
        md.push_str(&format!("\nModels: {}.\n", list.join(", ")));
    }
    md.push_str(
        "\nColours: each agent has its own colour (its goal is the outlined cell of that colour); \
         the inner dot says why it makes its next move: white network argmax, blue A* guidance, \
         orange conflict re-choice, magenta escape policy, red forced stay. Cyan lines: \
         communicating pairs.\n",
    );
    md
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::strategies::astar::AgentObstacles;

    #[test]
    fn slugs_are_path_safe_and_distinct() {
        let mut seen = std::collections::HashSet::new();
        for p in [
            crate::ensemble::Preset::EphRandom,
            crate::ensemble::Preset::EphStructured,
        ] {
            for m in p.members() {
                let s = member_slug(&m);
                assert!(
                    s.chars().all(|c| c.is_ascii_alphanumeric() || c == '_'),
                    "{s}"
                );
                seen.insert(s);
            }
        }
        assert!(seen.len() >= 22);
        let m = MemberConfig::infer(
            Some(AgentObstacles::OnGoal),
            4,
            Some(AgentObstacles::OnGoal),
        );
        assert_eq!(member_entity(12, &m), "members/12_astar2_rho4_aep_astar2");
        assert_eq!(member_slug(&MemberConfig::PLAIN), "plain");
    }

    #[test]
    fn agent_colours_differ() {
        let c: std::collections::HashSet<_> = (0..128).map(agent_color).collect();
        assert!(c.len() > 120);
    }

    #[test]
    fn recording_ids_follow_the_inputs() {
        let grid = Grid::open(4, 4);
        let p = Problem::from_grid(
            "tiny",
            grid,
            vec![Pos::new(0, 0), Pos::new(3, 3)],
            vec![Pos::new(0, 3), Pos::new(3, 0)],
        )
        .unwrap();
        let m = [MemberConfig::PLAIN];
        let a = recording_id(&p, &[], &m, 10, &[0]);
        assert_eq!(a, recording_id(&p, &[], &m, 10, &[0]));
        assert!(a.starts_with("eph-tiny-"));
        assert_ne!(a, recording_id(&p, &[], &m, 11, &[0]));
        let q = p.with_starts(vec![Pos::new(1, 0), Pos::new(3, 3)]).unwrap();
        assert_ne!(a, recording_id(&q, &[], &m, 10, &[0]));
    }
}
