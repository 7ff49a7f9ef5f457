#!/usr/bin/env python3
"""Evaluate a model on the paper's test sets (and the thousand-agent scen files) with the benchmark
runner, and print the model card's table: ours next to the paper's, with the makespan lower bound.

    python models/evaluate.py [--model models/eph.models] [--limit N] [--only den312d,warehouse]
                              [--agents 4,8,16,32,64] [--scen-agents 128,256] [--scen-limit N]
                              [--piece N] [--resume] [--engine PATH] [--out results.json]

Each setting is one `eph-solve bench` run (full ensemble, the preset the paper uses for the map
kind, each instance's own cap: 256 for den312d and 40x40, 512 for warehouse), or with --piece N
several runs of N instances each (`bench --skip`), merged. Every run's JSON is saved as it
finishes; with --resume a run whose JSON is already there, for the same model bytes, is read
instead of run again, so a long evaluation (hours on 2 cores) survives interruptions.
Shared data: $EPH_SHARED, else ../shared.
"""

from __future__ import annotations

import argparse
import glob
import hashlib
import json
import os
import subprocess
import sys
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PAPER = {  # EPH paper, structured-map table (EL, SR); ../shared/benchmarks/eph-testsets/README.md
    "den312d": {4: 79.05, 8: 91.42, 16: 104.87, 32: 110.78, 64: 121.66},
    "warehouse": {4: 134.56, 8: 151.94, 16: 164.05, 32: 176.35, 64: 189.58},
}
AGENTS = (4, 8, 16, 32, 64)
KINDS = ("den312d", "warehouse", "40length")


def shared() -> str:
    d = os.environ.get("EPH_SHARED") or os.path.join(REPO, "..", "shared")
    if not os.path.isdir(os.path.join(d, "benchmarks", "eph-testsets")):
        raise SystemExit(f"error: shared data not found at {d}\n"
                         "fix: set EPH_SHARED to the folder holding benchmarks/eph-testsets and maps")
    return d


def engine(given=None) -> str:
    if given:
        return given
    cmd = ["cargo", "build", "--release", "--bin", "eph-solve"]
    r = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"error: {' '.join(cmd)} failed ({r.returncode}):\n{r.stderr[-4000:].rstrip()}\n"
                         "fix: build it by hand to see why, or pass --engine PATH/eph-solve")
    return os.path.join(REPO, "target", "release", "eph-solve")


def positive(text: str) -> int:
    """An argparse type: a whole number of at least 1."""
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not a whole number") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"{n}: give at least 1")
    return n


def counts(text: str) -> list[int]:
    """An argparse type: comma-separated agent counts, each at least 1 ('' = none)."""
    return [positive(x) for x in text.split(",") if x.strip()]


def settings(sh: str, only, agents, scen_agents):
    ts = os.path.join(sh, "benchmarks", "eph-testsets")
    for kind in KINDS:
        if only and kind not in only:
            continue
        for n in agents:
            name = f"{kind}_{n}agents" + ("_0.3density" if kind == "40length" else "")
            path = os.path.join(ts, name + ".json")
            with open(path) as f:
                size = len(json.load(f)["instances"])
            yield kind, n, name, ["--instances", path], size
    for kind, stem in (("den312d", "den312d-random-*.scen"), ("warehouse", "warehouse-10-20-10-2-1-random-*.scen")):
        if only and kind not in only:
            continue
        for n in scen_agents:
            pattern = os.path.join(sh, "maps", stem)
            yield kind, n, f"{kind}-scen_{n}agents", ["--scen-glob", pattern, "--agents", str(n)], len(glob.glob(pattern))


def model_files(model: str):
    """The ONNX files a --model argument names: a .models list (one file per line, relative to the
    list, '#' comments) or comma-separated paths."""
    out = []
    for m in model.split(","):
        if m.endswith(".models"):
            with open(m) as f:
                lines = [ln.split("#")[0].strip() for ln in f]
            out += [os.path.join(os.path.dirname(m), ln) for ln in lines if ln]
        else:
            out.append(m)
    return out


def model_stamp(model: str) -> str:
    """A short digest of the model files' bytes, in order: results on disk are reused only for
    exactly these models."""
    h = hashlib.sha256()
    for path in model_files(model):
        with open(path, "rb") as f:
            h.update(hashlib.sha256(f.read()).digest())
    return h.hexdigest()[:12]


def merge(parts):
    """One setting's summary from the bench summaries of its pieces, computed as the bench runner
    computes it (means over instances; median of the per-instance wall times)."""
    results = [r for st in parts for r in st["results"]]
    names = [r["name"] for r in results]
    if len(set(names)) != len(names):
        raise SystemExit(f"error: pieces of {parts[0]['name']} overlap: {sorted(names)}")
    n = len(results)
    mean = lambda xs: sum(xs) / n
    secs = sorted(r["seconds"] for r in results)
    mid = n // 2
    return {
        "name": parts[0]["name"], "instances": n, "results": results,
        "success_rate": mean([float(r["success"]) for r in results]),
        "mean_episode_length": mean([r["episode_length"] for r in results]),
        "mean_makespan_lower_bound": mean([r["makespan_lower_bound"] for r in results]),
        "mean_el_over_lower_bound": mean([r["episode_length"] / max(r["makespan_lower_bound"], 1)
                                          for r in results]),
        "mean_sum_of_costs": mean([r["sum_of_costs"] for r in results]),
        "median_seconds": secs[mid] if n % 2 else (secs[mid - 1] + secs[mid]) / 2,
    }


def run_bench(exe, extra, args, out, skip, limit, resume):
    """One bench run over instances skip..skip+limit (or its saved JSON with --resume); returns its
    setting summary."""
    if not (resume and os.path.exists(out)):
        cmd = [exe, "bench", *extra, "--model", args.model, "--threads", str(args.threads),
               "--skip", str(skip), "--limit", str(limit), "--out", out + ".tmp"]
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode != 0:
            raise SystemExit(f"error: {' '.join(cmd)} failed ({r.returncode}):\n{r.stderr}")
        os.replace(out + ".tmp", out)
    with open(out) as f:
        return json.load(f)["settings"][0]


def row(kind, n, name, st):
    paper = PAPER.get(kind, {}).get(n) if "scen" not in name else None
    failed = [r["name"] for r in st["results"] if not r["success"]]
    return {
        "setting": name, "kind": kind, "agents": n, "instances": st["instances"],
        "success_rate": st["success_rate"], "mean_episode_length": st["mean_episode_length"],
        "mean_makespan_lower_bound": st["mean_makespan_lower_bound"],
        "el_over_lb": st["mean_el_over_lower_bound"], "mean_sum_of_costs": st["mean_sum_of_costs"],
        "median_seconds": st["median_seconds"], "paper_el": paper,
        "paper_sr": 1.0 if paper is not None else None,
        "failures": failed,
        # Failures whose closest member leaves an agent walled in by parked ones (the engine's
        # diagnosis; None where the results come from an engine that predates it).
        "failures_walled_in": (sum(1 for r in st["results"] if not r["success"] and r["walled_in"] > 0)
                               if all("walled_in" in r for r in st["results"] if not r["success"]) else None),
    }


def markdown(rows) -> str:
    """The model card's table. EL/LB is mean EL over mean lower bound for ours and the paper's alike
    (the paper's EL against the lower bound of the instances we ran)."""
    out = ["| setting | inst | SR | EL | LB | EL/LB | paper EL | paper SR | paper EL/LB | median s |",
           "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        p = r["paper_el"]
        out.append(f"| {r['setting']} | {r['instances']} | {100 * r['success_rate']:.0f}% | "
                   f"{r['mean_episode_length']:.2f} | {r['mean_makespan_lower_bound']:.2f} | "
                   f"{r['mean_episode_length'] / r['mean_makespan_lower_bound']:.3f} | "
                   + (f"{p:.2f} | 100% | {p / r['mean_makespan_lower_bound']:.3f} | " if p else "– | – | – | ")
                   + f"{r['median_seconds']:.2f} |")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[1], formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--model", default=os.path.join(REPO, "models", "eph.models"),
                    help="an .onnx file, or a .models list run as one ensemble (default: the shipped list)")
    ap.add_argument("--limit", type=positive, help="first N instances per test-set setting (default all 100)")
    ap.add_argument("--only", help="comma-separated kinds: " + ", ".join(KINDS))
    ap.add_argument("--agents", type=counts, default=list(AGENTS), help="test-set agent counts ('' = none)")
    ap.add_argument("--scen-agents", type=counts, default=[128, 256],
                    help="agent counts on the MovingAI scen files ('' = none)")
    ap.add_argument("--scen-limit", type=positive, help="first N scen files per map")
    ap.add_argument("--threads", type=positive, default=2)
    ap.add_argument("--piece", type=positive, help="run each setting in pieces of N instances (bench --skip), merged")
    ap.add_argument("--resume", action="store_true",
                    help="reuse every saved run JSON made with the same model bytes instead of running it again")
    ap.add_argument("--engine", help="the eph-solve binary to run (default: cargo build --release)")
    ap.add_argument("--out", default="eval-results.json")
    args = ap.parse_args(argv)
    only = set(args.only.split(",")) if args.only else None
    if only and not only <= set(KINDS):
        ap.error(f"--only {args.only}: {', '.join(sorted(only - set(KINDS)))} is not a kind "
                 f"(the kinds: {', '.join(KINDS)})")
    if args.engine and not (os.path.isfile(args.engine) and os.access(args.engine, os.X_OK)):
        ap.error(f"--engine {args.engine}: not an executable file (give the path of an eph-solve binary)")
    sh = shared()
    try:
        stamp = model_stamp(args.model)
    except OSError as e:
        ap.error(f"--model {args.model}: cannot read {e.filename}: {e.strerror}")
    exe = engine(args.engine)
    rows = []
    for kind, n, name, extra, size in settings(sh, only, args.agents, args.scen_agents):
        stem = os.path.splitext(args.out)[0] + f".{name}"
        lim = args.scen_limit if "scen" in name else args.limit
        t0 = time.time()
        total = min(size, lim) if lim else size
        if total == 0:
            print(f"error: {name} has no instances", file=sys.stderr)
            return 1
        piece = args.piece or total
        # Each run's file names the model bytes and the instances it covers.
        st = merge([run_bench(exe, extra, args, f"{stem}.{stamp}.{a}-{min(a + piece, total)}.json", a,
                              min(piece, total - a), args.resume) for a in range(0, total, piece)])
        rows.append(row(kind, n, name, st))
        x = rows[-1]
        print(f"{name}: SR {100 * x['success_rate']:.0f}% EL {x['mean_episode_length']:.2f} "
              f"EL/LB {x['el_over_lb']:.3f} paper {x['paper_el']} ({time.time() - t0:.0f} s)", flush=True)
        with open(args.out, "w") as f:
            json.dump({"model": args.model, "rows": rows}, f, indent=1)
    print(markdown(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
