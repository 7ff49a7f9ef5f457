//! The native network: the same function as the ONNX graph (models/README.md), computed in Rust
//! from the graph's own initializers, organised so that work is never done twice.
//!
//! The encoder is four unpadded 3×3 convolutions (9×9 → 7×7 → 5×5 → 3×3 → 1×1), so each layer's
//! output at one position depends only on a (2l+1)² patch of the observation: the static map
//! (same for every agent), the agent's own heuristic bits (same for every member and step) and
//! the agents channel. [`Evaluator`] keys every activation by (agent, absolute patch position,
//! agents bits in the patch) and computes only keys it has not seen, batched into one matrix
//! product per layer. A leave-one-out pass therefore recomputes only the patches containing the
//! erased agent, an agent that stands still reuses its last step's encoder, and members whose
//! agents see the same thing share the work. Whole agents are shared too: two members' agents
//! with the same (position, view, last action, hidden state) get one GRU/head evaluation.
//!
//! Exactness: every number is a pure function of its key. The matrix product accumulates each
//! element in a fixed order (see [`gemm`]), element-wise functions use plain IEEE operations
//! ([`math`]), so results do not depend on batching, caching, threads or the CPU path. They differ
//! from ONNX Runtime's (and PyTorch's) by float rounding only, like those two differ from each
//! other; golden parity is the check.

pub mod gemm;
pub mod math;
pub mod proto;

mod eval;

pub use eval::{Evaluator, NativePolicy, NetStats, Slot, CACHE_BYTES};

use gemm::Packed;

use crate::error::{Error, Result};

/// One communication layer's weights.
#[derive(Debug)]
pub(crate) struct CommLayer {
    norm1: (Vec<f32>, Vec<f32>),
    query: Packed,
    kv: Packed,
    /// `cells × 2M`, indexed by the pass cell.
    table: Vec<f32>,
    head_agg: Packed,
    gru1: (Packed, Packed),
    norm2: (Vec<f32>, Vec<f32>),
    ff0: Packed,
    ff2: Packed,
    gru2: (Packed, Packed),
    sqrt_dh: f32,
}

/// The weights, repacked for the native engine. Cheap to share (`Arc`).
#[derive(Debug)]
pub struct NativeNet {
    /// Encoder layer `l`: `K = 9·C_in` (patch order (kh, kw, c_in)), `N = C_out`.
    enc: Vec<Packed>,
    enc_width: Vec<usize>,
    /// Layer 1 as `[(kh, kw, c_in)][c_out]` and its bias, for the on-the-fly path.
    enc0_kn: Vec<f32>,
    enc0_bias: Vec<f32>,
    /// `W_ih` restricted to the encoder features, with `b_ih`.
    rec_ih: Packed,
    /// `W_ih`'s last-action columns: `[action][3H]`.
    rec_act: Vec<f32>,
    rec_hh: Packed,
    /// `[adv (A) | state]` on the hidden state.
    head: Packed,
    comm: [CommLayer; 2],
    hidden: usize,
    msg: usize,
    heads: usize,
}

const ACTIONS: usize = 5;

impl NativeNet {
    pub fn hidden_size(&self) -> usize {
        self.hidden
    }

    /// Reads the weights from an ONNX model of the eph contract (its initializers, by the names
    /// `models/onnx_graph.py` gives them). Fails for a network of another structure.
    pub fn from_onnx(bytes: &[u8]) -> std::result::Result<NativeNet, String> {
        let md = proto::parse_model(bytes)?;
        let t = |name: &str, dims: &[usize]| -> std::result::Result<&[f32], String> {
            let x = md
                .tensors
                .get(name)
                .ok_or_else(|| format!("initializer `{name}` is missing"))?;
            if x.dims != dims {
                return Err(format!(
                    "initializer `{name}` has shape {:?}, expected {dims:?}",
                    x.dims
                ));
            }
            Ok(&x.data)
        };
        let dims_of = |name: &str| md.tensors.get(name).map(|x| x.dims.clone());
        // Encoder: 4 layers of 3x3 convolutions on 6 x 9 x 9.
        let mut enc = Vec::new();
        let mut enc_width = Vec::new();
        let mut cin = 6;
        let (mut enc0_kn, mut enc0_bias) = (Vec::new(), Vec::new());
        for l in 0..4 {
            let d = dims_of(&format!("enc{l}.w"))
                .ok_or(format!("initializer `enc{l}.w` is missing"))?;
            if d.len() != 4 || d[1] != cin || d[2] != 3 || d[3] != 3 {
                return Err(format!(
                    "`enc{l}.w` has shape {d:?}: not a 3x3 convolution on {cin} channels"
                ));
            }
            let cout = d[0];
            let w = t(&format!("enc{l}.w"), &[cout, cin, 3, 3])?;
            let b = t(&format!("enc{l}.b"), &[cout])?;
            let c = cin;
            enc.push(Packed::from_fn(
                9 * c,
                cout,
                |kk, co| {
                    let (o, ci) = (kk / c, kk % c);
                    w[((co * c + ci) * 3 + o / 3) * 3 + o % 3]
                },
                Some(b),
            ));
            if l == 0 {
                enc0_kn = (0..9 * c)
                    .flat_map(|kk| {
                        let (o, ci) = (kk / c, kk % c);
                        (0..cout).map(move |co| w[((co * c + ci) * 3 + o / 3) * 3 + o % 3])
                    })
                    .collect();
                enc0_bias = b.to_vec();
            }
            enc_width.push(cout);
            cin = cout;
        }
        let feat = cin;
        let hd = dims_of("rec.w_hh").ok_or("initializer `rec.w_hh` is missing")?[1];
        let g3 = 3 * hd;
        let w_ih = t("rec.w_ih", &[g3, feat + ACTIONS])?;
        let rec_ih = Packed::from_fn(
            feat,
            g3,
            |kk, j| w_ih[j * (feat + ACTIONS) + kk],
            Some(t("rec.b_ih", &[g3])?),
        );
        let mut rec_act = vec![0f32; ACTIONS * g3];
        for a in 0..ACTIONS {
            for j in 0..g3 {
                rec_act[a * g3 + j] = w_ih[j * (feat + ACTIONS) + feat + a];
            }
        }
        let rec_hh = Packed::from_nk(
            t("rec.w_hh", &[g3, hd])?,
            g3,
            hd,
            Some(t("rec.b_hh", &[g3])?),
        );
        let adv = t("pre_adv.w", &[ACTIONS, hd])?;
        let state = t("pre_state.w", &[1, hd])?;
        let mut hb = t("pre_adv.b", &[ACTIONS])?.to_vec();
        hb.push(t("pre_state.b", &[1])?[0]);
        let head = Packed::from_fn(
            hd,
            ACTIONS + 1,
            |kk, j| {
                if j < ACTIONS {
                    adv[j * hd + kk]
                } else {
                    state[kk]
                }
            },
            Some(&hb),
        );
        let heads: usize = md
            .metadata
            .get("eph.comm_heads")
            .and_then(|s| s.parse().ok())
            .unwrap_or(4);
        let msg = dims_of("req_query.w").ok_or("initializer `req_query.w` is missing")?[0];
        if heads == 0 || msg % heads != 0 {
            return Err(format!(
                "{heads} heads do not divide the message size {msg}"
            ));
        }
        let ff = dims_of("req_ff0.w").ok_or("initializer `req_ff0.w` is missing")?[0];
        let cells = 81;
        let layer = |tag: &str| -> std::result::Result<CommLayer, String> {
            let lin = |name: &str, n: usize, k: usize| -> std::result::Result<Packed, String> {
                Ok(Packed::from_nk(
                    t(&format!("{tag}_{name}.w"), &[n, k])?,
                    n,
                    k,
                    Some(t(&format!("{tag}_{name}.b"), &[n])?),
                ))
            };
            let gru = |name: &str, nin: usize| -> std::result::Result<(Packed, Packed), String> {
                Ok((
                    Packed::from_nk(
                        t(&format!("{tag}_{name}.w_ih"), &[g3, nin])?,
                        g3,
                        nin,
                        Some(t(&format!("{tag}_{name}.b_ih"), &[g3])?),
                    ),
                    Packed::from_nk(
                        t(&format!("{tag}_{name}.w_hh"), &[g3, hd])?,
                        g3,
                        hd,
                        Some(t(&format!("{tag}_{name}.b_hh"), &[g3])?),
                    ),
                ))
            };
            let kvw = t(&format!("{tag}.kv_hidden.w"), &[hd, 2 * msg])?;
            Ok(CommLayer {
                norm1: (
                    t(&format!("{tag}.norm1.w"), &[hd])?.to_vec(),
                    t(&format!("{tag}.norm1.b"), &[hd])?.to_vec(),
                ),
                query: lin("query", msg, hd)?,
                kv: Packed::from_fn(hd, 2 * msg, |kk, j| kvw[kk * 2 * msg + j], None),
                table: t(&format!("{tag}.kv_table"), &[cells, 2 * msg])?.to_vec(),
                head_agg: lin("head_agg", msg, msg)?,
                gru1: gru("gru1", msg)?,
                norm2: (
                    t(&format!("{tag}.norm2.w"), &[hd])?.to_vec(),
                    t(&format!("{tag}.norm2.b"), &[hd])?.to_vec(),
                ),
                ff0: lin("ff0", ff, hd)?,
                ff2: lin("ff2", hd, ff)?,
                gru2: gru("gru2", hd)?,
                sqrt_dh: t(&format!("{tag}.sqrt_dh"), &[])
                    .or_else(|_| t(&format!("{tag}.sqrt_dh"), &[1]))?[0],
            })
        };
        Ok(NativeNet {
            enc,
            enc_width,
            enc0_kn,
            enc0_bias,
            rec_ih,
            rec_act,
            rec_hh,
            head,
            comm: [layer("req")?, layer("rep")?],
            hidden: hd,
            msg,
            heads,
        })
    }
}

/// Loads the native engine for an ONNX model, with the model's path in the error.
pub fn load(path: &std::path::Path, bytes: &[u8]) -> Result<NativeNet> {
    NativeNet::from_onnx(bytes).map_err(|e| Error::Model {
        path: path.to_path_buf(),
        message: format!("the native engine cannot use it: {e}"),
        fix: "use --backend ort for networks of another structure".into(),
    })
}
