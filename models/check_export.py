#!/usr/bin/env python3
"""Re-verify an existing EPH .onnx model against its checkpoint (for CI where torch is present).

    python models/check_export.py --checkpoint CKPT.pth --model MODEL.onnx [--seed S] [--rebuild] [--bench]
                                  [--state-scale F]

Checks: the contract's inputs/outputs (names, dtypes, ranks, fixed sizes), contract version and the
checkpoint sha256 in metadata_props, then ONNX Runtime (CPU, 1 thread) against the PyTorch oracle as
export.py does. --rebuild also re-exports in memory and requires identical bytes (catches a stale
model file or a non-deterministic exporter). --state-scale F checks a priority variant (export.py
--state-scale F of the same checkpoint); the model's eph.state_scale must say the same. --bench times one Run at N=64 (K~256) and N=4.
Exit 0 ok, 1 verification/contract failure, 2 checkpoint problem.
"""

from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import requires  # noqa: E402

requires.check(__file__)

import onnx  # noqa: E402
from onnx import TensorProto  # noqa: E402

import eph_arch  # noqa: E402
import export  # noqa: E402
import onnx_graph  # noqa: E402
import verify  # noqa: E402


def contract(dims):
    F, I, B = TensorProto.FLOAT, TensorProto.INT64, TensorProto.BOOL
    return (
        [("obs", F, ["N", dims.obs_channels, dims.fov, dims.fov]), ("last_act", F, ["N", dims.actions]),
         ("hidden", F, ["N", dims.hidden]), ("pass_agent", I, ["K"]), ("pass_other", I, ["K"]),
         ("pass_cell", I, ["K"]), ("self_pass", I, ["N"])],
        [("q", F, ["N", dims.actions]), ("hidden_out", F, ["N", dims.hidden]), ("comm", B, ["K"])],
    )


def check_interface(model, dims, sha) -> list:
    errs = []
    ins, outs = contract(dims)
    for kind, want, got in (("input", ins, model.graph.input), ("output", outs, model.graph.output)):
        got_sig = []
        for v in got:
            t = v.type.tensor_type
            got_sig.append((v.name, t.elem_type, [d.dim_param or d.dim_value for d in t.shape.dim]))
        if got_sig != want:
            errs.append(f"{kind}s differ from the contract:\n    got  {got_sig}\n    want {want}")
    md = {p.key: p.value for p in model.metadata_props}
    if md.get("eph.contract_version") != str(onnx_graph.CONTRACT_VERSION):
        errs.append(f"eph.contract_version is {md.get('eph.contract_version')!r}, expected "
                    f"{onnx_graph.CONTRACT_VERSION}")
    if md.get("eph.source_checkpoint_sha256") != sha:
        errs.append(f"model was exported from checkpoint sha256 {md.get('eph.source_checkpoint_sha256')}, "
                    f"not from this one ({sha})")
    if md.get("eph.hidden_size") != str(dims.hidden):
        errs.append(f"eph.hidden_size {md.get('eph.hidden_size')} != {dims.hidden}")
    if [o.version for o in model.opset_import if o.domain in ("", "ai.onnx")] != [onnx_graph.OPSET]:
        errs.append(f"opset is not {onnx_graph.OPSET}")
    return errs


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="re-verify an EPH .onnx against its checkpoint")
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--model", required=True)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--heads", type=int, default=4)
    ap.add_argument("--rebuild", action="store_true", help="require byte-identical re-export")
    ap.add_argument("--bench", action="store_true", help="time one Run (1 thread) at N=64 and N=4")
    ap.add_argument("--state-scale", type=float, default=1.0, metavar="F",
                    help="the model is export.py --state-scale F of the checkpoint")
    args = ap.parse_args(argv)

    import torch

    torch.set_num_threads(1)
    try:
        sd, sd_np, dims, sha = export.load_checked(args.checkpoint, args.heads)
    except eph_arch.CheckpointError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    model_bytes = open(args.model, "rb").read()
    model = onnx.load_from_string(model_bytes)
    onnx.checker.check_model(model, full_check=True)
    errs = check_interface(model, dims, sha)
    have = float({p.key: p.value for p in model.metadata_props}.get("eph.state_scale", "1.0"))
    if have != args.state_scale:
        errs.append(f"the model's eph.state_scale is {have!r}, not --state-scale {args.state_scale!r}")
    for e in errs:
        print(f"FAIL {e}")
    if errs:
        print("check FAILED (interface / metadata; ORT was not compared)")
        return 1
    export.scale_state(sd, sd_np, args.state_scale)
    net = eph_arch.build_oracle(sd, dims)
    meta = export.metadata_for(dims, args.checkpoint, sha, args.state_scale)
    meta["eph.source_checkpoint"] = {p.key: p.value for p in model.metadata_props}.get(
        "eph.source_checkpoint", meta["eph.source_checkpoint"])
    rebuilt, forced, _ = export.build_all(sd_np, dims, meta)
    if args.rebuild:
        if rebuilt == model_bytes:
            print("rebuild: byte-identical")
        else:
            errs.append("rebuild differs from the model file")
            print("FAIL rebuild: a fresh export of this checkpoint gives different bytes")
    ok = export.run_checks(net, sd_np, dims, model_bytes, forced, args.seed) and not errs
    if args.bench:
        for n, ppa in ((64, 4.0), (4, 1.0), (4, 2.0), (4, 4.0), (1, 1.0)):
            for label, med, mn, k, edges in verify.bench(model_bytes, dims, n, ppa):
                print(f"bench: N={n} K={k} {label} ({edges} active edges): median {med:.2f} ms, "
                      f"min {mn:.2f} ms per Run (ORT CPU, 1 thread)")
    print("check " + ("passed" if ok else "FAILED"))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
