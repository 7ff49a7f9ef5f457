//! The ONNX Runtime policy: loads a model that follows the contract in `models/README.md`,
//! checks it, and runs one graph call per environment step.
//!
//! `Session::run` needs `&mut`, so each worker thread owns an [`OnnxSession`] (one intra-op
//! thread: parallelism lives at the ensemble-member level). The model bytes are loaded once and
//! shared; the hidden state is per episode, in [`OnnxPolicy`].

use std::path::{Path, PathBuf};
use std::sync::Arc;

use ort::session::builder::GraphOptimizationLevel;
use ort::session::Session;
use ort::value::{TensorElementType, TensorRef, ValueType};

use super::{argmax, NetOutput, Passes, Policy, QValues, StepInput};
use crate::error::{Error, Result};
use crate::grid::Action;
use crate::observe::OBS_LEN;

/// Graph inputs in contract order: name, element type, rank, fixed trailing dims (-1 = dynamic).
const INPUTS: [(&str, TensorElementType, &[i64]); 7] = [
    ("obs", TensorElementType::Float32, &[-1, 6, 9, 9]),
    ("last_act", TensorElementType::Float32, &[-1, 5]),
    ("hidden", TensorElementType::Float32, &[-1, -1]),
    ("pass_agent", TensorElementType::Int64, &[-1]),
    ("pass_other", TensorElementType::Int64, &[-1]),
    ("pass_cell", TensorElementType::Int64, &[-1]),
    ("self_pass", TensorElementType::Int64, &[-1]),
];
const OUTPUTS: [(&str, TensorElementType, &[i64]); 3] = [
    ("q", TensorElementType::Float32, &[-1, 5]),
    ("hidden_out", TensorElementType::Float32, &[-1, -1]),
    ("comm", TensorElementType::Bool, &[-1]),
];

/// A checked model, cheap to clone; create one [`OnnxSession`] per worker thread from it.
#[derive(Clone, Debug)]
pub struct OnnxModel {
    path: PathBuf,
    bytes: Arc<[u8]>,
    hidden: usize,
}

impl OnnxModel {
    /// Reads and checks a model file against the contract.
    pub fn load(path: impl AsRef<Path>) -> Result<OnnxModel> {
        let path = path.as_ref().to_path_buf();
        super::runtime::ensure()?;
        let bytes: Arc<[u8]> = std::fs::read(&path)
            .map_err(|e| Error::Model {
                path: path.clone(),
                message: format!("cannot read the file: {e}"),
                fix: "check the --model path (default: models/eph.models of the repository)".into(),
            })?
            .into();
        if bytes.is_empty() {
            return Err(model_error(&path, "the file is empty, not an ONNX model"));
        }
        let session = build_session(&path, &bytes)?;
        let hidden = check_contract(&path, &session)?;
        Ok(OnnxModel {
            path,
            bytes,
            hidden,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The model file's bytes.
    pub fn bytes(&self) -> &[u8] {
        &self.bytes
    }

    /// Hidden-state width of the network.
    pub fn hidden_size(&self) -> usize {
        self.hidden
    }

    /// A new ONNX Runtime session of this model.
    pub fn session(&self) -> Result<OnnxSession> {
        Ok(OnnxSession {
            session: build_session(&self.path, &self.bytes)?,
            hidden: self.hidden,
            path: self.path.clone(),
        })
    }
}

fn model_error(path: &Path, message: impl Into<String>) -> Error {
    Error::Model {
        path: path.to_path_buf(),
        message: message.into(),
        fix: "export the checkpoint with `python3 models/export.py --checkpoint CKPT.pth --out MODEL.onnx` (contract: models/README.md)".into(),
    }
}

fn build_session(path: &Path, bytes: &[u8]) -> Result<Session> {
    let (_, env) = super::runtime::environment()?;
    let err = |e: String| model_error(path, format!("ONNX Runtime cannot load it: {e}"));
    let builder = Session::builder(env)
        .map_err(|e| err(e.to_string()))?
        .with_intra_threads(1)
        .map_err(|e| err(e.to_string()))?
        .with_inter_threads(1)
        .map_err(|e| err(e.to_string()))?
        .with_optimization_level(GraphOptimizationLevel::Level3)
        .map_err(|e| err(e.to_string()))?;
    let mut builder = builder;
    builder
        .commit_from_memory(bytes)
        .map_err(|e| err(e.to_string()))
}

/// Checks names, element types and ranks; returns the hidden size.
fn check_contract(path: &Path, session: &Session) -> Result<usize> {
    let mut problems = Vec::new();
    let mut check = |kind: &str,
                     outlets: &[ort::value::Outlet],
                     spec: &[(&str, TensorElementType, &[i64])]| {
        for (name, ty, dims) in spec {
            match outlets.iter().find(|o| o.name() == *name) {
                None => problems.push(format!("missing {kind} `{name}`")),
                Some(o) => match o.dtype() {
                    ValueType::Tensor { ty: t, shape, .. } => {
                        if t != ty {
                            problems.push(format!(
                                "{kind} `{name}` has element type {t}, expected {ty}"
                            ));
                        }
                        if shape.len() != dims.len() {
                            problems.push(format!(
                                "{kind} `{name}` has rank {}, expected {}",
                                shape.len(),
                                dims.len()
                            ));
                        } else {
                            for (k, (&got, &want)) in shape.iter().zip(dims.iter()).enumerate() {
                                if want >= 0 && got != want {
                                    problems.push(format!(
                                        "{kind} `{name}` dimension {k} is {got}, expected {want}"
                                    ));
                                }
                            }
                        }
                    }
                    other => {
                        problems.push(format!("{kind} `{name}` is {other}, expected a tensor"))
                    }
                },
            }
        }
        for o in outlets {
            if !spec.iter().any(|(n, _, _)| *n == o.name()) {
                problems.push(format!("unexpected {kind} `{}`", o.name()));
            }
        }
    };
    check("input", session.inputs(), &INPUTS);
    check("output", session.outputs(), &OUTPUTS);
    if !problems.is_empty() {
        return Err(model_error(
            path,
            format!(
                "does not follow the eph ONNX contract: {}",
                problems.join("; ")
            ),
        ));
    }
    let hidden_dim = |outlets: &[ort::value::Outlet], name: &str| {
        outlets
            .iter()
            .find(|o| o.name() == name)
            .and_then(|o| match o.dtype() {
                ValueType::Tensor { shape, .. } => shape.get(1).copied(),
                _ => None,
            })
    };
    let from_meta = session
        .metadata()
        .ok()
        .and_then(|m| m.custom("eph.hidden_size"))
        .and_then(|s| s.parse::<i64>().ok());
    match hidden_dim(session.inputs(), "hidden").filter(|&d| d > 0).or(from_meta) {
        Some(h) if h > 0 => Ok(h as usize),
        _ => Err(model_error(
            path,
            "the hidden size is unknown: give input `hidden` a fixed second dimension or set metadata `eph.hidden_size`",
        )),
    }
}

/// One ONNX Runtime session; not shared between threads.
pub struct OnnxSession {
    session: Session,
    hidden: usize,
    path: PathBuf,
}

impl std::fmt::Debug for OnnxSession {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OnnxSession")
            .field("path", &self.path)
            .finish()
    }
}

impl OnnxSession {
    /// A policy for one episode that runs on this session.
    pub fn policy(&mut self) -> OnnxPolicy<'_> {
        OnnxPolicy {
            hidden: Vec::new(),
            width: self.hidden,
            session: self,
            passes: Passes::default(),
            last_act: Vec::new(),
        }
    }
}

/// The per-episode state around a session: hidden state and reusable input buffers.
pub struct OnnxPolicy<'s> {
    session: &'s mut OnnxSession,
    hidden: Vec<f32>,
    width: usize,
    passes: Passes,
    last_act: Vec<f32>,
}

impl OnnxPolicy<'_> {
    /// The hidden state the next step starts from (`N × H`).
    pub fn hidden(&self) -> &[f32] {
        &self.hidden
    }
}

impl Policy for OnnxPolicy<'_> {
    fn reset(&mut self, num_agents: usize) {
        self.hidden.clear();
        self.hidden.resize(num_agents * self.width, 0.0);
    }

    fn step(&mut self, input: &StepInput<'_>, out: &mut NetOutput) -> Result<()> {
        let n = input.pos.len();
        debug_assert_eq!(input.obs.len(), n * OBS_LEN);
        if self.hidden.len() != n * self.width {
            self.reset(n);
        }
        self.passes.build(input.grid, input.pos, input.occupancy);
        self.last_act.clear();
        self.last_act.resize(n * 5, 0.0);
        for (i, a) in input.last_act.iter().enumerate() {
            if let Some(a) = a {
                self.last_act[i * 5 + a.index()] = 1.0;
            }
        }
        let path = self.session.path.clone();
        let run_err = |e: ort::Error| model_error(&path, format!("inference failed: {e}"));
        let k = self.passes.len();
        let p = &self.passes;
        let inputs = ort::inputs![
            "obs" => TensorRef::from_array_view(([n, 6, 9, 9], input.obs)).map_err(run_err)?,
            "last_act" => TensorRef::from_array_view(([n, 5], &self.last_act[..])).map_err(run_err)?,
            "hidden" => TensorRef::from_array_view(([n, self.width], &self.hidden[..])).map_err(run_err)?,
            "pass_agent" => TensorRef::from_array_view(([k], &p.agent[..])).map_err(run_err)?,
            "pass_other" => TensorRef::from_array_view(([k], &p.other[..])).map_err(run_err)?,
            "pass_cell" => TensorRef::from_array_view(([k], &p.cell[..])).map_err(run_err)?,
            "self_pass" => TensorRef::from_array_view(([n], &p.self_pass[..])).map_err(run_err)?,
        ];
        let outputs = self.session.session.run(inputs).map_err(run_err)?;
        let (_, q) = outputs["q"].try_extract_tensor::<f32>().map_err(run_err)?;
        let (_, h) = outputs["hidden_out"]
            .try_extract_tensor::<f32>()
            .map_err(run_err)?;
        let (_, comm) = outputs["comm"]
            .try_extract_tensor::<bool>()
            .map_err(run_err)?;
        if q.len() != n * 5 || h.len() != n * self.width || comm.len() != k {
            return Err(model_error(
                &path,
                format!(
                    "output sizes q={}, hidden_out={}, comm={} do not match N={n}, K={k}",
                    q.len(),
                    h.len(),
                    comm.len()
                ),
            ));
        }
        self.hidden.copy_from_slice(h);
        out.q.clear();
        out.q.extend(q.chunks_exact(5).map(|c| {
            let mut row: QValues = [0.0; 5];
            row.copy_from_slice(c);
            row
        }));
        out.greedy.clear();
        out.greedy
            .extend(out.q.iter().map(|row| Action::from_index(argmax(row))));
        out.comm_pairs.clear();
        for (kk, &c) in comm.iter().enumerate() {
            if c {
                out.comm_pairs
                    .push((p.agent[kk] as u32, p.other[kk] as u32));
            }
        }
        Ok(())
    }
}

/// Sessions kept for reuse: a solve borrows one per worker and returns it, so a long-lived
/// planner pays for session creation once per thread, not once per solve.
#[derive(Debug)]
pub struct SessionPool {
    model: OnnxModel,
    free: std::sync::Mutex<Vec<OnnxSession>>,
    native: std::sync::OnceLock<std::result::Result<Arc<super::native::NativeNet>, String>>,
}

/// A session borrowed from a [`SessionPool`]; goes back when dropped.
pub struct PooledSession<'p> {
    pool: &'p SessionPool,
    session: Option<OnnxSession>,
}

impl SessionPool {
    pub fn new(model: OnnxModel) -> SessionPool {
        SessionPool {
            model,
            free: std::sync::Mutex::new(Vec::new()),
            native: std::sync::OnceLock::new(),
        }
    }

    pub fn model(&self) -> &OnnxModel {
        &self.model
    }

    /// The native engine of this model (weights repacked once, on first use).
    pub fn native(&self) -> Result<Arc<super::native::NativeNet>> {
        let r = self
            .native
            .get_or_init(|| super::native::NativeNet::from_onnx(self.model.bytes()).map(Arc::new));
        r.clone().map_err(|e| {
            model_error(
                self.model.path(),
                format!("the native engine cannot use it: {e} (use the ort backend)"),
            )
        })
    }

    /// A free session, or a new one.
    pub fn get(&self) -> Result<PooledSession<'_>> {
        let reused = self.free.lock().unwrap_or_else(|e| e.into_inner()).pop();
        let session = match reused {
            Some(s) => s,
            None => self.model.session()?,
        };
        Ok(PooledSession {
            pool: self,
            session: Some(session),
        })
    }
}

impl std::ops::Deref for PooledSession<'_> {
    type Target = OnnxSession;
    fn deref(&self) -> &OnnxSession {
        self.session.as_ref().expect("present until drop")
    }
}

impl std::ops::DerefMut for PooledSession<'_> {
    fn deref_mut(&mut self) -> &mut OnnxSession {
        self.session.as_mut().expect("present until drop")
    }
}

impl Drop for PooledSession<'_> {
    fn drop(&mut self) {
        if let Some(s) = self.session.take() {
            self.pool
                .free
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .push(s);
        }
    }
}
