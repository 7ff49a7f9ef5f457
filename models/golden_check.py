#!/usr/bin/env python3
"""Cross-check against the reference itself: recompute the first 5 steps of every ensemble member of
the golden runs (shared/golden/*.json, made by the real reference with random-eph-seed0.pth) and
compare our Q-values, greedy actions and comm counts with the recorded ones.

    python models/golden_check.py [--golden DIR] [--benchmarks DIR] [--model MODEL.onnx]

Observations are built here from the test instance following reference-semantics.md section 2
(agents / obstacles / four heuristic bits from a BFS distance map to the agent's goal). The
positions and last actions of each step come from the golden file; the hidden state is chained by
us from zeros. Checks the PyTorch oracle and, with --model, the ONNX model.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import sys
from collections import deque

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import requires  # noqa: E402

requires.check(__file__)

import numpy as np  # noqa: E402
import torch  # noqa: E402

import eph_arch  # noqa: E402
import verify  # noqa: E402

INT32_MAX = 2147483647


def shared_dir():
    env = os.environ.get("EPH_SHARED")
    if env:
        return env
    here = os.path.dirname(os.path.abspath(__file__))
    for cand in (os.path.join(here, "..", "..", "shared"), os.path.join(here, "..", "shared")):
        if os.path.isdir(cand):
            return os.path.abspath(cand)
    return "/work/shared"


def bfs_dist(grid, goal):
    rows, cols = grid.shape
    dist = np.full(grid.shape, INT32_MAX, np.int64)
    dist[goal] = 0
    dq = deque([goal])
    while dq:
        r, c = dq.popleft()
        for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
            nr, nc = r + dr, c + dc
            if 0 <= nr < rows and 0 <= nc < cols and grid[nr, nc] == 0 and dist[nr, nc] == INT32_MAX:
                dist[nr, nc] = dist[r, c] + 1
                dq.append((nr, nc))
    return dist


def heuristic_maps(grid, goal):
    """[4, rows, cols] bool: up, down, left, right bits."""
    dist = bfs_dist(grid, goal)
    rows, cols = grid.shape
    out = np.zeros((4, rows, cols), bool)
    free = grid == 0
    big = np.full((1, cols), INT32_MAX)
    up = np.concatenate([big, dist[:-1]], 0)
    down = np.concatenate([dist[1:], big], 0)
    bigc = np.full((rows, 1), INT32_MAX)
    left = np.concatenate([bigc, dist[:, :-1]], 1)
    right = np.concatenate([dist[:, 1:], bigc], 1)
    for k, nb in enumerate((up, down, left, right)):
        out[k] = free & (nb < dist)
    return out


def observe(grid, heur, pos, R=4):
    n = len(pos)
    S = 2 * R + 1
    occ = np.zeros(grid.shape, np.float32)
    for r, c in pos:
        occ[r, c] = 1.0
    pad = lambda a: np.pad(a, [(0, 0)] * (a.ndim - 2) + [(R, R), (R, R)])  # noqa: E731
    occ_p, grid_p = pad(occ), pad(grid.astype(np.float32))
    obs = np.zeros((n, 6, S, S), np.float32)
    for i, (r, c) in enumerate(pos):
        obs[i, 0] = occ_p[r:r + S, c:c + S]
        obs[i, 0, R, R] = 0.0
        obs[i, 1] = grid_p[r:r + S, c:c + S]
        obs[i, 2:] = pad(heur[i].astype(np.float32))[:, r:r + S, c:c + S]
    return obs


def main(argv=None) -> int:
    sh = shared_dir()
    ap = argparse.ArgumentParser()
    ap.add_argument("--golden", default=os.path.join(sh, "golden"))
    ap.add_argument("--benchmarks", default=os.path.join(sh, "benchmarks", "eph-testsets"))
    ap.add_argument("--model", help="also check this ONNX model")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    sd = eph_arch.load_checkpoint(os.path.join(args.golden, "random-eph-seed0.pth"))
    dims = eph_arch.infer_dims(sd)
    eph_arch.check_state_dict(sd, dims)
    net = eph_arch.build_oracle(sd, dims)
    sess = verify.session(open(args.model, "rb").read()) if args.model else None
    worst = {"oracle": 0.0, "onnx": 0.0}
    steps = acts_bad = comm_bad = comm_steps = 0
    for path in sorted(glob.glob(os.path.join(args.golden, "*_inst*.json"))):
        g = json.load(open(path))
        bench = json.load(open(os.path.join(args.benchmarks, g["setting"] + ".json")))
        inst = bench["instances"][g["instance_index"]]
        rows = bench.get("grid") or inst["grid"]
        grid = np.array([[1 if ch == "@" else 0 for ch in row] for row in rows], np.int64)
        heur = np.stack([heuristic_maps(grid, tuple(gl)) for gl in g["goals"]])
        n = len(g["goals"])
        file_worst = 0.0
        for m in g["members"]:
            hid = {"oracle": np.zeros((n, dims.hidden), np.float32)}
            if sess:
                hid["onnx"] = hid["oracle"].copy()
            for s in m["first_steps"]:
                pos = np.array(s["positions"], np.int64)
                la = np.zeros((n, 5), np.float32)
                for i, a in enumerate(s["last_act_in"]):
                    if a >= 0:
                        la[i, a] = 1.0
                obs = observe(grid, heur, pos)
                gq = np.array(s["q_values"], np.float32)
                ref = net.step(torch.from_numpy(obs), torch.from_numpy(la), torch.from_numpy(pos),
                               torch.from_numpy(hid["oracle"]))
                res = {"oracle": (ref["q"].numpy(), ref["hidden"].numpy(), int(ref["comm_mask"].sum()))}
                if sess:
                    f = verify.feeds(obs, la, hid["onnx"], pos, dims.fov)
                    q, h, c = sess.run(["q", "hidden_out", "comm"], f)
                    res["onnx"] = (q, h, int(c.sum()))
                for k, (q, h, nc) in res.items():
                    d = float(np.abs(q - gq).max())
                    worst[k] = max(worst[k], d)
                    file_worst = max(file_worst, d)
                    if list(q.argmax(1)) != list(s["greedy_actions"]):
                        acts_bad += 1
                    if nc != s["comm_pairs"]:
                        comm_bad += 1
                    hid[k] = h
                steps += 1
                comm_steps += s["comm_pairs"] > 0
        print(f"{os.path.basename(path)}: max |q - reference| = {file_worst:.3g}")
    print(f"{steps} member-steps ({comm_steps} with communication); max |q - reference|: oracle {worst['oracle']:.3g}"
          + (f", onnx {worst['onnx']:.3g}" if sess else "")
          + f"; greedy-action mismatches {acts_bad}, comm-count mismatches {comm_bad}")
    ok = acts_bad == 0 and comm_bad == 0 and max(worst.values()) <= verify.TOLERANCE
    print("golden check " + ("passed" if ok else "FAILED"))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
