#!/usr/bin/env python3
"""Train the default EPH model here, on CPU, by imitation of a LaCAM expert with DAgger.

    python models/train.py --work WORKDIR [--seed 0] ...     # everything, from scratch

The grid side (maps, observations, the EPH decision loop, the expert) is the Rust engine:
`eph-solve collect` rolls episodes out and writes the states (see src/imitation/dataset.rs for the
format). This file only learns: the network is the official architecture (eph_arch.EPHNet), trained
on the same inputs the solver feeds it, including the rollout's hidden state and communication mask.

Round 0 follows the expert's plans (behaviour cloning); every later round rolls the current model
out through randomly drawn ensemble members and labels the states it visits (DAgger), keeping all
earlier data. A polish phase ends the run: more optimizer steps over all aggregated data with a
fresh optimizer and a low-peak schedule (each round only trains briefly on a growing set, and the
main schedule has annealed to zero by the last one). A pocket stage (on by default; its split
form --pocket-stage-from CKPT runs it on a finished model) then collects fresh episodes whose goals
are built around dead-end pockets (one agent's goal behind another's), labelled by an expert whose
searches draw fresh tie-breakers (eph-solve collect --pockets --fresh-ties), and trains on them
alone with a fresh optimizer: the states where a parked agent must make way, which the main rounds barely
label because the expert's search failed there. Loss per agent:
  - cross-entropy of softmax(advantage) against 0.9 x the expert's action + 0.1 x a prior over the
    other actions (distance-reducing > stay > other free moves > blocked), so the runner-up actions
    that conflict resolution falls back to are ranked sensibly;
  - the state value regresses the agent's remaining steps in the expert's plan (/32), so that Q,
    which conflict resolution compares between agents, carries how far each agent still has to go.
    The sign and scale of that term in the exported Q (who wins a conflict) is chosen on held-out
    generated instances at the end (PRIORITY_GRID, or --priority), never on the evaluation sets.
    Several priorities solve different instances, so the end product is a *set* of exports (up to
    --models, chosen greedily on the same validation instances) and a `.models` list that the
    engine runs as one ensemble: the lowest makespan over all of them.
The pocket stage's further DAgger rounds (--pocket-rounds) solve more congested instances; the
network after its first training keeps some structured-map instances shorter. Both are shipped
(--ship-rounds), each with its own priority set, in the one list.
A dense stage (on by default; its split form --dense-stage-from CKPT) then continues from the
pocket stage's last network with DAgger rounds on congested random maps only (eph-solve collect
--random-only 40,0.3, most episodes with pockets, the expert with the swap operation): the list's
remaining failures are on such maps, which the mixed draw rarely gives. Its network is the list's
third.

The engine is built once with `cargo build --release` (the default features, Rerun included); set
EPH_TRAIN_ENGINE to an eph-solve binary to use that one instead, e.g. one built with
--no-default-features while iterating.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import requires  # noqa: E402

requires.check(__file__)

import numpy as np  # noqa: E402

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CTG_SCALE = 32.0


# ----------------------------------------------------------------------------------------------
# Data
# ----------------------------------------------------------------------------------------------


class Round:
    """One `eph-solve collect` folder, memory-mapped."""

    def __init__(self, path: str):
        self.path = path
        with open(os.path.join(path, "meta.json")) as f:
            self.meta = json.load(f)
        h = int(self.meta["hidden"])
        m = lambda name, dt, shape: np.memmap(os.path.join(path, name), dtype=dt, mode="r").reshape(shape)  # noqa: E731
        s = int(self.meta["samples"])
        self.obs = m("obs.u8", np.uint8, (s, 6, 9, 9))
        self.last_act = m("last_act.u8", np.uint8, (s,))
        self.hidden = m("hidden.f32", np.float32, (s, h))
        self.pos = m("pos.i32", np.int32, (s, 2))
        self.label = m("label.u8", np.uint8, (s,))
        self.ctg = m("ctg.f32", np.float32, (s,))
        self.dist = m("dist.f32", np.float32, (s,))
        self.q = m("q.f32", np.float32, (s, 5))
        self.teams = m("teams.i64", np.int64, (-1, 4))
        e = int(self.meta["edges"])
        self.edges = m("edges.u32", np.uint32, (e, 2)) if e else np.zeros((0, 2), np.uint32)
        if self.teams.shape[0] != int(self.meta["teams"]):
            raise SystemExit(f"error: {path}: teams.i64 holds {self.teams.shape[0]} teams, meta.json says "
                             f"{self.meta['teams']}\nfix: re-run eph-solve collect into an empty folder")


def team_batches(rounds, rng, agents_per_batch: int):
    """Yields lists of (round, team) with about `agents_per_batch` agents each, shuffled."""
    items = [(ri, ti) for ri, r in enumerate(rounds) for ti in range(r.teams.shape[0])
             if (r.label[r.teams[ti, 0]:r.teams[ti, 0] + r.teams[ti, 1]] != 255).any()]
    order = rng.permutation(len(items))
    batch, n = [], 0
    for k in order:
        ri, ti = items[k]
        batch.append((ri, ti))
        n += int(rounds[ri].teams[ti, 1])
        if n >= agents_per_batch:
            yield batch
            batch, n = [], 0
    if batch:
        yield batch


def gather(rounds, batch, torch):
    """Stacks a batch of teams into tensors."""
    obs, la, hid, pos, lab, ctg, dist, q, spans = [], [], [], [], [], [], [], [], []
    start = 0
    for ri, ti in batch:
        r = rounds[ri]
        s0, n, e0, ne = (int(x) for x in r.teams[ti])
        sl = slice(s0, s0 + n)
        obs.append(r.obs[sl])
        la.append(r.last_act[sl])
        hid.append(r.hidden[sl])
        pos.append(r.pos[sl])
        lab.append(r.label[sl])
        ctg.append(r.ctg[sl])
        dist.append(r.dist[sl])
        q.append(r.q[sl])
        spans.append((start, n, np.asarray(r.edges[e0:e0 + ne], dtype=np.int64)))
        start += n
    cat = np.concatenate
    la = cat(la).astype(np.int64)
    onehot = np.zeros((la.shape[0], 6), np.float32)
    onehot[np.arange(la.shape[0]), la] = 1.0
    t = torch.from_numpy
    return {
        "obs": t(cat(obs).astype(np.float32)),
        "last_act": t(onehot[:, :5].copy()),
        "hidden": t(cat(hid).copy()),
        "pos": t(cat(pos).astype(np.int64)),
        "label": t(cat(lab).astype(np.int64)),
        "ctg": t(cat(ctg).copy()),
        "dist": t(cat(dist).copy()),
        "q": t(cat(q).copy()),
        "spans": spans,
    }


# ----------------------------------------------------------------------------------------------
# Model
# ----------------------------------------------------------------------------------------------


def forward(net, b, torch):
    """The network's step for a batch of teams with the recorded hidden state and comm mask:
    the self pass (encoder, GRU), the two CommLayers per team, the dueling head.
    Returns (advantage [S,5], value [S], q [S,5])."""
    lat = torch.cat([net.obs_encoder(b["obs"]), b["last_act"]], dim=1)
    h_pre = net.recurrent(lat, b["hidden"])
    parts = []
    for start, n, edges in b["spans"]:
        h = h_pre[start:start + n]
        if len(edges):
            p = b["pos"][start:start + n]
            rel = p[None, :, :] - p[:, None, :]
            mask = torch.zeros((n, n), dtype=torch.bool)
            mask[torch.from_numpy(edges[:, 0]), torch.from_numpy(edges[:, 1])] = True
            h = net.comm(h, rel, mask)
        parts.append(h)
    h = torch.cat(parts, dim=0)
    adv = net.adv(h)
    v = net.state(h)[:, 0]
    q = v[:, None] + adv - adv.mean(dim=1, keepdim=True)
    return adv, v, q


def closer_moves(obs):
    """(N, 4) flags for up, down, left, right: the neighbour is strictly closer to the agent's goal
    (heuristic channels 2-5 at the centre cell of the field of view)."""
    return obs[:, 2:6, 4, 4] > 0


def prior_targets(obs, torch):
    """Soft prior over actions from the observation's centre cell: distance-reducing moves 1.0,
    stay 0.5, other moves to free cells 0.2, moves into a visible obstacle 0 (normalised)."""
    c = 4
    better = closer_moves(obs)
    blocked = torch.stack([obs[:, 1, c - 1, c], obs[:, 1, c + 1, c], obs[:, 1, c, c - 1], obs[:, 1, c, c + 1]], 1)
    w = torch.where(better, torch.full_like(blocked, 1.0), torch.full_like(blocked, 0.2))
    w = torch.where(blocked > 0, torch.zeros_like(w), w)
    w = torch.cat([w, torch.full_like(w[:, :1], 0.5)], dim=1)
    return w / w.sum(dim=1, keepdim=True)


def expert_closer(b, safe, torch):
    """Per agent-step: the expert's action is a distance-reducing move (never true for stay)."""
    better = closer_moves(b["obs"])
    return torch.cat([better, torch.zeros_like(better[:, :1])], dim=1).gather(1, safe[:, None])[:, 0]


def yielding(b, ok, closer):
    """Agents off their goal whose expert action is not a distance-reducing move: the expert waits
    or steps aside for someone else (4-5% of labelled agent-steps, nearly all with another agent
    adjacent). Imitation is weakest here: the weights after the last round pick the expert's action
    in about 31% of them, against 89% overall (the `yielding` column of the polish log)."""
    return ok & (b["dist"] > 0) & ~closer


def making_way(ok, safe, closer):
    """Agent-steps where the expert moves an agent to a cell that is not closer to its goal: it
    steps off its goal or backs away so that someone else can pass (1.6% + 3.1% of the labelled
    agent-steps). Every remaining failure of the 2400-step model ended in a state that needs this,
    and its weights pick the expert's move in only 35% (off the goal) and 47% (backing away) of
    them, against 90% overall (the `making way` column of the polish log). Unlike `yielding` it
    holds no waits, so weighting it up does not teach waiting."""
    return ok & (safe < 4) & ~closer


def losses(net, b, torch, value_weight: float, yield_weight: float = 1.0, way_weight: float = 1.0):
    F = torch.nn.functional
    adv, v, _ = forward(net, b, torch)
    lab = b["label"]
    ok = lab != 255
    safe = torch.where(ok, lab, torch.zeros_like(lab))
    target = 0.9 * F.one_hot(safe, 5).float() + 0.1 * prior_targets(b["obs"], torch)
    # Agents waiting on their goal count fully: one that steps off it costs the whole team a step.
    w = ok.float()
    closer = expert_closer(b, safe, torch)
    y = yielding(b, ok, closer)
    if yield_weight != 1.0:
        w = torch.where(y, w * yield_weight, w)
    mw = making_way(ok, safe, closer)
    if way_weight != 1.0:
        w = torch.where(mw, w * way_weight, w)
    ce = -(target * F.log_softmax(adv, dim=1)).sum(dim=1)
    ce = (ce * w).sum() / w.sum().clamp(min=1.0)
    vt = b["ctg"] / CTG_SCALE
    vl = (F.smooth_l1_loss(v, vt, reduction="none") * ok.float()).sum() / ok.float().sum().clamp(min=1.0)
    hit = (adv.argmax(1) == lab) & ok
    acc = hit.float().sum() / ok.float().sum().clamp(min=1.0)
    yacc = (hit & y).float().sum() / y.float().sum().clamp(min=1.0)
    wacc = (hit & mw).float().sum() / mw.float().sum().clamp(min=1.0)
    return ce + value_weight * vl, {"ce": ce.item(), "value": vl.item(), "acc": acc.item(), "yacc": yacc.item(),
                                    "wacc": wacc.item()}


# ----------------------------------------------------------------------------------------------
# Export and the engine
# ----------------------------------------------------------------------------------------------


def state_dict_np(net, priority_sign: float = 1.0, priority_scale: float = 1.0):
    """The weights in the official layout; the state head scaled by sign x scale (see module doc)."""
    sd = {k: v.detach().cpu().numpy().astype(np.float32, copy=True) for k, v in net.state_dict().items()}
    sd["state.weight"] = sd["state.weight"] * np.float32(priority_sign * priority_scale)
    sd["state.bias"] = sd["state.bias"] * np.float32(priority_sign * priority_scale)
    return sd


def write_onnx(net, path: str, meta: dict, priority_sign=1.0, priority_scale=1.0):
    """Fast export for rollouts (the final model goes through export.py and its verification)."""
    import onnx_graph
    model = onnx_graph.build_model(state_dict_np(net, priority_sign, priority_scale), net.d, meta)
    tmp = path + ".tmp"
    with open(tmp, "wb") as f:
        f.write(model.SerializeToString())
    os.replace(tmp, path)


ENGINE = None


def engine(work: str | None = None) -> str:
    """The engine binary: built once (release, the README's build) and copied into the working
    folder, so that rebuilding the repository mid-run cannot change a later round."""
    global ENGINE
    if ENGINE is None and os.environ.get("EPH_TRAIN_ENGINE"):
        ENGINE = os.environ["EPH_TRAIN_ENGINE"]
    if ENGINE is None:
        subprocess.run(["cargo", "build", "--release", "--bin", "eph-solve"],
                       cwd=REPO, check=True)
        exe = os.path.join(REPO, "target", "release", "eph-solve")
        if work is not None:
            frozen = os.path.join(work, "eph-solve")
            shutil.copy2(exe, frozen)
            exe = frozen
        ENGINE = exe
    return ENGINE


def run_collect(model, out, seed, first, episodes, expert_share, max_agents, max_nodes, threads, pockets=0.0,
                fresh_ties=False, make_way_first=False, deep_pockets=0.0, swap=False, focus=None):
    if os.path.exists(out):
        shutil.rmtree(out)
    cmd = [engine(), "collect", "--model", model, "--out", out, "--seed", str(seed), "--first", str(first),
           "--episodes", str(episodes), "--expert-share", str(expert_share), "--max-agents", str(max_agents),
           "--max-nodes", str(max_nodes), "--threads", str(threads)]
    if pockets > 0:
        cmd += ["--pockets", str(pockets)]
    if fresh_ties:
        cmd += ["--fresh-ties"]
    if make_way_first:
        cmd += ["--make-way-first"]
    if deep_pockets > 0:
        cmd += ["--deep-pockets", str(deep_pockets)]
    if swap:
        cmd += ["--swap"]
    if focus is not None:
        size, density, min_agents = focus
        cmd += ["--random-only", f"{size},{density:g}", "--min-agents", str(min_agents)]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"error: {' '.join(cmd)} failed ({r.returncode}):\n{r.stderr}")
    return json.loads(r.stdout)


INTERMEDIATE_META = {"eph.exporter": "models/train.py (intermediate)", "eph.contract_version": "1"}


def collect_round(net, args, torch, log, name, model_file, data_dir, first, episodes, share, pockets, fresh_ties,
                  make_way_first=False, deep_pockets=0.0, focus=None, max_agents=None, swap=None):
    """Exports the current weights, collects one round with them and checks the training forward pass
    against the Q-values the engine recorded. Returns the round and its history entry. `max_agents`
    and `swap` default to --max-agents and --swap."""
    model = os.path.join(args.work, model_file)
    write_onnx(net, model, INTERMEDIATE_META)
    out = os.path.join(args.work, data_dir)
    t0 = time.time()
    info = run_collect(model, out, args.seed, first, episodes, share,
                       args.max_agents if max_agents is None else max_agents, args.max_nodes, args.threads,
                       pockets, fresh_ties, make_way_first, deep_pockets, args.swap if swap is None else swap,
                       focus)
    rnd = Round(out)
    dev = check_forward(net, rnd, torch)
    eps = [json.loads(line) for line in open(os.path.join(out, "episodes.jsonl"))]
    pol = [e for e in eps if e["driver"] == "policy"]
    solved = sum(e["solved"] for e in pol)
    with_pockets = sum(1 for e in eps if e.get("pockets"))
    shown = f" ({with_pockets} with pockets)" if with_pockets else ""
    log(f"{name}: {episodes} episodes{shown}, {info['samples']} samples ({info['labelled']} labelled), "
        f"{time.time() - t0:.0f} s; policy episodes solved {solved}/{len(pol)}; "
        f"forward check max|dq| {dev:.2e}")
    if dev > 1e-3:
        raise SystemExit(f"error: the training forward pass disagrees with the engine (max |dq| {dev})")
    return rnd, {"round": None, "episodes": episodes, "samples": info["samples"], "policy_solved": solved,
                 "policy_episodes": len(pol), "collect_seconds": info["seconds"]}


def check_forward(net, rnd: Round, torch, teams: int = 64) -> float:
    """Max |q - recorded q| on the first teams of a round produced by this very network."""
    with torch.no_grad():
        b = gather([rnd], [(0, t) for t in range(min(teams, rnd.teams.shape[0]))], torch)
        _, _, q = forward(net, b, torch)
        return float((q - b["q"]).abs().max())


# ----------------------------------------------------------------------------------------------
# Conflict priority: chosen on held-out generated instances
# ----------------------------------------------------------------------------------------------

# (sign, scale) of the state value inside the exported Q. +1: an agent with more steps to go wins a
# conflict (PIBT's rule); -1: the one closer to its goal wins (what an RL-trained Q tends to do);
# 0: the advantage alone decides.
PRIORITY_GRID = ((1.0, 1.0), (1.0, 3.0), (-1.0, 1.0), (-1.0, 3.0), (0.0, 1.0), (-1.0, 0.5), (-1.0, 2.0))
# (family, `eph-solve gen` arguments, agents, instances; None = --val-agents / --val-count).
# "aisles" is the congestion check: long one-cell aisles, crowded enough that the priorities land
# between 25% and 60% there (at 128 agents all but one solved 0 of 6).
VALIDATION = (
    ("random", ["random", "--size", "40", "--density", "0.3"], None, None),
    ("warehouse", ["warehouse"], None, None),
    ("rooms", ["rooms", "--height", "48", "--width", "48", "--room", "8", "--clutter", "0.05"], None, None),
    ("aisles", ["warehouse", "--shelf-rows", "10", "--shelf-cols", "6", "--shelf-width", "10", "--aisle", "1",
                "--border", "6"], 100, 12),
)
CONGESTED = "aisles"


def validation_families(args):
    """(name, gen arguments, agents, instances) with the defaults filled in."""
    return [(name, gen, agents or args.val_agents, count or args.val_count) for name, gen, agents, count in VALIDATION]


def validation_set(work: str, families) -> str:
    """Generated instances (seeds 10_000+, far from the training episodes' seeds; never an
    evaluation map). Rebuilt when the families differ from the ones it was made for."""
    root = os.path.join(work, "validation")
    spec = json.dumps(families)
    stamp = os.path.join(root, "families.json")
    if os.path.exists(stamp):
        with open(stamp) as f:
            if f.read() == spec:
                return root
    tmp = root + ".tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    for name, gen, agents, count in families:
        for k in range(count):
            cmd = [engine(), "gen", *gen, "--agents", str(agents), "--seed", str(10_000 + k),
                   "--out", tmp, "--name", f"{name}-{k}"]
            subprocess.run(cmd, check=True, capture_output=True)
    with open(os.path.join(tmp, "families.json"), "w") as f:
        f.write(spec)
    shutil.rmtree(root, ignore_errors=True)
    os.replace(tmp, root)
    return root


def bench(model: str, glob: str, agents: int, threads: int, out: str, per_model: bool = False) -> dict:
    # Generated maps have no reference step cap: use the paper's 256.
    cmd = [engine(), "bench", "--scen-glob", glob, "--agents", str(agents), "--model", model,
           "--threads", str(threads), "--max-steps", "256", "--out", out]
    if per_model:
        cmd.append("--per-model")
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"error: {' '.join(cmd)} failed ({r.returncode}):\n{r.stderr}")
    with open(out) as f:
        return json.load(f)["settings"][0]


def select_priority(net, out_dir: str, args, log):
    """Scores every PRIORITY_GRID entry with the full ensemble on the validation instances. The
    congested family decides first, then the mean success rate of the others, then the mean EL/LB
    over all families. Why that order: at 48 agents almost every priority solves the light families,
    so with a plain mean the choice came down to one random 40x40 instance, and on three of four
    sets of weights it picked a priority that solves 8 to 44 points fewer warehouse scen files at
    128 agents than -1x1 on the same weights (model card, "The priority choice").

    All priorities run as one ensemble per family with `--per-model`: the engine computes the
    shared network once for all of them and reports each priority's own results, exactly those
    of a run of that priority alone."""
    families = validation_families(args)
    val = validation_set(args.work, families)
    light = [n for n, *_ in families if n != CONGESTED]
    best = None
    results = []
    outcomes = {}
    models = []
    for sign, scale in PRIORITY_GRID:
        models.append(os.path.join(out_dir, f"priority{sign:+.0f}x{scale:g}.onnx"))
        write_onnx(net, models[-1], {"eph.contract_version": "1"}, sign, scale)
    per = {}
    for name, _, agents, _ in families:
        st = bench(",".join(models), os.path.join(val, f"{name}-*.scen"), agents, args.threads,
                   os.path.join(out_dir, f"val-{name}.json"), per_model=True)
        per[name] = st
    for k, (sign, scale) in enumerate(PRIORITY_GRID):
        row = {"sign": sign, "scale": scale}
        for name, _, agents, _ in families:
            st = per[name]
            own = st["per_model"][k]
            row[name] = {"agents": agents, "instances": st["instances"], "success_rate": own["success_rate"],
                         "mean_episode_length": own["mean_episode_length"],
                         "el_over_lb": own["mean_el_over_lower_bound"]}
            outcomes[(sign, scale), name] = [(r["per_model"][k]["success"], r["per_model"][k]["episode_length"],
                                              r["makespan_lower_bound"]) for r in st["results"]]
        row["light_success_rate"] = sum(row[n]["success_rate"] for n in light) / len(light)
        row["el_over_lb"] = sum(row[n]["el_over_lb"] for n, *_ in families) / len(families)
        log(f"  priority sign {sign:+.0f} scale {scale:g}: {CONGESTED} {row[CONGESTED]['success_rate']:.3f}, "
            f"others {row['light_success_rate']:.3f}, EL/LB {row['el_over_lb']:.3f} " +
            " ".join(f"{n} {row[n]['success_rate']:.2f}/{row[n]['el_over_lb']:.3f}" for n, *_ in families))
        results.append(row)
        key = (-row[CONGESTED]["success_rate"], -row["light_success_rate"], row["el_over_lb"])
        if best is None or key < best[0]:
            best = (key, sign, scale)
    return best[1], best[2], results, outcomes


def union_key(chosen, outcomes, families):
    """select_priority's key for an ensemble over several priorities, from the per-instance
    results: an instance is solved if any priority solves it, in the fewest steps among those that
    do (the engine's selection), else it counts at the cap. (With one priority: its own key.)"""
    rates, ratios = {}, {}
    for name, *_ in families:
        per = [outcomes[p, name] for p in chosen]
        solved, ratio = 0, 0.0
        for runs in zip(*per):
            ok = [el for success, el, _ in runs if success]
            lb = runs[0][2]
            solved += bool(ok)
            ratio += (min(ok) if ok else max(el for _, el, _ in runs)) / lb
        rates[name] = solved / len(per[0])
        ratios[name] = ratio / len(per[0])
    light = [n for n, *_ in families if n != CONGESTED]
    return (-rates[CONGESTED], -sum(rates[n] for n in light) / len(light),
            sum(ratios.values()) / len(ratios))


def select_set(first, outcomes, families, most: int, log):
    """Greedy forward selection: start from the best single priority, add the one whose union
    improves the key most, while it improves and fewer than `most` are chosen. Each added model
    costs one more full ensemble per solve, hence the cap."""
    chosen = [first]
    key = union_key(chosen, outcomes, families)
    steps = [{"set": list(chosen), "key": list(key)}]
    while len(chosen) < most:
        cands = [p for p in PRIORITY_GRID if p not in chosen]
        if not cands:
            break
        k, p = min((union_key(chosen + [p], outcomes, families), p) for p in cands)
        if not k < key:
            break
        chosen.append(p)
        key = k
        steps.append({"set": list(chosen), "key": list(key)})
        log(f"  set {' '.join(f'{a:+.0f}x{b:g}' for a, b in chosen)}: {CONGESTED} {-key[0]:.3f}, "
            f"others {-key[1]:.3f}, EL/LB {key[2]:.3f}")
    return chosen, steps


# ----------------------------------------------------------------------------------------------
# Training loop
# ----------------------------------------------------------------------------------------------


def warm_cosine(peak: float, warm: int, total: int):
    """Learning rate at step s: linear warm-up over `warm` steps, then cosine to 0 at `total`."""
    def lr_at(s):
        if s < warm:
            return peak * (s + 1) / warm
        return peak * 0.5 * (1 + math.cos(math.pi * min(1.0, (s - warm) / max(1, total - warm))))
    return lr_at


def train_round(net, opt, rounds, rng, torch, args, steps: int, lr_at, step0: int, log, yield_weight=1.0,
                way_weight=1.0):
    net.train()
    done = 0
    t0 = time.time()
    stats = {"ce": 0.0, "value": 0.0, "acc": 0.0, "yacc": 0.0, "wacc": 0.0}
    seen = 0
    while done < steps:
        for batch in team_batches(rounds, rng, args.batch_agents):
            for g in opt.param_groups:
                g["lr"] = lr_at(step0 + done)
            b = gather(rounds, batch, torch)
            loss, st = losses(net, b, torch, args.value_weight, yield_weight, way_weight)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
            opt.step()
            for k in stats:
                stats[k] += st[k]
            seen += 1
            done += 1
            if done % 50 == 0 or done == steps:
                log(f"    step {step0 + done}: ce {stats['ce'] / seen:.4f} value {stats['value'] / seen:.4f} "
                    f"acc {stats['acc'] / seen:.3f} (yielding {stats['yacc'] / seen:.3f}, "
                    f"making way {stats['wacc'] / seen:.3f}) "
                    f"lr {lr_at(step0 + done):.2e} "
                    f"({(time.time() - t0) / done:.2f} s/step)")
                stats = {k: 0.0 for k in stats}
                seen = 0
            if done >= steps:
                break
    net.eval()


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[1], formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--work", required=True, help="working folder (data, checkpoints, logs)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rounds", type=int, default=5, help="DAgger rounds after the behaviour-cloning round")
    ap.add_argument("--episodes0", type=int, default=1000, help="expert episodes of round 0")
    ap.add_argument("--episodes", type=int, default=250, help="episodes per DAgger round")
    ap.add_argument("--expert-share", type=float, default=0.2, help="expert-driven share of DAgger episodes")
    ap.add_argument("--steps0", type=int, default=2000, help="optimizer steps after round 0")
    ap.add_argument("--steps", type=int, default=600, help="optimizer steps after each DAgger round")
    ap.add_argument("--batch-agents", type=int, default=512)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--value-weight", type=float, default=0.5)
    ap.add_argument("--max-agents", type=int, default=64)
    ap.add_argument("--max-nodes", type=int, default=20000)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--pockets", type=float, default=0.0, metavar="F",
                    help="fraction of episodes (every round) whose goals are rewritten into dead-end pockets, "
                         "one agent's goal behind another's (eph-solve collect --pockets; 0: the shipped run)")
    ap.add_argument("--fresh-ties", action="store_true",
                    help="the expert's PIBT draws tie-breakers per candidate (eph-solve collect --fresh-ties): "
                         "far fewer unlabelled states where a parked agent must make way; off: the shipped run's "
                         "rounds (its pocket stage always draws them)")
    ap.add_argument("--pocket-stage", action=argparse.BooleanOptionalAction, default=True,
                    help="after the polish, the pocket stage (see the module doc; on: the shipped run; "
                         "--no-pocket-stage: the model shipped before it, without the dense stage too)")
    ap.add_argument("--pocket-stage-from", metavar="CKPT",
                    help="skip training: run the pocket stage on this state_dict (then the dense stage, unless "
                         "--no-dense-stage), the priority choices and the exports (the split form of "
                         "--pocket-stage; its episodes from --first)")
    ap.add_argument("--ckpt-priority", metavar="SIGN,SCALE", default="1,1",
                    help="the conflict priority the --pocket-stage-from state_dict was exported with; its state "
                         "head is divided by it (models/eph.pth: -1,2; the polished weights the shipped pocket stage "
                         "started from, git show db99090:models/eph.pth: -1,1)")
    ap.add_argument("--pocket-share", type=float, default=0.5,
                    help="pocket stage: fraction of its episodes with pockets")
    ap.add_argument("--pocket-episodes0", type=int, default=150, help="pocket stage: expert episodes")
    ap.add_argument("--pocket-episodes", type=int, default=250,
                    help="pocket stage: DAgger episodes (--expert-share of them expert-driven)")
    ap.add_argument("--pocket-steps", type=int, default=800, help="pocket stage: optimizer steps")
    ap.add_argument("--pocket-lr", type=float, default=2e-4, help="pocket stage: peak learning rate")
    ap.add_argument("--pocket-rounds", type=int, default=3, metavar="R",
                    help="pocket stage: after its training, R-1 more DAgger rounds with the stage's model, each "
                         "followed by --pocket-more-steps on all its rounds")
    ap.add_argument("--pocket-more-steps", type=per_round_list, default=[400.0, 800.0], metavar="N[,N...]",
                    help="pocket stage: optimizer steps after each of those rounds (fresh Adam each; a list gives "
                         "one value per round, the last repeating)")
    ap.add_argument("--pocket-way-weight", type=per_round_list, default=[1.0, 3.0], metavar="W[,W...]",
                    help="pocket stage: weight of the making-way states (see `making_way`) in those rounds "
                         "(a list as for --pocket-more-steps)")
    ap.add_argument("--ship-rounds", type=ship_round_list, metavar="K[,K...]",
                    help="pocket stage: ship the network as it is after these of its trainings (1: its first, "
                         "k: after its round k), each with its own priority choice, all in one .models list "
                         "(default: 1 and --pocket-rounds; the first one's files are --out and its variants)")
    ap.add_argument("--deep-pockets", type=float, default=0.0, metavar="F",
                    help="pocket stage: share of pocket pairs whose blocker's goal lies inside the corridor, so it "
                         "must back out several steps (eph-solve collect --deep-pockets; 0: the shipped run)")
    ap.add_argument("--swap", action="store_true",
                    help="the expert's PIBT uses the swap operation, so it can back a parked agent out of a "
                         "corridor (eph-solve collect --swap; the dense stage always does; off: the shipped "
                         "run's other stages)")
    ap.add_argument("--make-way-first", action="store_true",
                    help="pocket and dense stages: label an agent to wait while a parked agent steps out of its way "
                         "(eph-solve collect --make-way-first; off: the shipped run)")
    ap.add_argument("--dense-stage", action=argparse.BooleanOptionalAction, default=True,
                    help="after the pocket stage, DAgger rounds on congested random maps only, from the pocket "
                         "stage's last network; the result is the list's last network (see dense_stage; off "
                         "with --no-pocket-stage too)")
    ap.add_argument("--dense-stage-from", metavar="CKPT",
                    help="skip training: run the dense stage alone on this state_dict (its state head divided by "
                         "--ckpt-priority), then the priority choice and the export of that one network")
    ap.add_argument("--dense-random", type=focus_spec, default=(40, 0.3), metavar="SIZE,DENSITY",
                    help="dense stage: the random maps (eph-solve collect --random-only; default 40,0.3, "
                         "the paper's random test maps)")
    ap.add_argument("--dense-min-agents", type=int, default=12, metavar="N",
                    help="dense stage: smallest team (teams up to --dense-max-agents, on a log scale)")
    ap.add_argument("--dense-max-agents", type=int, default=32, metavar="N",
                    help="dense stage: largest team (32, the shipped arm's; the arms up to 64 agents solved fewer "
                         "of the list's failures, see the model card)")
    ap.add_argument("--dense-rounds", type=int, default=3, metavar="R", help="dense stage: DAgger rounds")
    ap.add_argument("--dense-episodes", type=int, default=250,
                    help="dense stage: episodes per round (--expert-share of them expert-driven)")
    ap.add_argument("--dense-steps", type=per_round_list, default=[600.0, 600.0, 800.0], metavar="N[,N...]",
                    help="dense stage: optimizer steps after each round, on all its rounds (fresh Adam each; "
                         "the last value repeats)")
    ap.add_argument("--dense-way-weight", type=per_round_list, default=[3.0], metavar="W[,W...]",
                    help="dense stage: weight of the making-way states in those steps (per round, as "
                         "--dense-steps)")
    ap.add_argument("--dense-pockets", type=float, default=1.0, metavar="F",
                    help="dense stage: fraction of its episodes with pockets")
    ap.add_argument("--dense-deep-pockets", type=float, default=0.5, metavar="F",
                    help="dense stage: share of those pockets that are deep (eph-solve collect --deep-pockets)")
    ap.add_argument("--dense-first", type=int, default=900_000, metavar="I",
                    help="dense stage: its first episode index (far past every other stage's, so the split "
                         "form and the one command draw the same episodes)")
    ap.add_argument("--first", type=int, default=0, metavar="I",
                    help="first episode index of the run (a fine-tune on fresh episodes starts past the "
                         "shipped run's 2250)")
    ap.add_argument("--val-agents", type=int, default=48,
                    help="agents per validation instance (families without their own agent count)")
    ap.add_argument("--val-count", type=int, default=6,
                    help="validation instances per map family (families without their own instance count)")
    ap.add_argument("--out", default=os.path.join(REPO, "models", "eph.onnx"))
    ap.add_argument("--finish", metavar="CKPT[,CKPT...]",
                    help="skip training: take these trained state_dicts (one network each, as the stage's "
                         "pocket{K}.pth for the --ship-rounds K) through the priority choice and the export")
    ap.add_argument("--init", metavar="CKPT", help="start from this state_dict instead of random weights "
                                                "(fine-tuning; a fresh optimizer and learning-rate schedule)")
    ap.add_argument("--keep-data", type=int, default=0, metavar="R",
                    help="reuse the rounds data0..data{R-1} already in --work and start at round R "
                         "(with --init: more DAgger rounds on top of a finished run)")
    ap.add_argument("--polish-steps", type=int, default=4800, metavar="N",
                    help="after the rounds, N more optimizer steps over all aggregated data: a warm "
                         "restart with a fresh optimizer and schedule (0: none; 1200 and 2400 measured "
                         "worse at 128 agents, see the model card)")
    ap.add_argument("--polish-lr", type=float, default=2e-4, help="peak learning rate of the polish phase")
    ap.add_argument("--yield-weight", type=float, default=1.0,
                    help="loss weight of the yielding states in the polish phase (see yielding(); "
                         "1 = unweighted; 2 and 4 measured worse, see the model card)")
    ap.add_argument("--way-weight", type=float, default=1.0,
                    help="loss weight of the making-way states in the polish phase (see making_way(); "
                         "1 = unweighted; 3 measured no better, see the model card)")
    ap.add_argument("--priority", metavar="SIGN,SCALE", help="use this conflict priority instead of choosing "
                                                           "one on validation instances (e.g. 1,1)")
    ap.add_argument("--models", type=int, default=4, metavar="K",
                    help="export up to K priorities, chosen greedily on the validation instances, and list "
                         "them in the .models file beside --out (each one more ensemble per solve)")
    return ap


def main(argv=None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    if args.models < 1:
        ap.error("--models must be at least 1")
    if args.pocket_rounds < 1:
        ap.error("--pocket-rounds must be at least 1")
    if args.pocket_stage_from and args.dense_stage_from:
        ap.error("--pocket-stage-from and --dense-stage-from are two split forms: give one")
    for ckpt in (args.pocket_stage_from, args.dense_stage_from, args.init):
        if ckpt and not os.path.isfile(ckpt):
            ap.error(f"{ckpt}: no such checkpoint (give a state_dict .pth, e.g. models/eph-pocket3.pth)")
    # The dense stage follows the pocket stage (its split form runs it alone).
    args.dense_stage = bool(args.dense_stage_from) or (args.dense_stage and args.pocket_stage)
    if args.dense_stage and not args.finish:
        # Checked only when the stage runs: its defaults must not reject a run that does not use it.
        if args.dense_rounds < 1:
            ap.error("--dense-rounds must be at least 1")
        if not 1 <= args.dense_min_agents <= args.dense_max_agents:
            ap.error(f"--dense-min-agents {args.dense_min_agents} must be between 1 and --dense-max-agents "
                     f"{args.dense_max_agents}")
        for flag, value in (("--dense-pockets", args.dense_pockets), ("--dense-deep-pockets", args.dense_deep_pockets)):
            if not 0.0 <= value <= 1.0:
                ap.error(f"{flag} {value} is not a fraction in [0, 1]")
    if args.ship_rounds is None:
        args.ship_rounds = sorted({1, args.pocket_rounds})
    if max(args.ship_rounds) > args.pocket_rounds:
        ap.error(f"--ship-rounds {max(args.ship_rounds)} is past --pocket-rounds {args.pocket_rounds}")
    finish_from = args.finish.split(",") if args.finish else []
    finish_names = [f"pocket{k}" for k in args.ship_rounds] + ([dense_name(args)] if args.dense_stage else [])
    if len(finish_from) > 1 and len(finish_from) != len(finish_names):
        ap.error(f"--finish names {len(finish_from)} checkpoints, but the list has {len(finish_names)} networks "
                 f"({', '.join(finish_names)}: --ship-rounds, then the dense stage's unless --no-dense-stage): "
                 f"give one checkpoint per network, in that order")
    if args.priority:
        try:
            sign, scale = (float(x) for x in args.priority.split(","))
        except ValueError:
            ap.error(f"--priority {args.priority!r}: give SIGN,SCALE such as 1,1")

    import torch

    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    import eph_arch

    os.makedirs(args.work, exist_ok=True)
    logf = open(os.path.join(args.work, "train.log"), "a")

    def log(msg):
        line = f"[{time.strftime('%H:%M:%S')}] {msg}"
        print(line, flush=True)
        logf.write(line + "\n")
        logf.flush()

    started = time.time()
    engine(args.work)
    net = eph_arch.EPHNet(eph_arch.Dims())
    if args.init:
        net.load_state_dict(torch.load(args.init, map_location="cpu", weights_only=True))
    net.eval()
    opt = torch.optim.Adam(net.parameters(), lr=args.lr)
    total_steps = (args.steps0 if args.keep_data == 0 else 0) + args.rounds * args.steps
    lr_at = warm_cosine(args.lr, 100, total_steps)

    history = []
    if args.pocket_stage_from or args.dense_stage_from:
        try:
            ck_sign, ck_scale = (float(x) for x in args.ckpt_priority.split(","))
        except ValueError:
            ap.error(f"--ckpt-priority {args.ckpt_priority!r}: give SIGN,SCALE such as -1,1")
        if ck_sign * ck_scale == 0:
            ap.error("--ckpt-priority with sign or scale 0: that export has no state head left to recover")
        sd = torch.load(args.pocket_stage_from or args.dense_stage_from, map_location="cpu", weights_only=True)
        for k in ("state.weight", "state.bias"):
            sd[k] = sd[k] / (ck_sign * ck_scale)
        net.load_state_dict(sd)
        if args.dense_stage_from:
            history, shipped = dense_stage(net, args, [], log, torch)
        else:
            history, shipped = pocket_and_dense(net, args, args.first, [], log, torch)
        torch.save(net.state_dict(), os.path.join(args.work, "trained.pth"))
        return finish(net, shipped, args, history, started, log, torch)
    if finish_from:
        shipped = [(name, torch.load(f, map_location="cpu", weights_only=True))
                   for name, f in zip(finish_names if len(finish_from) > 1 else [None], finish_from)]
        prev = os.path.join(args.work, "history.json")
        if os.path.exists(prev):
            history = json.load(open(prev)).get("rounds", [])
        return finish(net, shipped, args, history, started, log, torch)
    rounds = []
    first = args.first
    step = 0
    for r in range(args.keep_data):
        rnd = Round(os.path.join(args.work, f"data{r}"))
        first += sum(1 for _ in open(os.path.join(rnd.path, "episodes.jsonl")))
        rounds.append(rnd)
    if args.keep_data:
        prev = os.path.join(args.work, "history.json")
        if os.path.exists(prev):
            history = json.load(open(prev)).get("rounds", [])[: args.keep_data]
        log(f"reusing rounds 0..{args.keep_data - 1} ({first} episodes) from {args.work}")
    # A fresh run is round 0 (behaviour cloning) plus --rounds DAgger rounds; a continued one adds
    # --rounds after the kept ones.
    end = args.rounds + 1 if args.keep_data == 0 else args.keep_data + args.rounds
    for r in range(args.keep_data, end):
        episodes = args.episodes0 if r == 0 else args.episodes
        share = 1.0 if r == 0 else args.expert_share
        rnd, entry = collect_round(net, args, torch, log, f"round {r}", f"round{r}-in.onnx", f"data{r}", first,
                                   episodes, share, args.pockets, args.fresh_ties)
        first += episodes
        entry["round"] = r
        history.append(entry)
        rounds.append(rnd)
        steps = args.steps0 if r == 0 else args.steps
        t0 = time.time()
        train_round(net, opt, rounds, rng, torch, args, steps, lr_at, step, log)
        step += steps
        log(f"round {r}: trained {steps} steps in {time.time() - t0:.0f} s")
        torch.save(net.state_dict(), os.path.join(args.work, f"round{r}.pth"))
    if args.polish_steps:
        polish(net, rounds, torch, args, log)
    if args.pocket_stage:
        torch.save(net.state_dict(), os.path.join(args.work, "polished.pth"))
        history, shipped = pocket_and_dense(net, args, first, history, log, torch)
    else:
        shipped = [(None, clone_state(net))]
    torch.save(net.state_dict(), os.path.join(args.work, "trained.pth"))
    return finish(net, shipped, args, history, started, log, torch)


def polish(net, rounds, torch, args, log):
    """A last pass over all aggregated data (optionally with the yielding states weighted up, see
    `yielding`). It has its own Adam, schedule and batch order (a fresh generator from --seed), so
    it gives the same weights whether it follows the rounds in one run or a finished run
    (--init --keep-data R --rounds 0)."""
    rng = np.random.default_rng(args.seed)
    opt = torch.optim.Adam(net.parameters(), lr=args.polish_lr)
    lr_at = warm_cosine(args.polish_lr, 50, args.polish_steps)
    t0 = time.time()
    log(f"polish: {args.polish_steps} steps on {len(rounds)} rounds, yielding states x{args.yield_weight:g}, "
        f"making-way states x{args.way_weight:g}, "
        f"lr {args.polish_lr:g}")
    train_round(net, opt, rounds, rng, torch, args, args.polish_steps, lr_at, 0, log, args.yield_weight,
                args.way_weight)
    log(f"polish: done in {time.time() - t0:.0f} s")


def clone_state(net) -> dict:
    return {k: v.detach().clone() for k, v in net.state_dict().items()}


def pocket_and_dense(net, args, first: int, history, log, torch):
    """The pocket stage, then (unless --no-dense-stage) the dense stage from its last network: the
    networks to ship from both, in the list's order."""
    history, shipped = pocket_stage(net, args, first, history, log, torch)
    if args.dense_stage:
        history, dense = dense_stage(net, args, history, log, torch)
        shipped += dense
    return history, shipped


def pocket_stage(net, args, first: int, history, log, torch):
    """Fresh pocket episodes (expert-driven, then DAgger with the same model) and --pocket-steps on
    them alone. Like the polish it has its own Adam, schedule and batch order, so the one-command run
    (--pocket-stage) and the split form on its polished weights (--pocket-stage-from) agree.

    Returns the history and the networks to ship: ("pocket{k}", state_dict) after each of its
    trainings k in --ship-rounds (also saved as pocket{k}.pth). Why more than the last: the further
    rounds solve more congested instances, but the first training's network keeps some
    structured-map instances a few steps shorter, and the ensemble keeps the best of both per
    instance (model card)."""
    kept = {}

    def keep(k):
        if k in args.ship_rounds:
            kept[k] = clone_state(net)
            torch.save(kept[k], os.path.join(args.work, f"pocket{k}.pth"))

    rng = np.random.default_rng(args.seed)
    opt = torch.optim.Adam(net.parameters(), lr=args.pocket_lr)
    lr_at = warm_cosine(args.pocket_lr, 100, args.pocket_steps)
    rounds = []

    def collect(k, episodes, share):
        rnd, entry = collect_round(net, args, torch, log, f"pocket stage {k}", f"pocket{k}-in.onnx", f"pocket{k}",
                                   first, episodes, share, args.pocket_share, True, args.make_way_first,
                                   args.deep_pockets)
        entry["round"] = f"pocket{k}"
        history.append(entry)
        rounds.append(rnd)
        return episodes

    for k, (episodes, share) in enumerate(((args.pocket_episodes0, 1.0), (args.pocket_episodes, args.expert_share))):
        first += collect(k, episodes, share)
    t0 = time.time()
    log(f"pocket stage: {args.pocket_steps} steps on its {len(rounds)} rounds, lr {args.pocket_lr:g}")
    train_round(net, opt, rounds, rng, torch, args, args.pocket_steps, lr_at, 0, log)
    log(f"pocket stage: trained {args.pocket_steps} steps in {time.time() - t0:.0f} s")
    keep(1)
    # Further DAgger rounds with the stage's own model: the stage's first rounds were collected with
    # the model before it, so only these hold the states (and communication masks) of the model
    # that has learned to make way.
    for k in range(2, args.pocket_rounds + 1):
        first += collect(k, args.pocket_episodes, args.expert_share)
        steps = int(per_round(args.pocket_more_steps, k - 2))
        way = per_round(args.pocket_way_weight, k - 2)
        train_fresh(net, rounds, rng, torch, args, steps, way, log, "pocket stage")
        keep(k)
    return history, [(f"pocket{k}", kept[k]) for k in args.ship_rounds]


def train_fresh(net, rounds, rng, torch, args, steps: int, way: float, log, name: str):
    """`steps` optimizer steps on `rounds` with a fresh Adam and a short warm-up (peak --pocket-lr),
    the making-way states weighted by `way`: one further training of the pocket or the dense stage."""
    opt = torch.optim.Adam(net.parameters(), lr=args.pocket_lr)
    lr_at = warm_cosine(args.pocket_lr, 50, steps)
    t0 = time.time()
    log(f"{name}: {steps} steps on its {len(rounds)} rounds, making-way states x{way:g}, lr {args.pocket_lr:g}")
    train_round(net, opt, rounds, rng, torch, args, steps, lr_at, 0, log, 1.0, way)
    log(f"{name}: trained {steps} steps in {time.time() - t0:.0f} s")


def dense_stage(net, args, history, log, torch):
    """DAgger rounds on random maps of one size and density only (--dense-random, teams from
    --dense-min-agents to --dense-max-agents, --dense-pockets of the episodes with pockets), each
    collected with the current model and labelled by the expert with fresh tie-breakers and the swap
    operation, then training on all the stage's rounds with a fresh Adam and the making-way states
    weighted. Why: congested random maps are rare in the mixed distribution (a 36-40 side with 48 or
    more agents about once in 150 episodes), and the list's remaining failures are all there. Its
    episodes start at --dense-first and its batch order is a fresh generator from --seed, so the one
    command and the split form (--dense-stage-from) train the same network from the same weights.
    Returns the history and the one network to ship, (dense_name, state_dict); each training's
    weights are also saved as dense{k}.pth."""
    rng = np.random.default_rng(args.seed)
    size, density = args.dense_random
    focus = (size, density, args.dense_min_agents)
    first = args.dense_first
    log(f"dense stage: {args.dense_rounds} rounds of {args.dense_episodes} episodes on {size}x{size} random maps "
        f"at density {density:g}, {args.dense_min_agents}-{args.dense_max_agents} agents")
    rounds = []
    for k in range(args.dense_rounds):
        rnd, entry = collect_round(net, args, torch, log, f"dense stage {k}", f"dense{k}-in.onnx", f"dense{k}",
                                   first, args.dense_episodes, args.expert_share, args.dense_pockets, True,
                                   args.make_way_first, args.dense_deep_pockets, focus, args.dense_max_agents,
                                   True)
        first += args.dense_episodes
        entry["round"] = f"dense{k}"
        history.append(entry)
        rounds.append(rnd)
        steps = int(per_round(args.dense_steps, k))
        way = per_round(args.dense_way_weight, k)
        train_fresh(net, rounds, rng, torch, args, steps, way, log, f"dense stage {k}")
        torch.save(net.state_dict(), os.path.join(args.work, f"dense{k + 1}.pth"))
    return history, [(dense_name(args), clone_state(net))]


def dense_name(args) -> str:
    """The dense stage's network in the list: dense{R} after its R rounds (file tag -dense{R})."""
    return f"dense{args.dense_rounds}"


def focus_spec(text: str) -> tuple[int, float]:
    """argparse type of --dense-random: SIZE,DENSITY (side at least 4, density in [0, 0.9])."""
    try:
        a, b = text.split(",")
        size, density = int(a), float(b)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: give SIZE,DENSITY such as 40,0.3")
    if size < 4 or not 0.0 <= density <= 0.9:
        raise argparse.ArgumentTypeError(f"{text!r}: the side must be at least 4 and the density in [0, 0.9]")
    return size, density


def per_round_list(text: str) -> list[float]:
    """argparse type of the per-round flags: non-negative numbers separated by commas."""
    try:
        items = [float(x) for x in text.split(",")]
    except ValueError:
        items = []
    if not items or min(items) < 0:
        raise argparse.ArgumentTypeError(f"{text!r}: give non-negative numbers separated by commas, e.g. 400,800")
    return items


def ship_round_list(text: str) -> list[int]:
    """argparse type of --ship-rounds: distinct positive integers separated by commas (the list's order)."""
    try:
        items = [int(x) for x in text.split(",")]
    except ValueError:
        items = []
    if not items or min(items) < 1 or len(set(items)) != len(items):
        raise argparse.ArgumentTypeError(f"{text!r}: give distinct round numbers from 1 separated by commas, e.g. 1,3")
    return items


def per_round(items: list[float], k: int) -> float:
    """The k-th entry of a per-round list; the last one repeats."""
    return items[min(k, len(items) - 1)]


def tagged_path(out: str, tag: str) -> str:
    """`out` with `tag` before its extension (eph.onnx, -pocket3 -> eph-pocket3.onnx)."""
    stem, ext = os.path.splitext(out)
    return f"{stem}{tag}{ext}"


def variant_path(out: str, sign: float, scale: float) -> str:
    """Where the export with another priority goes: beside --out, e.g. eph-priority-1x2.onnx."""
    return tagged_path(out, f"-priority{sign:+.0f}x{scale:g}")


def list_path(out: str) -> str:
    """The model list beside --out (eph.onnx -> eph.models), which the engine's default reads."""
    return os.path.splitext(out)[0] + ".models"


def export(ckpt: str, out: str, state_scale: float = 1.0):
    cmd = [sys.executable, os.path.join(REPO, "models", "export.py"), "--checkpoint", ckpt, "--out", out]
    if state_scale != 1.0:
        cmd += ["--state-scale", repr(state_scale)]
    if subprocess.run(cmd).returncode != 0:
        raise SystemExit(f"error: export.py refused {ckpt} (see above)")


STAGE_WORDS = {"pocket": "the pocket stage after its training", "dense": "the dense stage after its round"}


def describe(name: str) -> str:
    """A shipped network's name in words: pocket3 -> 'the pocket stage after its training 3'."""
    stage = name.rstrip("0123456789")
    return f"{STAGE_WORDS[stage]} {name[len(stage):]}"


def list_header(names) -> str:
    """The comment at the top of the .models list for the shipped networks' names (None: one
    network, no stage name)."""
    if len(names) == 1:
        return ("# One network, exported with the conflict priorities models/train.py chose (see\n"
                "# models/README.md); eph-solve runs its ensemble on each, lowest makespan wins.\n")
    return ("# Networks of one training run: " + ", ".join(names) + " (stage and training; see\n"
            "# models/README.md), each exported with the conflict priorities models/train.py chose for\n"
            "# it; eph-solve runs its ensemble on every file, lowest makespan wins.\n")


def finish(net, shipped, args, history, started, log, torch) -> int:
    """The priority choice and the exports for each shipped network [(name, state_dict)], and the
    one .models list over all their files. The first network's files are --out and its variants
    (checkpoint final.pth); each later network's are --out's stem + `-{name}` (final-{name}.pth),
    e.g. eph-pocket3.onnx and eph-dense3.onnx."""
    files, networks = [], []
    for i, (name, state) in enumerate(shipped):
        net.load_state_dict(state)
        tag = "" if i == 0 else f"-{name}"
        out_dir = args.work if i == 0 else os.path.join(args.work, f"choice{tag}")
        os.makedirs(out_dir, exist_ok=True)
        if len(shipped) > 1:
            log(f"network {i + 1} of {len(shipped)}: {describe(name)}")
        entry = finish_one(net, args, os.path.join(args.work, f"final{tag}.pth"), tagged_path(args.out, tag),
                           out_dir, log, torch)
        entry["network"] = name
        networks.append(entry)
        files += entry["files"]
    with open(os.path.join(args.work, "history.json"), "w") as f:
        json.dump({"args": vars(args), "rounds": history, "priority": networks[0]["priority"],
                   "networks": networks, "seconds": time.time() - started}, f, indent=1)
    listing = list_path(args.out)
    with open(listing, "w") as f:
        f.write(list_header([name for name, _ in shipped]))
        for path in files:
            f.write(os.path.relpath(path, os.path.dirname(os.path.abspath(listing))) + "\n")
    log(f"done in {time.time() - started:.0f} s; models {' '.join(files)}, list {listing}")
    return 0


def finish_one(net, args, ckpt: str, out: str, out_dir: str, log, torch) -> dict:
    """One network: its priority set (chosen on the validation instances unless --priority), its
    checkpoint and its exports."""
    steps = []
    if args.priority:
        sign, scale = (float(x) for x in args.priority.split(","))
        table = []
        chosen = [(sign, scale)]
        log(f"priority given: sign {sign:+.0f} scale {scale:g}")
    else:
        log("choosing the conflict priority on validation instances")
        sign, scale, table, outcomes = select_priority(net, out_dir, args, log)
        log(f"chosen: sign {sign:+.0f} scale {scale:g}")
        chosen, steps = select_set((sign, scale), outcomes, validation_families(args), args.models, log)
        log("chosen set: " + " ".join(f"{a:+.0f}x{b:g}" for a, b in chosen))
    # Every file of the list is one checkpoint with its state head rescaled (exact for these
    # factors), so that checkpoint alone re-derives the list (it is what models/eph.pth holds and
    # CI's --rebuild reads). It carries the first priority, unless that priority zeroes the head,
    # which no factor can undo: then it keeps the head as trained.
    base_factor = sign * scale if sign * scale != 0 else 1.0
    torch.save({k: torch.from_numpy(v) for k, v in state_dict_np(net, base_factor).items()}, ckpt)
    files = []
    for k, (a, b) in enumerate(chosen):
        files.append(out if k == 0 else variant_path(out, a, b))
        export(ckpt, files[-1], a * b / base_factor)
    log(f"checkpoint {ckpt}, models {' '.join(files)}")
    return {"checkpoint": ckpt, "files": files, "priority": {"sign": sign, "scale": scale, "validation": table,
                                                             "set": chosen, "set_steps": steps}}


if __name__ == "__main__":
    sys.exit(main())
