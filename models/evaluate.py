#!/usr/bin/env python3
"""Evaluate a model on the paper's test sets (and the thousand-agent scen files) with the benchmark
runner, and print the model card's table: ours next to the paper's, with the makespan lower bound.

    python models/evaluate.py [--model models/eph.models] [--limit N] [--only den312d,warehouse]
                              [--agents 4,8,16,32,64] [--scen-agents 128,256] [--scen-limit N]
                              [--out results.json]

Each setting is one `eph-solve bench` run (full ensemble, the preset the paper uses for the map
kind, each instance's own cap: 256 for den312d and 40x40, 512 for warehouse); results are saved as
they come, so an interrupted run keeps what it finished. Shared data: $EPH_SHARED, else ../shared.
"""

from __future__ import annotations

import argparse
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


def shared() -> str:
    d = os.environ.get("EPH_SHARED") or os.path.join(REPO, "..", "shared")
    if not os.path.isdir(os.path.join(d, "benchmarks", "eph-testsets")):
        raise SystemExit(f"error: shared data not found at {d}\n"
                         "fix: set EPH_SHARED to the folder holding benchmarks/eph-testsets and maps")
    return d


def engine() -> str:
    subprocess.run(["cargo", "build", "--release", "--bin", "eph-solve"],
                   cwd=REPO, check=True, capture_output=True)
    return os.path.join(REPO, "target", "release", "eph-solve")


def settings(sh: str, only, agents, scen_agents):
    ts = os.path.join(sh, "benchmarks", "eph-testsets")
    for kind in ("den312d", "warehouse", "40length"):
        if only and kind not in only:
            continue
        for n in agents:
            name = f"{kind}_{n}agents" + ("_0.3density" if kind == "40length" else "")
            yield kind, n, name, ["--instances", os.path.join(ts, name + ".json")]
    for kind, stem in (("den312d", "den312d-random-*.scen"), ("warehouse", "warehouse-10-20-10-2-1-random-*.scen")):
        if only and kind not in only:
            continue
        for n in scen_agents:
            yield kind, n, f"{kind}-scen_{n}agents", ["--scen-glob", os.path.join(sh, "maps", stem), "--agents", str(n)]


def row(kind, n, name, st):
    paper = PAPER.get(kind, {}).get(n) if "scen" not in name else None
    return {
        "setting": name, "kind": kind, "agents": n, "instances": st["instances"],
        "success_rate": st["success_rate"], "mean_episode_length": st["mean_episode_length"],
        "mean_makespan_lower_bound": st["mean_makespan_lower_bound"],
        "el_over_lb": st["mean_el_over_lower_bound"], "mean_sum_of_costs": st["mean_sum_of_costs"],
        "median_seconds": st["median_seconds"], "paper_el": paper,
        "paper_sr": 1.0 if paper is not None else None,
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
    ap.add_argument("--limit", type=int, help="first N instances per test-set setting (default all 100)")
    ap.add_argument("--only", help="comma-separated kinds: den312d, warehouse, 40length")
    ap.add_argument("--agents", default=",".join(map(str, AGENTS)), help="test-set agent counts ('' = none)")
    ap.add_argument("--scen-agents", default="128,256", help="agent counts on the MovingAI scen files ('' = none)")
    ap.add_argument("--scen-limit", type=int, help="first N scen files per map")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", default="eval-results.json")
    args = ap.parse_args(argv)
    sh = shared()
    exe = engine()
    only = set(args.only.split(",")) if args.only else None
    scen_agents = [int(x) for x in args.scen_agents.split(",") if x]
    rows = []
    agents = [int(x) for x in args.agents.split(",") if x]
    for kind, n, name, extra in settings(sh, only, agents, scen_agents):
        out = os.path.splitext(args.out)[0] + f".{name}.json"
        lim = args.scen_limit if "scen" in name else args.limit
        cmd = [exe, "bench", *extra, "--model", args.model, "--threads", str(args.threads), "--out", out]
        if lim:
            cmd += ["--limit", str(lim)]
        t0 = time.time()
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode != 0:
            print(f"error: {' '.join(cmd)} failed ({r.returncode}):\n{r.stderr}", file=sys.stderr)
            return 1
        with open(out) as f:
            st = json.load(f)["settings"][0]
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
