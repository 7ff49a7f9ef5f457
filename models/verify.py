"""Checks an ONNX model of the EPH contract against the PyTorch oracle (eph_arch.EPHNet.step).

Used by export.py (before anything is written) and by check_export.py (on an existing file).
"""

from __future__ import annotations

import math
import time

import numpy as np
import onnxruntime as ort
import torch

from eph_arch import Dims, EPHNet, build_passes

TOLERANCE = 1e-4
NEAR_TIE = 1e-5  # a greedy decision whose oracle Q margin is below this may legitimately flip


def session(model_bytes: bytes, optimize: bool = True) -> ort.InferenceSession:
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = (ort.GraphOptimizationLevel.ORT_ENABLE_ALL if optimize
                                   else ort.GraphOptimizationLevel.ORT_DISABLE_ALL)
    return ort.InferenceSession(model_bytes, so, providers=["CPUExecutionProvider"])


def feeds(obs, last_act, hidden, pos, fov):
    pa, po, pc, sp = build_passes(pos, fov)
    return {"obs": obs, "last_act": last_act, "hidden": hidden, "pass_agent": pa, "pass_other": po,
            "pass_cell": pc, "self_pass": sp}


# ---------------------------------------------------------------------------------------------
# Input generators
# ---------------------------------------------------------------------------------------------


def place(rng, n, rows, cols, blocked=None):
    free = np.flatnonzero(~blocked.ravel()) if blocked is not None else np.arange(rows * cols)
    cells = rng.choice(free, n, replace=False)
    return np.stack([cells // cols, cells % cols], 1).astype(np.int64)


def observe(rng, pos, grid, dims: Dims, p_heur=0.25):
    """Binary observation in the reference's layout: ch 0 = other agents in the window (centre 0),
    ch 1 = obstacles (0 outside the map), ch 2.. = random binary 'heuristic' bits on free cells."""
    n = pos.shape[0]
    R, S = dims.radius, dims.fov
    rows, cols = grid.shape
    obs = np.zeros((n, dims.obs_channels, S, S), np.float32)
    occ = np.zeros(grid.shape, bool)
    occ[pos[:, 0], pos[:, 1]] = True
    pad = lambda a: np.pad(a, R)  # noqa: E731
    occ_p, grid_p = pad(occ), pad(grid)
    inside_p = pad(np.ones(grid.shape, bool))
    for i in range(n):
        r, c = pos[i]
        win = (slice(r, r + S), slice(c, c + S))
        obs[i, 0] = occ_p[win]
        obs[i, 0, R, R] = 0.0
        if dims.obs_channels > 1:
            obs[i, 1] = grid_p[win]
        free = inside_p[win] & ~grid_p[win].astype(bool)
        for ch in range(2, dims.obs_channels):
            obs[i, ch] = (rng.random((S, S)) < p_heur) & free
    return obs


def random_hidden(rng, n, h):
    return np.tanh(rng.normal(scale=0.8, size=(n, h))).astype(np.float32)


def onehot(acts, a):
    return np.eye(a, dtype=np.float32)[np.asarray(acts)]


# ---------------------------------------------------------------------------------------------
# Comparison
# ---------------------------------------------------------------------------------------------


class Stats:
    def __init__(self):
        self.sections = {}  # name -> [cases, active edges]
        self.section = "all"
        self.dq = 0.0
        self.dh = 0.0
        self.cases = 0
        self.passes = 0
        self.comm_edges = 0
        self.comm_steps = 0
        self.action_mismatch = 0
        self.comm_mismatch = 0
        self.near_ties = 0
        self.failures = []

    def section_line(self):
        return "; ".join(f"{k}: {c} cases, {s} with comm, {e} active edges" for k, (c, e, s) in self.sections.items())

    def line(self):
        return (f"cases={self.cases} passes={self.passes} steps-with-comm={self.comm_steps} "
                f"active-edges={self.comm_edges} max|dq|={self.dq:.3g} max|dh|={self.dh:.3g} "
                f"action-mismatch={self.action_mismatch} comm-mismatch={self.comm_mismatch} "
                f"near-tie-skips={self.near_ties}")


def _margin(q):
    s = np.sort(q, axis=1)
    return s[:, -1] - s[:, -2] if q.shape[1] > 1 else np.full(q.shape[0], np.inf)


def compare(st: Stats, label, ref, out, f):
    """ref: oracle dict; out: (q, hidden_out, comm) from ORT. Returns False on a near-tie divergence
    (the case is then not scored and a rollout should stop)."""
    q, h, comm = out
    pa, po = f["pass_agent"], f["pass_other"]
    assert np.array_equal(ref["pass_i"].numpy(), pa) and np.array_equal(ref["pass_j"].numpy(), po), \
        "pass order differs between build_passes and the oracle"
    cm = ref["comm_mask"].numpy()[pa, po]
    if not np.array_equal(cm, comm):
        bad = np.flatnonzero(cm != comm)
        pm = _margin(ref["pass_q"].numpy())
        sp = f["self_pass"][pa[bad]]
        if np.all(np.minimum(pm[bad], pm[sp]) < NEAR_TIE):
            st.near_ties += 1
            return False
        st.comm_mismatch += 1
        st.failures.append(f"{label}: comm flags differ at passes {bad[:8].tolist()}")
    rq, rh = ref["q"].numpy(), ref["hidden"].numpy()
    dq, dh = float(np.abs(q - rq).max()), float(np.abs(h - rh).max())
    ra, oa = rq.argmax(1), q.argmax(1)
    if not np.array_equal(ra, oa):
        bad = np.flatnonzero(ra != oa)
        if np.all(_margin(rq)[bad] < NEAR_TIE):
            st.near_ties += 1
        else:
            st.action_mismatch += 1
            st.failures.append(f"{label}: greedy actions differ for agents {bad[:8].tolist()}")
    st.dq, st.dh = max(st.dq, dq), max(st.dh, dh)
    if not (dq <= TOLERANCE and dh <= TOLERANCE) or not (math.isfinite(dq) and math.isfinite(dh)):
        st.failures.append(f"{label}: max|dq|={dq:.3g} max|dh|={dh:.3g} above {TOLERANCE}")
    st.cases += 1
    sec = st.sections.setdefault(st.section, [0, 0, 0])
    sec[0] += 1
    sec[1] += int(cm.sum())
    sec[2] += int(cm.any())
    st.passes += len(pa)
    st.comm_edges += int(cm.sum())
    st.comm_steps += int(cm.any())
    return True


def _oracle(net, obs, la, pos, hid, force=None):
    t = torch.from_numpy
    return net.step(t(obs), t(la), t(pos), t(hid), force_mask=None if force is None else t(force))


# ---------------------------------------------------------------------------------------------
# The test plan
# ---------------------------------------------------------------------------------------------

SINGLE = [  # (N, board side): dense boards make agents see each other, large ones spread them out
    (1, 1), (1, 30), (2, 2), (2, 3), (2, 50), (5, 3), (5, 5), (5, 100), (40, 7), (40, 12), (40, 200),
]
ROLLOUTS = [  # (N, board side, obstacle density, steps)
    (1, 5, 0.0, 4), (2, 3, 0.0, 6), (5, 5, 0.2, 8), (12, 8, 0.2, 8), (40, 12, 0.2, 6), (64, 20, 0.3, 4),
]
FORCED = [(2, 2), (5, 3), (5, 6), (40, 9), (40, 14)]  # comm-maths check with random masks


def verify(model_bytes: bytes, net: EPHNet, dims: Dims, seed: int = 0, forced_bytes: bytes | None = None,
           log=print) -> Stats:
    rng = np.random.default_rng(seed)
    st = Stats()
    sessions = [("ort-opt", session(model_bytes, True)), ("ort-noopt", session(model_bytes, False))]

    def run_all(label, obs, la, hid, pos):
        f = feeds(obs, la, hid, pos, dims.fov)
        outs = [(nm, s.run(["q", "hidden_out", "comm"], f)) for nm, s in sessions]
        return f, outs

    # 1) single steps: random hidden state and last action, realistic and fully random observations
    st.section = "single steps"
    for n, side in SINGLE:
        for mode in ("layout", "noise"):
            grid = rng.random((side, side)) < 0.15
            if (~grid).sum() < 2 * n:
                grid[:] = False
            pos = place(rng, n, side, side, grid)
            obs = observe(rng, pos, grid.astype(np.float32), dims) if mode == "layout" else \
                (rng.random((n, dims.obs_channels, dims.fov, dims.fov)) < 0.3).astype(np.float32)
            la = onehot(rng.integers(0, dims.actions, n), dims.actions)
            la[rng.random(n) < 0.2] = 0.0
            hid = random_hidden(rng, n, dims.hidden) if rng.random() < 0.7 else np.zeros((n, dims.hidden), np.float32)
            ref = _oracle(net, obs, la, pos, hid)
            f, outs = run_all(f"single N={n} side={side} {mode}", obs, la, hid, pos)
            for nm, out in outs:
                compare(st, f"{nm} single N={n} side={side} {mode}", ref, out, f)

    # 2) rollouts from zero state, feeding each side's own hidden_out back
    st.section = "rollouts"
    for n, side, dens, steps in ROLLOUTS:
        grid = rng.random((side, side)) < dens
        pos = place(rng, n, side, side, grid)
        hid_ref = np.zeros((n, dims.hidden), np.float32)
        hid_ort = {nm: hid_ref.copy() for nm, _ in sessions}
        la = np.zeros((n, dims.actions), np.float32)
        for t in range(steps):
            obs = observe(rng, pos, grid.astype(np.float32), dims)
            ref = _oracle(net, obs, la, pos, hid_ref)
            f = feeds(obs, la, hid_ref, pos, dims.fov)
            stop = False
            for nm, s in sessions:
                fo = dict(f, hidden=hid_ort[nm])
                out = s.run(["q", "hidden_out", "comm"], fo)
                if not compare(st, f"{nm} rollout N={n} side={side} t={t}", ref, out, fo):
                    stop = True
                hid_ort[nm] = out[1]
            if stop:
                log(f"  rollout N={n} side={side}: near-tie at t={t}, rollout stopped there")
                break
            hid_ref = ref["hidden"].numpy()
            acts = ref["q"].numpy().argmax(1)
            la = onehot(acts, dims.actions)
            pos = _move(pos, acts, grid)

    # 3) the communication maths with arbitrary masks (test-only graph variant with comm as input)
    st.section = "forced masks"
    if forced_bytes is not None:
        fs = [("ort-opt", session(forced_bytes, True)), ("ort-noopt", session(forced_bytes, False))]
        for n, side in FORCED:
            for density in (0.0, 0.15, 0.5, 1.0):
                grid = np.zeros((side, side), bool)
                pos = place(rng, n, side, side, grid)
                obs = observe(rng, pos, grid.astype(np.float32), dims)
                la = onehot(rng.integers(0, dims.actions, n), dims.actions)
                hid = random_hidden(rng, n, dims.hidden)
                mask = rng.random((n, n)) < density
                ref = _oracle(net, obs, la, pos, hid, force=mask)
                f = feeds(obs, la, hid, pos, dims.fov)
                f["comm_in"] = ref["comm_mask"].numpy()[f["pass_agent"], f["pass_other"]]
                for nm, s in fs:
                    compare(st, f"{nm} forced-mask N={n} side={side} p={density}", ref,
                            s.run(["q", "hidden_out", "comm"], f), f)
    return st


MOVES = np.array([[-1, 0], [1, 0], [0, -1], [0, 1], [0, 0]], np.int64)


def _move(pos, acts, grid):
    """Simple world for rollouts: agents move in index order into free, unoccupied cells."""
    pos = pos.copy()
    occ = {tuple(p) for p in pos}
    rows, cols = grid.shape
    for i, a in enumerate(acts):
        if a >= len(MOVES):
            continue
        nr, nc = pos[i] + MOVES[a]
        if 0 <= nr < rows and 0 <= nc < cols and not grid[nr, nc] and (nr, nc) not in occ:
            occ.discard(tuple(pos[i]))
            pos[i] = (nr, nc)
            occ.add((nr, nc))
    return pos


# ---------------------------------------------------------------------------------------------
# Position-table rewrite: deviation against the dense formulation
# ---------------------------------------------------------------------------------------------


def table_deviation(sd_np: dict, net: EPHNet, dims: Dims, seed: int = 0) -> float:
    """max |message_{key,value}(concat(Hn, pe(onehot(idx)))) - (Hn @ W_h + table[idx])| in float32
    over every idx and a batch of hidden vectors (normalised real-looking ones)."""
    from onnx_graph import position_tables

    rng = np.random.default_rng(seed)
    worst = 0.0
    for layer in ("request_comm", "reply_comm"):
        mod = getattr(net.comm, layer)
        tab, w_h = position_tables(sd_np, layer, dims.fov, dims.hidden)
        hn = mod.norm1(torch.from_numpy(random_hidden(rng, 64, dims.hidden)))
        with torch.inference_mode():
            for idx in range(dims.cells):
                pe = mod.position_embeddings(torch.nn.functional.one_hot(
                    torch.full((hn.shape[0],), idx), dims.cells).float())
                x = torch.cat([hn, pe], 1)
                dense = torch.cat([mod.message_key(x), mod.message_value(x)], 1)
                rew = hn @ torch.from_numpy(w_h) + torch.from_numpy(tab[idx])
                worst = max(worst, float((dense - rew).abs().max()))
    return worst


# ---------------------------------------------------------------------------------------------
# Timing
# ---------------------------------------------------------------------------------------------


def bench(model_bytes: bytes, dims: Dims, n: int, passes_per_agent: float, repeats: int = 50, seed: int = 0):
    """Wall time of one Run (ORT CPU, 1 thread, all graph optimisations) with N agents and about
    passes_per_agent passes per agent (self pass included), on random boards without obstacles.
    Draws several inputs and times one where the step communicates and one where it does not (when
    both occur). Returns a list of (label, median_ms, min_ms, K, active_edges)."""
    rng = np.random.default_rng(seed)
    s = session(model_bytes, True)
    target = n * passes_per_agent
    side = max(1, int(math.ceil(math.sqrt(n))))
    while True:  # smallest board whose typical K is at most the target
        ks = [len(build_passes(place(rng, n, side, side), dims.fov)[0]) for _ in range(5)]
        if np.median(ks) <= target or side > 1000:
            break
        side += 1
    found = {}
    for _ in range(60):
        pos = place(rng, n, side, side)
        k = len(build_passes(pos, dims.fov)[0])
        if abs(k - target) > max(2, 0.1 * target):
            continue
        obs = observe(rng, pos, np.zeros((side, side), np.float32), dims)
        la = onehot(rng.integers(0, dims.actions, n), dims.actions)
        f = feeds(obs, la, random_hidden(rng, n, dims.hidden), pos, dims.fov)
        edges = int(s.run(["comm"], f)[0].sum())
        found.setdefault("with comm" if edges else "no comm", (f, k, edges))
        if len(found) == 2:
            break
    out = []
    for label, (f, k, edges) in sorted(found.items()):
        for _ in range(5):
            s.run(None, f)
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            s.run(None, f)
            times.append(time.perf_counter() - t0)
        out.append((label, 1e3 * float(np.median(times)), 1e3 * float(np.min(times)), k, edges))
    return out
