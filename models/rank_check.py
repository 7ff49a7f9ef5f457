#!/usr/bin/env python3
"""Do a model's Q-values rank actions (and agents) meaningfully? Measured on fresh episodes.

    python models/rank_check.py --model models/eph.onnx --checkpoint models/eph.pth [--episodes 60]

Rolls `--episodes` new DAgger-style episodes out with the model (`eph-solve collect`, episode
indices far from the training ones, 80% through the real decision loop), then reports on every
labelled agent-step with more than one legal move:
- top-1 / top-2 agreement of the Q ranking with the LaCAM expert's action, and the expert action's
  mean rank (0 = best);
- how often the runner-up action (what conflict resolution falls back on), for agents off their
  goal, makes progress or waits (distance-reducing move or stay) rather than stepping aside or back;
- between agents (what conflict resolution compares): the Spearman correlation of max-Q with the
  agent's remaining steps in the expert plan, per team-step, averaged.
It also checks that the checkpoint reproduces the Q-values the engine recorded (max |dQ|).
"""

from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import requires  # noqa: E402

requires.check(__file__)

import numpy as np  # noqa: E402

import train  # noqa: E402


def spearman(a, b):
    if len(a) < 3:
        return None
    ra = np.argsort(np.argsort(a)).astype(np.float64)
    rb = np.argsort(np.argsort(b)).astype(np.float64)
    ra -= ra.mean()
    rb -= rb.mean()
    den = np.sqrt((ra * ra).sum() * (rb * rb).sum())
    return float((ra * rb).sum() / den) if den > 0 else None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[1])
    ap.add_argument("--model", default=os.path.join(train.REPO, "models", "eph.onnx"))
    ap.add_argument("--checkpoint", default=os.path.join(train.REPO, "models", "eph.pth"))
    ap.add_argument("--work", default="/tmp/eph-rank-check")
    ap.add_argument("--episodes", type=int, default=60)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args(argv)
    import torch

    import eph_arch

    torch.set_num_threads(args.threads)
    os.makedirs(args.work, exist_ok=True)
    out = os.path.join(args.work, "data")
    train.run_collect(args.model, out, 0, 10_000_000, args.episodes, 0.2, 64, 20000, args.threads)
    rnd = train.Round(out)
    sd = eph_arch.load_checkpoint(args.checkpoint)
    net = eph_arch.build_oracle(sd, eph_arch.infer_dims(sd))
    q = np.asarray(rnd.q)
    dev = train.check_forward(net, rnd, torch, teams=128)
    lab = np.asarray(rnd.label).astype(np.int64)
    obs = np.asarray(rnd.obs)
    ok = lab != 255
    # Legal moves: not into a visible obstacle (stay always legal).
    c = 4
    blocked = np.stack([obs[:, 1, c - 1, c], obs[:, 1, c + 1, c], obs[:, 1, c, c - 1], obs[:, 1, c, c + 1],
                        np.zeros(len(obs), np.uint8)], 1).astype(bool)
    qm = np.where(blocked, -np.inf, q)
    several = (~blocked).sum(1) > 1
    sel = ok & several
    order = np.argsort(-qm, axis=1, kind="stable")
    rank = np.argmax(order == lab[:, None], axis=1)
    top1 = float((rank[sel] == 0).mean())
    top2 = float((rank[sel] <= 1).mean())
    mean_rank = float(rank[sel].mean())
    better = obs[:, 2:6, c, c].astype(bool)
    progress = np.concatenate([better, np.ones((len(obs), 1), bool)], 1)  # distance-reducing or stay
    second = order[:, 1]
    sel2 = sel & ((~blocked).sum(1) > 2) & (np.asarray(rnd.dist) > 0)
    runner_up_progress = float(progress[np.arange(len(obs)), second][sel2].mean())
    # Between agents: max-Q vs remaining steps, per team-step with >= 3 labelled agents off goal.
    ctg = np.asarray(rnd.ctg)
    dist = np.asarray(rnd.dist)
    cors = []
    for s0, n, _, _ in np.asarray(rnd.teams):
        s = slice(int(s0), int(s0 + n))
        m = ok[s] & (dist[s] > 0)
        if m.sum() >= 3:
            r = spearman(q[s].max(1)[m], ctg[s][m])
            if r is not None:
                cors.append(r)
    print(f"samples {len(lab)}, labelled with >1 legal move {int(sel.sum())}; forward check max|dq| {dev:.2e}")
    print(f"expert action: top-1 {top1:.3f}, top-2 {top2:.3f}, mean rank {mean_rank:.3f} (0 = best)")
    print(f"runner-up action makes progress or waits: {runner_up_progress:.3f} (agents off their goal with >2 legal moves)")
    print(f"Spearman(max Q, remaining steps) per team-step: mean {np.mean(cors):+.3f} over {len(cors)} team-steps")
    return 0


if __name__ == "__main__":
    sys.exit(main())
