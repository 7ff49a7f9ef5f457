"""EPH network: sizes, strict checkpoint check, and the PyTorch oracle.

The oracle (`EPHNet.step`) is a plain, dense re-implementation of the reference's `Network.step`
as specified in `reference-semantics.md` section 3: leave-one-out passes over every (i, j) pair in
each other's 9x9 window, greedy pre-communication actions, the comm mask, the skip rule, and the
two CommLayers computed over full N x N tensors. It is the ground truth the ONNX graph is checked
against; it deliberately shares no code with the graph builder (`onnx_graph.py`).
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, asdict

import torch
import torch.nn as nn
import torch.nn.functional as F


class CheckpointError(Exception):
    """The checkpoint cannot be loaded or does not match the architecture."""


# ----------------------------------------------------------------------------------------------
# Sizes
# ----------------------------------------------------------------------------------------------

ENC_LAYERS = (0, 2, 4, 6)  # indices of the Conv2d layers inside obs_encoder (LeakyReLU between)
COMM_LAYERS = ("request_comm", "reply_comm")


@dataclass(frozen=True)
class Dims:
    obs_channels: int = 6
    fov: int = 9  # side of the square observation window (2 * obs_radius + 1)
    enc_channels: tuple = (64, 128, 192, 256)
    hidden: int = 256
    actions: int = 5
    msg: int = 128  # heads * per-head message dim (message_key / message_value / hidden_query out)
    heads: int = 4  # not stored in the checkpoint; the reference uses 4
    pos_embed: int = 16
    ff: int = 128

    @property
    def radius(self) -> int:
        return self.fov // 2

    @property
    def cells(self) -> int:
        return self.fov * self.fov

    @property
    def enc_out(self) -> int:
        side = self.fov - 2 * len(ENC_LAYERS)
        return self.enc_channels[-1] * side * side

    @property
    def head_dim(self) -> int:
        return self.msg // self.heads

    def as_dict(self) -> dict:
        d = asdict(self)
        d["enc_channels"] = list(self.enc_channels)
        return d


def expected_shapes(d: Dims) -> dict:
    """Every state_dict tensor of the architecture, in the reference's order, with its shape."""
    H, A, M, P, FF = d.hidden, d.actions, d.msg, d.pos_embed, d.ff
    out = {}
    cin = d.obs_channels
    for li, cout in zip(ENC_LAYERS, d.enc_channels):
        out[f"obs_encoder.{li}.weight"] = (cout, cin, 3, 3)
        out[f"obs_encoder.{li}.bias"] = (cout,)
        cin = cout

    def gru(prefix, nin):
        out[f"{prefix}.weight_ih"] = (3 * H, nin)
        out[f"{prefix}.weight_hh"] = (3 * H, H)
        out[f"{prefix}.bias_ih"] = (3 * H,)
        out[f"{prefix}.bias_hh"] = (3 * H,)

    gru("recurrent", d.enc_out + A)
    for layer in COMM_LAYERS:
        p = f"comm.{layer}"
        for nm in ("norm1", "norm2"):
            out[f"{p}.{nm}.weight"] = (H,)
            out[f"{p}.{nm}.bias"] = (H,)
        out[f"{p}.feed_forward.0.weight"] = (FF, H)
        out[f"{p}.feed_forward.0.bias"] = (FF,)
        out[f"{p}.feed_forward.2.weight"] = (H, FF)
        out[f"{p}.feed_forward.2.bias"] = (H,)
        out[f"{p}.position_embeddings.weight"] = (P, d.cells)
        out[f"{p}.position_embeddings.bias"] = (P,)
        for nm in ("message_key", "message_value"):
            out[f"{p}.{nm}.weight"] = (M, H + P)
            out[f"{p}.{nm}.bias"] = (M,)
        out[f"{p}.hidden_query.weight"] = (M, H)
        out[f"{p}.hidden_query.bias"] = (M,)
        out[f"{p}.head_agg.weight"] = (M, M)
        out[f"{p}.head_agg.bias"] = (M,)
        gru(f"{p}.gru1", M)
        gru(f"{p}.gru2", H)
    out["adv.weight"] = (A, H)
    out["adv.bias"] = (A,)
    out["state.weight"] = (1, H)
    out["state.bias"] = (1,)
    return out


def _shape(sd, name):
    t = sd.get(name)
    return tuple(t.shape) if isinstance(t, torch.Tensor) else None


def infer_dims(sd: dict, heads: int = 4) -> Dims:
    """Reads the sizes from anchor tensors; falls back to the official size where one is absent
    (the strict check then reports the missing tensor)."""
    base = Dims(heads=heads)
    kw = {}
    s = _shape(sd, "obs_encoder.0.weight")
    if s and len(s) == 4:
        kw["obs_channels"] = s[1]
    chans = []
    for li, dflt in zip(ENC_LAYERS, base.enc_channels):
        s = _shape(sd, f"obs_encoder.{li}.weight")
        chans.append(s[0] if s else dflt)
    kw["enc_channels"] = tuple(chans)
    s = _shape(sd, "recurrent.weight_hh")
    if s and len(s) == 2:
        kw["hidden"] = s[1]
    s = _shape(sd, "adv.weight")
    if s and len(s) == 2:
        kw["actions"] = s[0]
    s = _shape(sd, "comm.request_comm.position_embeddings.weight")
    if s and len(s) == 2:
        side = int(round(math.sqrt(s[1])))
        if side * side == s[1] and side % 2 == 1:
            kw["fov"] = side
        kw["pos_embed"] = s[0]
    s = _shape(sd, "comm.request_comm.message_key.weight")
    if s and len(s) == 2:
        kw["msg"] = s[0]
    s = _shape(sd, "comm.request_comm.feed_forward.0.weight")
    if s and len(s) == 2:
        kw["ff"] = s[0]
    return Dims(**{**asdict(base), **kw})


def load_checkpoint(path: str) -> dict:
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise CheckpointError(f"checkpoint not found: {path}")
    except Exception as e:  # noqa: BLE001 - report any unpickling failure the same way
        raise CheckpointError(f"cannot load {path} with torch.load(weights_only=True): {e}")
    if not isinstance(obj, dict):
        raise CheckpointError(f"{path}: expected a state_dict (a dict of tensors), got {type(obj).__name__}")
    bad = [k for k, v in obj.items() if not isinstance(v, torch.Tensor)]
    if bad:
        hint = ""
        if any(k in obj for k in ("model", "state_dict", "model_state_dict")):
            hint = " (this looks like a training checkpoint; extract its model state_dict first)"
        raise CheckpointError(f"{path}: entries that are not tensors: {bad[:10]}{hint}")
    return obj


def check_state_dict(sd: dict, dims: Dims) -> None:
    """Strict check by name, shape and dtype. Raises CheckpointError listing every problem."""
    exp = expected_shapes(dims)
    problems = []
    missing = [k for k in exp if k not in sd]
    unexpected = [k for k in sd if k not in exp]
    for k in missing:
        problems.append(f"missing:     {k} (expected shape {exp[k]})")
    for k in unexpected:
        problems.append(f"unexpected:  {k} (shape {tuple(sd[k].shape)})")
    for k, shp in exp.items():
        if k in sd:
            t = sd[k]
            if tuple(t.shape) != shp:
                problems.append(f"mis-shaped:  {k}: got {tuple(t.shape)}, expected {shp}")
            if t.dtype != torch.float32:
                problems.append(f"wrong dtype: {k}: got {t.dtype}, expected torch.float32")
            elif not torch.isfinite(t).all():
                problems.append(f"non-finite:  {k} contains NaN or Inf")
    if dims.msg % dims.heads:
        problems.append(f"message dim {dims.msg} is not divisible by {dims.heads} heads")
    if dims.fov - 2 * len(ENC_LAYERS) < 1:
        problems.append(f"window side {dims.fov} is too small for {len(ENC_LAYERS)} unpadded 3x3 convs")
    if problems:
        prefix = {k.split(".")[0] for k in sd}
        hint = ""
        if len(prefix) == 1 and unexpected and len(unexpected) == len(sd):
            hint = f"\n  (every key starts with '{prefix.pop()}.': strip that prefix first)"
        raise CheckpointError(
            f"checkpoint does not match the EPH architecture {dims.as_dict()}: "
            f"{len(problems)} problem(s):\n  " + "\n  ".join(problems) + hint
        )


def sha256_file(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


# ----------------------------------------------------------------------------------------------
# Pass lists (what the Rust side builds each step)
# ----------------------------------------------------------------------------------------------


def build_passes(pos, fov: int = 9):
    """pos: (N, 2) integer (row, col). Returns int64 numpy arrays
    pass_agent [K], pass_other [K], pass_cell [K], self_pass [N], in row-major (i, j) order."""
    import numpy as np

    pos = np.asarray(pos, dtype=np.int64)
    n = pos.shape[0]
    r = fov // 2
    pa, po, pc, sp = [], [], [], []
    for i in range(n):
        for j in range(n):
            dr = int(pos[j, 0] - pos[i, 0])
            dc = int(pos[j, 1] - pos[i, 1])
            if i == j:
                sp.append(len(pa))
            elif not (abs(dr) <= r and abs(dc) <= r):
                continue
            pa.append(i)
            po.append(j)
            pc.append(fov * (dr + r) + (dc + r))
    a = lambda x: np.asarray(x, dtype=np.int64)  # noqa: E731
    return a(pa), a(po), a(pc), a(sp)


# ----------------------------------------------------------------------------------------------
# PyTorch oracle
# ----------------------------------------------------------------------------------------------


class CommLayer(nn.Module):
    def __init__(self, d: Dims):
        super().__init__()
        self.d = d
        H, M, P = d.hidden, d.msg, d.pos_embed
        self.norm1 = nn.LayerNorm(H)  # eps 1e-5
        self.norm2 = nn.LayerNorm(H)
        self.feed_forward = nn.Sequential(nn.Linear(H, d.ff), nn.ReLU(), nn.Linear(d.ff, H))
        self.position_embeddings = nn.Linear(d.cells, P)
        self.message_key = nn.Linear(H + P, M)
        self.message_value = nn.Linear(H + P, M)
        self.hidden_query = nn.Linear(H, M)
        self.head_agg = nn.Linear(M, M)
        self.gru1 = nn.GRUCell(M, H)
        self.gru2 = nn.GRUCell(H, H)

    def position_onehot(self, rel: torch.Tensor) -> torch.Tensor:
        """rel [N, N, 2] (rel[s][t] = pos[t] - pos[s]) -> one-hot [N, N, fov^2]; column-major index
        (d.row + R) + fov * (d.col + R); pairs outside the window use d = (0, 0)."""
        R, S = self.d.radius, self.d.fov
        inside = (rel.abs() <= R).all(-1, keepdim=True)
        rel = torch.where(inside, rel, torch.zeros_like(rel))
        idx = (rel[..., 0] + R) + S * (rel[..., 1] + R)
        return F.one_hot(idx, S * S).to(torch.float32)

    def forward(self, H: torch.Tensor, rel: torch.Tensor, A: torch.Tensor) -> torch.Tensor:
        """H [N, Hd]; rel [N, N, 2]; A [N, N] bool, A[s][t]: receiver t takes a message from s."""
        d = self.d
        n = H.shape[0]
        Hn = self.norm1(H)
        pe = self.position_embeddings(self.position_onehot(rel))  # [s, t, P]
        kin = torch.cat([Hn[:, None, :].expand(n, n, d.hidden), pe], dim=-1)  # [s, t, H+P]
        k = self.message_key(kin).view(n, n, d.heads, d.head_dim)
        v = self.message_value(kin).view(n, n, d.heads, d.head_dim)
        q = self.hidden_query(Hn).view(n, d.heads, d.head_dim)  # [t, h, e]
        score = (q[None, :, :, :] * k).sum(-1) / math.sqrt(d.head_dim)  # [s, t, h]
        score = score.masked_fill(~A[:, :, None], torch.finfo(torch.float32).min)
        w = torch.softmax(score, dim=0)  # over senders
        agg = (w[..., None] * v).sum(0).reshape(n, d.msg)  # [t, M]
        agg = self.head_agg(agg)
        o1 = self.gru1(agg, H)
        o2 = self.feed_forward(self.norm2(o1))
        o = self.gru2(o2, o1)
        has = A.any(dim=0)[:, None]
        return torch.where(has, o, H)


class CommBlock(nn.Module):
    def __init__(self, d: Dims):
        super().__init__()
        self.request_comm = CommLayer(d)
        self.reply_comm = CommLayer(d)

    def forward(self, h, rel, mask):
        if not mask.any():  # skip rule
            return h
        h = self.request_comm(h, rel, mask)
        return self.reply_comm(h, rel, mask.t())


class EPHNet(nn.Module):
    def __init__(self, d: Dims):
        super().__init__()
        self.d = d
        layers = []
        cin = d.obs_channels
        for cout in d.enc_channels:
            layers += [nn.Conv2d(cin, cout, 3, 1), nn.LeakyReLU(0.2)]
            cin = cout
        layers.append(nn.Flatten())
        self.obs_encoder = nn.Sequential(*layers)
        self.recurrent = nn.GRUCell(d.enc_out + d.actions, d.hidden)
        self.comm = CommBlock(d)
        self.adv = nn.Linear(d.hidden, d.actions)
        self.state = nn.Linear(d.hidden, 1)

    def dueling(self, h):
        adv = self.adv(h)
        return self.state(h) + adv - adv.mean(dim=1, keepdim=True)

    @torch.inference_mode()
    def step(self, obs, last_act, pos, hidden, force_mask=None):
        """obs [N,C,S,S] f32, last_act [N,A] f32, pos [N,2] int64, hidden [N,H] f32 (zeros at step 0).
        Returns dict with q [N,A], hidden [N,H], comm_mask [N,N] bool, and per-pass diagnostics.
        force_mask (test only): use this [N,N] bool mask instead of the computed comm mask."""
        R = self.d.radius
        n = obs.shape[0]
        rel = pos[None, :, :] - pos[:, None, :]  # rel[i][j] = pos[j] - pos[i]
        eye = torch.eye(n, dtype=torch.bool)
        fov = (rel.abs() <= R).all(-1) & ~eye
        test = fov | eye
        ii, jj = test.nonzero(as_tuple=True)  # row-major over (i, j)
        k = ii.shape[0]
        o = obs[ii].clone()
        o[torch.arange(k), 0, rel[ii, jj, 0] + R, rel[ii, jj, 1] + R] = 0.0
        lat = torch.cat([self.obs_encoder(o), last_act[ii]], dim=1)
        hk = self.recurrent(lat, hidden[ii])
        qk = self.dueling(hk)
        gk = qk.argmax(dim=1)
        self_k = (ii == jj).nonzero(as_tuple=True)[0]  # ascending i
        h_pre = hk[self_k]
        act_pre = torch.full((n, n), -1, dtype=torch.long)
        act_pre[ii, jj] = gk
        comm_mask = fov & (act_pre != act_pre.diagonal()[:, None])
        if force_mask is not None:
            comm_mask = force_mask & fov
        h = self.comm(h_pre, rel, comm_mask)
        q = self.dueling(h)
        return {
            "q": q,
            "hidden": h,
            "comm_mask": comm_mask,
            "pass_i": ii,
            "pass_j": jj,
            "pass_q": qk,
            "pass_act": gk,
            "h_pre": h_pre,
        }


def build_oracle(sd: dict, dims: Dims) -> EPHNet:
    net = EPHNet(dims)
    net.load_state_dict(sd, strict=True)
    net.eval()
    return net
