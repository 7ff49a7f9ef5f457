"""Builds the one-graph-per-step ONNX model of the EPH contract (see README.md) with onnx.helper.

Everything here is numpy + onnx; no torch. Weights come in as a dict name -> float32 numpy array
(the checkpoint's state_dict). The only precomputation is the exact rewrite of the position part of
message_key / message_value into per-window-cell tables (`position_tables`).
"""

from __future__ import annotations

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

CONTRACT_VERSION = 1
OPSET = 18
IR_VERSION = 8  # the IR version that introduced opset 18; newest runtimes still load it
FMIN = float(np.finfo(np.float32).min)
TINY = float(np.finfo(np.float32).tiny)


def position_tables(sd: dict, layer: str, fov: int, hidden: int):
    """Exact rewrite of the position part of message_key / message_value.

    message_key(concat(Hn[s], position_embeddings(onehot(idx))))
        = Wk[:, :H] @ Hn[s]  +  (Wk[:, H:] @ (P_w[:, idx] + P_b) + b_k)
    The second term only depends on idx, so it becomes a table row. Returns the [cells, 2M] table
    (key columns then value columns) indexed by the one-hot index idx = (d.row+R) + fov*(d.col+R),
    and the [H, 2M] matrix of the hidden part (transposed for MatMul).
    Computed in float64 with a fixed summation order (bit-reproducible), then rounded to float32.
    """
    p = f"comm.{layer}"
    pw = sd[f"{p}.position_embeddings.weight"].astype(np.float64)  # [P, cells]
    pb = sd[f"{p}.position_embeddings.bias"].astype(np.float64)  # [P]
    pe = pw.T + pb[None, :]  # [cells, P]: position_embeddings(onehot(idx)) for every idx
    cols_h, tabs = [], []
    for nm in ("message_key", "message_value"):
        w = sd[f"{p}.{nm}.weight"]  # [M, H+P]
        b = sd[f"{p}.{nm}.bias"].astype(np.float64)
        wp = w[:, hidden:].astype(np.float64)  # [M, P]
        tab = np.broadcast_to(b[None, :], (pe.shape[0], b.shape[0])).copy()
        for c in range(wp.shape[1]):  # fixed order, elementwise float64 ops: reproducible
            tab += pe[:, c : c + 1] * wp[None, :, c]
        tabs.append(tab)
        cols_h.append(w[:, :hidden])
    table = np.concatenate(tabs, axis=1).astype(np.float32)  # [cells, 2M]
    w_h = np.ascontiguousarray(np.concatenate(cols_h, axis=0).T.astype(np.float32))  # [H, 2M]
    return table, w_h


def cell_to_idx(fov: int):
    """For each flat window cell c = fov*(drow+R) + (dcol+R): the request-layer one-hot index
    (drow+R) + fov*(dcol+R) and the reply-layer one (the negated offset)."""
    cells = np.arange(fov * fov)
    r, c = cells // fov, cells % fov
    req = r + fov * c
    rep = (fov * fov - 1) - req
    return req, rep


class _Builder:
    def __init__(self):
        self.nodes = []
        self.inits = []
        self._names = set()
        self._count = 0

    def const(self, name, arr):
        assert name not in self._names, name
        self._names.add(name)
        self.inits.append(numpy_helper.from_array(np.ascontiguousarray(arr), name))
        return name

    def i64(self, name, values):
        return self.const(name, np.asarray(values, dtype=np.int64))

    def f32(self, name, values):
        return self.const(name, np.asarray(values, dtype=np.float32))

    def op(self, op_type, inputs, name=None, n_out=1, **attrs):
        self._count += 1
        base = name or f"{op_type.lower()}_{self._count}"
        assert base not in self._names, base
        self._names.add(base)
        outs = [base] if n_out == 1 else [f"{base}_{i}" for i in range(n_out)]
        self.nodes.append(helper.make_node(op_type, inputs, outs, name=f"n_{base}", **attrs))
        return outs[0] if n_out == 1 else outs


def _gru(b: _Builder, x, h, sd, prefix, H, tag):
    """PyTorch GRUCell, gate rows [r | z | n]: h' = n + z * (h - n)."""
    w_ih = b.const(f"{tag}.w_ih", sd[f"{prefix}.weight_ih"])
    w_hh = b.const(f"{tag}.w_hh", sd[f"{prefix}.weight_hh"])
    b_ih = b.const(f"{tag}.b_ih", sd[f"{prefix}.bias_ih"])
    b_hh = b.const(f"{tag}.b_hh", sd[f"{prefix}.bias_hh"])
    split = b.i64(f"{tag}.split", [H, H, H])
    gi = b.op("Gemm", [x, w_ih, b_ih], name=f"{tag}_gi", transB=1)
    gh = b.op("Gemm", [h, w_hh, b_hh], name=f"{tag}_gh", transB=1)
    i_r, i_z, i_n = b.op("Split", [gi, split], name=f"{tag}_gi_split", n_out=3, axis=1)
    h_r, h_z, h_n = b.op("Split", [gh, split], name=f"{tag}_gh_split", n_out=3, axis=1)
    r = b.op("Sigmoid", [b.op("Add", [i_r, h_r], name=f"{tag}_r_pre")], name=f"{tag}_r")
    z = b.op("Sigmoid", [b.op("Add", [i_z, h_z], name=f"{tag}_z_pre")], name=f"{tag}_z")
    n = b.op("Tanh", [b.op("Add", [i_n, b.op("Mul", [r, h_n], name=f"{tag}_rh")], name=f"{tag}_n_pre")],
             name=f"{tag}_n")
    diff = b.op("Sub", [h, n], name=f"{tag}_hmn")
    return b.op("Add", [n, b.op("Mul", [z, diff], name=f"{tag}_zd")], name=f"{tag}_out")


def _linear(b, x, sd, prefix, tag):
    w = b.const(f"{tag}.w", sd[f"{prefix}.weight"])
    bias = b.const(f"{tag}.b", sd[f"{prefix}.bias"])
    return b.op("Gemm", [x, w, bias], name=tag, transB=1)


def _dueling(b, h, sd, tag):
    adv = _linear(b, h, sd, "adv", f"{tag}_adv")
    state = _linear(b, h, sd, "state", f"{tag}_state")
    mean = b.op("ReduceMean", [adv, "axes1"], name=f"{tag}_advmean", keepdims=1)
    return b.op("Sub", [b.op("Add", [state, adv], name=f"{tag}_sa"), mean], name=f"{tag}_q")


def _comm_layer(b, H, sd, dims, layer, tag, snd, rcv, cell, act_b, act_f, t_h, t_m, zeros_nh4,
                fmin_nh4, zeros_nm, zeros_n1, table):
    """One CommLayer over the edge list (edge k: sender snd[k] -> receiver rcv[k])."""
    p = f"comm.{layer}"
    Hd, M, nh, dh = dims.hidden, dims.msg, dims.heads, dims.head_dim
    ln1 = b.op("LayerNormalization", [H, b.const(f"{tag}.norm1.w", sd[f"{p}.norm1.weight"]),
                                      b.const(f"{tag}.norm1.b", sd[f"{p}.norm1.bias"])],
               name=f"{tag}_norm1", axis=-1, epsilon=1e-5)
    q = _linear(b, ln1, sd, f"{p}.hidden_query", f"{tag}_query")  # [N, M]
    tab, w_h = table
    kv_h = b.op("MatMul", [ln1, b.const(f"{tag}.kv_hidden.w", w_h)], name=f"{tag}_kv_hidden")  # [N,2M]
    kv_e = b.op("Add", [b.op("Gather", [kv_h, snd], name=f"{tag}_kv_snd", axis=0),
                        b.op("Gather", [b.const(f"{tag}.kv_table", tab), cell], name=f"{tag}_kv_pos",
                             axis=0)], name=f"{tag}_kv_edge")  # [K, 2M]
    k_e, v_e = b.op("Split", [kv_e, b.i64(f"{tag}.kv_split", [M, M])], name=f"{tag}_kv_split", n_out=2,
                    axis=1)
    q_e = b.op("Gather", [q, rcv], name=f"{tag}_q_edge", axis=0)  # [K, M]
    shp3 = b.i64(f"{tag}.shape_kh", [-1, nh, dh])
    prod = b.op("Reshape", [b.op("Mul", [q_e, k_e], name=f"{tag}_qk"), shp3], name=f"{tag}_qk3")
    dot = b.op("ReduceSum", [prod, "axes2"], name=f"{tag}_dot", keepdims=0)  # [K, nh]
    score = b.op("Div", [dot, b.f32(f"{tag}.sqrt_dh", np.sqrt(np.float32(dh)))], name=f"{tag}_score")
    score = b.op("Where", [act_b, score, "fmin"], name=f"{tag}_score_masked")
    mx = b.op("ScatterElements", [fmin_nh4, t_h, score], name=f"{tag}_max", axis=0, reduction="max")
    sh = b.op("Sub", [score, b.op("Gather", [mx, rcv], name=f"{tag}_max_edge", axis=0)],
              name=f"{tag}_shift")
    ex = b.op("Mul", [b.op("Exp", [sh], name=f"{tag}_exp"), act_f], name=f"{tag}_ex")
    den = b.op("ScatterElements", [zeros_nh4, t_h, ex], name=f"{tag}_den", axis=0, reduction="add")
    den_e = b.op("Max", [b.op("Gather", [den, rcv], name=f"{tag}_den_edge", axis=0), "tiny"],
                 name=f"{tag}_den_safe")
    w = b.op("Div", [ex, den_e], name=f"{tag}_w")  # [K, nh]
    wv = b.op("Mul", [b.op("Reshape", [v_e, shp3], name=f"{tag}_v3"),
                      b.op("Unsqueeze", [w, "axes2"], name=f"{tag}_w3")], name=f"{tag}_wv3")
    wv = b.op("Reshape", [wv, b.i64(f"{tag}.shape_km", [-1, M])], name=f"{tag}_wv")
    agg = b.op("ScatterElements", [zeros_nm, t_m, wv], name=f"{tag}_agg", axis=0, reduction="add")
    agg = _linear(b, agg, sd, f"{p}.head_agg", f"{tag}_head_agg")
    o1 = _gru(b, agg, H, sd, f"{p}.gru1", Hd, f"{tag}_gru1")
    ln2 = b.op("LayerNormalization", [o1, b.const(f"{tag}.norm2.w", sd[f"{p}.norm2.weight"]),
                                       b.const(f"{tag}.norm2.b", sd[f"{p}.norm2.bias"])],
               name=f"{tag}_norm2", axis=-1, epsilon=1e-5)
    ff = _linear(b, ln2, sd, f"{p}.feed_forward.0", f"{tag}_ff0")
    ff = b.op("Relu", [ff], name=f"{tag}_ff_relu")
    ff = _linear(b, ff, sd, f"{p}.feed_forward.2", f"{tag}_ff2")
    o = _gru(b, ff, o1, sd, f"{p}.gru2", Hd, f"{tag}_gru2")
    t_1 = b.op("Unsqueeze", [rcv, "axes1"], name=f"{tag}_rcv_col")
    cnt = b.op("ScatterElements", [zeros_n1, t_1, act_f], name=f"{tag}_senders", axis=0, reduction="add")
    has = b.op("Greater", [cnt, "half"], name=f"{tag}_has_sender")  # [N, 1]
    return b.op("Where", [has, o, H], name=f"{tag}_out")


def build_model(sd: dict, dims, metadata: dict | None = None, comm_from_input: bool = False,
                skip_if: bool = True) -> onnx.ModelProto:
    """sd: name -> float32 numpy array (already checked). dims: eph_arch.Dims.
    comm_from_input (verification only, never shipped): the comm flags come from an extra bool
    input `comm_in` [K] instead of the greedy-action test, so that the communication maths can be
    checked against the oracle with arbitrary masks.
    skip_if=False (verification only): no If around the communication block."""
    b = _Builder()
    C, S, Hd, A, M, nh = dims.obs_channels, dims.fov, dims.hidden, dims.actions, dims.msg, dims.heads
    cells = S * S

    # shared constants
    b.i64("axes1", [1])
    b.i64("axes2", [2])
    b.f32("fmin", FMIN)
    b.f32("tiny", TINY)
    b.f32("half", 0.5)
    b.f32("one", 1.0)

    # ---- leave-one-out passes ----
    obs_k = b.op("Gather", ["obs", "pass_agent"], name="pass_obs", axis=0)  # [K,C,S,S]
    cell_col = b.op("Unsqueeze", ["pass_cell", "axes1"], name="pass_cell_col")  # [K,1]
    hot = b.op("Cast", [b.op("Equal", [cell_col, b.i64("cell_range", np.arange(cells)[None, :])],
                             name="pass_cell_eq")], name="pass_cell_hot", to=TensorProto.FLOAT)
    hot = b.op("Reshape", [hot, b.i64("shape_hot", [-1, 1, S, S])], name="pass_cell_hot4")
    ch0 = np.zeros((1, C, 1, 1), np.float32)
    ch0[0, 0] = 1.0
    erase = b.op("Mul", [hot, b.const("channel0", ch0)], name="pass_erase")  # [K,C,S,S]
    keep = b.op("Sub", ["one", erase], name="pass_keep")
    x = b.op("Mul", [obs_k, keep], name="pass_obs_erased")
    for n_layer, li in enumerate((0, 2, 4, 6)):
        w = b.const(f"enc{n_layer}.w", sd[f"obs_encoder.{li}.weight"])
        bias = b.const(f"enc{n_layer}.b", sd[f"obs_encoder.{li}.bias"])
        x = b.op("Conv", [x, w, bias], name=f"enc{n_layer}_conv", kernel_shape=[3, 3], strides=[1, 1],
                 pads=[0, 0, 0, 0], dilations=[1, 1], group=1)
        x = b.op("LeakyRelu", [x], name=f"enc{n_layer}_act", alpha=0.2)
    enc = b.op("Flatten", [x], name="enc_flat", axis=1)  # [K, F]
    la_k = b.op("Gather", ["last_act", "pass_agent"], name="pass_last_act", axis=0)
    lat = b.op("Concat", [enc, la_k], name="pass_latent", axis=1)
    h_prev = b.op("Gather", ["hidden", "pass_agent"], name="pass_hidden", axis=0)
    h_k = _gru(b, lat, h_prev, sd, "recurrent", Hd, "rec")  # [K, H]
    q_k = _dueling(b, h_k, sd, "pre")
    act_k = b.op("ArgMax", [q_k], name="pass_act", axis=1, keepdims=0, select_last_index=0)  # [K]
    self_of_pass = b.op("Gather", ["self_pass", "pass_agent"], name="pass_self_idx", axis=0)
    act_self = b.op("Gather", [act_k, self_of_pass], name="pass_self_act", axis=0)
    if comm_from_input:
        b.nodes.append(helper.make_node("Identity", ["comm_in"], ["comm"], name="n_comm"))
    else:
        b.nodes.append(helper.make_node("Not", [b.op("Equal", [act_self, act_k], name="pass_same_act")],
                                        ["comm"], name="n_comm"))
    h_pre = b.op("Gather", [h_k, "self_pass"], name="h_pre", axis=0)  # [N, H]

    # ---- communication on the edge list ----
    # The whole block sits in the then-branch of an If on "any comm flag true": the reference's skip
    # rule, and a saving on every step without communication. (Without the If the result would be the
    # same: with no active edge every agent keeps h_pre through the Where at the end of each layer.)
    outer_nodes = b.nodes
    if skip_if:
        b.nodes = []
    act_col = b.op("Unsqueeze", ["comm", "axes1"], name="edge_active")  # [K,1] bool
    act_f = b.op("Cast", [act_col], name="edge_active_f", to=TensorProto.FLOAT)
    n_shape = b.op("Shape", ["hidden"], name="n_shape", start=0, end=1)  # [N]

    def filled(tag, width, value):
        shp = b.op("Concat", [n_shape, b.i64(f"{tag}.width", [width])], name=f"{tag}_shape", axis=0)
        return b.op("ConstantOfShape", [shp], name=tag,
                    value=numpy_helper.from_array(np.array([value], np.float32), f"{tag}_value"))

    zeros_nh4 = filled("zeros_n_heads", nh, 0.0)
    fmin_nh4 = filled("fmin_n_heads", nh, FMIN)
    zeros_nm = filled("zeros_n_msg", M, 0.0)
    zeros_n1 = filled("zeros_n_1", 1, 0.0)

    req_idx, rep_idx = cell_to_idx(S)
    h = h_pre
    for layer, tag, snd, rcv, idx in (("request_comm", "req", "pass_agent", "pass_other", req_idx),
                                      ("reply_comm", "rep", "pass_other", "pass_agent", rep_idx)):
        tab, w_h = position_tables(sd, layer, S, Hd)
        tab = np.ascontiguousarray(tab[idx])  # re-indexed by pass_cell directly
        rcv_col = b.op("Unsqueeze", [rcv, "axes1"], name=f"{tag}_rcv")
        t_h = b.op("Expand", [rcv_col, b.i64(f"{tag}.shape_1h", [1, nh])], name=f"{tag}_rcv_heads")
        t_m = b.op("Expand", [rcv_col, b.i64(f"{tag}.shape_1m", [1, M])], name=f"{tag}_rcv_msg")
        h = _comm_layer(b, h, sd, dims, layer, tag, snd, rcv, "pass_cell", act_col, act_f, t_h, t_m,
                        zeros_nh4, fmin_nh4, zeros_nm, zeros_n1, (tab, w_h))

    if skip_if:
        then_g = helper.make_graph(b.nodes, "comm_block", [],
                                   [helper.make_tensor_value_info(h, TensorProto.FLOAT, ["N", Hd])])
        b.nodes = outer_nodes
        skip_out = b.op("Identity", [h_pre], name="h_skip")
        else_g = helper.make_graph([b.nodes.pop()], "no_comm", [],
                                   [helper.make_tensor_value_info(skip_out, TensorProto.FLOAT, ["N", Hd])])
        any_comm = b.op("Greater", [b.op("ReduceMax", [b.op("Cast", ["comm"], name="comm_f", to=TensorProto.FLOAT)],
                                         name="comm_any_f", keepdims=0), "half"], name="comm_any")
        h = b.op("If", [any_comm], name="comm_block", then_branch=then_g, else_branch=else_g)
    q = _dueling(b, h, sd, "final")
    b.nodes.append(helper.make_node("Identity", [q], ["q"], name="n_q"))
    b.nodes.append(helper.make_node("Identity", [h], ["hidden_out"], name="n_hidden_out"))

    inputs = [
        helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["N", C, S, S]),
        helper.make_tensor_value_info("last_act", TensorProto.FLOAT, ["N", A]),
        helper.make_tensor_value_info("hidden", TensorProto.FLOAT, ["N", Hd]),
        helper.make_tensor_value_info("pass_agent", TensorProto.INT64, ["K"]),
        helper.make_tensor_value_info("pass_other", TensorProto.INT64, ["K"]),
        helper.make_tensor_value_info("pass_cell", TensorProto.INT64, ["K"]),
        helper.make_tensor_value_info("self_pass", TensorProto.INT64, ["N"]),
    ]
    if comm_from_input:
        inputs.append(helper.make_tensor_value_info("comm_in", TensorProto.BOOL, ["K"]))
    outputs = [
        helper.make_tensor_value_info("q", TensorProto.FLOAT, ["N", A]),
        helper.make_tensor_value_info("hidden_out", TensorProto.FLOAT, ["N", Hd]),
        helper.make_tensor_value_info("comm", TensorProto.BOOL, ["K"]),
    ]
    graph = helper.make_graph(b.nodes, "eph_step", inputs, outputs, initializer=b.inits,
                              doc_string="One EPH Network.step: leave-one-out passes, comm mask, "
                                         "request/reply communication on the pass edge list, Q head.")
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)],
                              producer_name="eph-models-export", producer_version=str(CONTRACT_VERSION),
                              doc_string="EPH step graph, contract version 1: see models/README.md")
    model.ir_version = IR_VERSION
    md = {"eph.contract_version": str(CONTRACT_VERSION)}
    md.update(metadata or {})
    for k in sorted(md):
        model.metadata_props.append(onnx.StringStringEntryProto(key=k, value=str(md[k])))
    onnx.checker.check_model(model, full_check=True)
    return model
