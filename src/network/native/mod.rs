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
//! with the same (position, view, last action, hidden state) get one GRU/head evaluation. Models
//! that differ only in the state-value head (the shipped list) run as one network with a state
//! column per model ([`NativeNet::share_trunk`]), so all of that is shared between them as well.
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

pub use eval::{Evaluator, NativePolicy, NetStats, Slot, CACHE_BYTES, LIST_CACHE_BYTES};

use gemm::{same_bits, Packed};

use crate::error::{Error, Result};

/// One communication layer's weights.
#[derive(Clone, Debug)]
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

impl CommLayer {
    fn same_bits(&self, o: &CommLayer) -> bool {
        let CommLayer {
            norm1,
            query,
            kv,
            table,
            head_agg,
            gru1,
            norm2,
            ff0,
            ff2,
            gru2,
            sqrt_dh,
        } = self;
        same_bits(&norm1.0, &o.norm1.0)
            && same_bits(&norm1.1, &o.norm1.1)
            && query.same_bits(&o.query)
            && kv.same_bits(&o.kv)
            && same_bits(table, &o.table)
            && head_agg.same_bits(&o.head_agg)
            && gru1.0.same_bits(&o.gru1.0)
            && gru1.1.same_bits(&o.gru1.1)
            && same_bits(&norm2.0, &o.norm2.0)
            && same_bits(&norm2.1, &o.norm2.1)
            && ff0.same_bits(&o.ff0)
            && ff2.same_bits(&o.ff2)
            && gru2.0.same_bits(&o.gru2.0)
            && gru2.1.same_bits(&o.gru2.1)
            && sqrt_dh.to_bits() == o.sqrt_dh.to_bits()
    }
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
    /// `[adv (A) | state_0 | … | state_{S−1}]` on the hidden state: one state-value column per
    /// model of a shared trunk ([`NativeNet::share_trunk`]), one for a model read from ONNX.
    head: Packed,
    states: usize,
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

    /// State-value heads: the models this network evaluates at once (`Slot::head` below it).
    pub fn state_heads(&self) -> usize {
        self.states
    }

    /// One network for models that differ only in the state-value head (the shipped list: one
    /// trained network exported with several conflict priorities), or None if any other weight
    /// differs in any bit. Head `m` of the result computes exactly what `nets[m]` computes: every
    /// other weight is the same, and each output column of the matrix product is its bias plus
    /// products in a fixed order whatever the other columns are ([`gemm`]), so the extra state
    /// columns leave the advantage and each other's bits alone. What the models share (encoder,
    /// GRU, communication, advantage) is then computed and cached once for all of them.
    pub fn share_trunk(nets: &[&NativeNet]) -> Option<NativeNet> {
        let (first, rest) = nets.split_first()?;
        rest.iter()
            .all(|n| first.same_trunk(n))
            .then(|| NativeNet::merge_heads(nets))
    }

    /// [`NativeNet::share_trunk`] for nets already known to share a trunk (not checked again).
    pub(crate) fn merge_heads(nets: &[&NativeNet]) -> NativeNet {
        let first = nets[0];
        let hd = first.hidden;
        let cols: Vec<(&NativeNet, usize)> = nets
            .iter()
            .flat_map(|n| (0..n.states).map(move |s| (*n, ACTIONS + s)))
            .collect();
        let mut bias: Vec<f32> = (0..ACTIONS).map(|j| first.head.bias_of(j)).collect();
        bias.extend(cols.iter().map(|&(n, j)| n.head.bias_of(j)));
        let head = Packed::from_fn(
            hd,
            ACTIONS + cols.len(),
            |kk, j| {
                if j < ACTIONS {
                    first.head.get(kk, j)
                } else {
                    let (n, c) = cols[j - ACTIONS];
                    n.head.get(kk, c)
                }
            },
            Some(&bias),
        );
        NativeNet {
            enc: first.enc.clone(),
            enc_width: first.enc_width.clone(),
            enc0_kn: first.enc0_kn.clone(),
            enc0_bias: first.enc0_bias.clone(),
            rec_ih: first.rec_ih.clone(),
            rec_act: first.rec_act.clone(),
            rec_hh: first.rec_hh.clone(),
            head,
            states: cols.len(),
            comm: first.comm.clone(),
            hidden: first.hidden,
            msg: first.msg,
            heads: first.heads,
        }
    }

    /// Every weight but the state-value columns equal in every bit. (Destructured, so that a new
    /// field cannot be left out of the comparison.)
    pub fn same_trunk(&self, o: &NativeNet) -> bool {
        let NativeNet {
            hidden,
            msg,
            heads,
            states: _,
            head,
            enc,
            enc_width,
            enc0_kn,
            enc0_bias,
            rec_hh,
            rec_ih,
            rec_act,
            comm,
        } = self;
        let adv_same = (0..ACTIONS).all(|j| {
            head.bias_of(j).to_bits() == o.head.bias_of(j).to_bits()
                && (0..head.k).all(|kk| head.get(kk, j).to_bits() == o.head.get(kk, j).to_bits())
        });
        (*hidden, *msg, *heads) == (o.hidden, o.msg, o.heads)
            && head.k == o.head.k
            && adv_same
            && enc.len() == o.enc.len()
            && enc.iter().zip(&o.enc).all(|(a, b)| a.same_bits(b))
            && *enc_width == o.enc_width
            && same_bits(enc0_kn, &o.enc0_kn)
            && same_bits(enc0_bias, &o.enc0_bias)
            && rec_ih.same_bits(&o.rec_ih)
            && same_bits(rec_act, &o.rec_act)
            && rec_hh.same_bits(&o.rec_hh)
            && comm.iter().zip(&o.comm).all(|(a, b)| a.same_bits(b))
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
            states: 1,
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
