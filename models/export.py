#!/usr/bin/env python3
"""Export an EPH checkpoint (official state_dict layout) to the one-graph-per-step ONNX contract.

    python models/export.py --checkpoint CKPT.pth --out MODEL.onnx [--seed S] [--state-scale F]

1. loads the state_dict (torch.load, map_location=cpu, weights_only=True) and checks it strictly by
   name, shape and dtype (exit 2 with one message listing every problem);
2. builds the PyTorch oracle (eph_arch.EPHNet, a dense re-implementation of Network.step);
3. builds the ONNX graph (onnx_graph.build_model, written with onnx.helper);
4. checks ONNX Runtime (CPU, 1 thread, optimised and unoptimised) against the oracle on random
   inputs (verify.py); above 1e-4 or on any comm-flag / greedy-action disagreement: exit 1, no file;
5. writes the model (metadata_props included) and prints a summary.
The output is deterministic: the same checkpoint gives the same bytes. --state-scale F exports the
checkpoint with its state-value head (state.weight, state.bias) multiplied by F: the same network
with another conflict priority (models/README.md), recorded as eph.state_scale in the metadata.
See models/README.md for the contract.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import requires  # noqa: E402

requires.check(__file__)

import numpy as np  # noqa: E402

import eph_arch  # noqa: E402
import onnx_graph  # noqa: E402
import verify  # noqa: E402


def load_checked(path: str, heads: int = 4):
    """-> (state_dict of torch tensors, numpy copy, Dims, sha256). Raises eph_arch.CheckpointError."""
    sd = eph_arch.load_checkpoint(path)
    dims = eph_arch.infer_dims(sd, heads=heads)
    eph_arch.check_state_dict(sd, dims)
    sd_np = {k: v.detach().cpu().numpy().astype(np.float32, copy=True) for k, v in sd.items()}
    return sd, sd_np, dims, eph_arch.sha256_file(path)


def scale_state(sd, sd_np, factor: float):
    """Multiplies the state-value head by `factor` in both copies (float32, as training folds it)."""
    if factor == 1.0:
        return
    for k in ("state.weight", "state.bias"):
        sd_np[k] = sd_np[k] * np.float32(factor)
        sd[k] = sd[k] * factor


def metadata_for(dims, ckpt_path: str, ckpt_sha: str, state_scale: float = 1.0) -> dict:
    meta = {
        "eph.contract_version": str(onnx_graph.CONTRACT_VERSION),
        "eph.opset": str(onnx_graph.OPSET),
        "eph.hidden_size": str(dims.hidden),
        "eph.action_dim": str(dims.actions),
        "eph.obs_channels": str(dims.obs_channels),
        "eph.fov": str(dims.fov),
        "eph.comm_heads": str(dims.heads),
        "eph.message_dim": str(dims.msg),
        "eph.pass_order": "row-major over (observer i, other j), self pair (i,i) included at its place",
        "eph.pass_cell": f"{dims.fov}*(drow+{dims.radius})+(dcol+{dims.radius}), d=pos[j]-pos[i]",
        "eph.source_checkpoint": os.path.basename(ckpt_path),
        "eph.source_checkpoint_sha256": ckpt_sha,
        "eph.exporter": "models/export.py",
    }
    if state_scale != 1.0:  # absent at 1, so plain exports keep their bytes
        meta["eph.state_scale"] = repr(float(state_scale))
    return meta


def build_all(sd_np, dims, meta):
    model = onnx_graph.build_model(sd_np, dims, meta)
    forced = onnx_graph.build_model(sd_np, dims, meta, comm_from_input=True)
    return model.SerializeToString(), forced.SerializeToString(), model


def run_checks(net, sd_np, dims, model_bytes, forced_bytes, seed) -> bool:
    dev = verify.table_deviation(sd_np, net, dims, seed)
    print(f"position-table rewrite: max |dense - table| of message_key/value = {dev:.3g}")
    st = verify.verify(model_bytes, net, dims, seed=seed, forced_bytes=forced_bytes)
    print(f"ORT (CPU, 1 thread) vs PyTorch oracle: {st.line()}")
    print(f"  ({st.section_line()})")
    ok = not st.failures and st.dq <= verify.TOLERANCE and st.dh <= verify.TOLERANCE and dev <= verify.TOLERANCE
    natural = sum(e for k, (c, e, s) in st.sections.items() if k != "forced masks")
    if natural == 0:
        print("warning: no active communication edge arose from the network itself; the comm maths was "
              "checked through the forced-mask variant only")
    for f in st.failures[:20]:
        print(f"  FAIL {f}")
    if ok:
        print(f"verification passed (tolerance {verify.TOLERANCE}): max|dq|={st.dq:.3g} max|dh|={st.dh:.3g}, "
              f"comm flags and greedy actions agree")
    return ok


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[1], formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--checkpoint", required=True, help="state_dict .pth in the official EPH layout")
    ap.add_argument("--out", required=True, help="where to write the .onnx model")
    ap.add_argument("--seed", type=int, default=0, help="seed of the random verification inputs (default 0)")
    ap.add_argument("--heads", type=int, default=4, help="attention heads of the CommLayers (not stored "
                                                          "in checkpoints; the reference uses 4)")
    ap.add_argument("--state-scale", type=float, default=1.0, metavar="F",
                    help="multiply the state-value head by F (another conflict priority of the same network)")
    args = ap.parse_args(argv)
    # 0 is allowed: it zeroes the state head (priority 0, advantage only, which train.py's set
    # choice may pick as a variant).
    if not np.isfinite(args.state_scale):
        print(f"error: --state-scale {args.state_scale}: give a finite factor", file=sys.stderr)
        return 2

    import torch

    torch.set_num_threads(1)
    try:
        sd, sd_np, dims, sha = load_checked(args.checkpoint, args.heads)
    except eph_arch.CheckpointError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"checkpoint {args.checkpoint}: {len(sd)} tensors, "
          f"{sum(v.numel() for v in sd.values()):,} parameters, sha256 {sha}")
    print(f"sizes: {dims.as_dict()}")
    scale_state(sd, sd_np, args.state_scale)
    if args.state_scale != 1.0:
        print(f"state-value head scaled by {args.state_scale!r}")
    net = eph_arch.build_oracle(sd, dims)
    model_bytes, forced_bytes, model = build_all(sd_np, dims,
                                                 metadata_for(dims, args.checkpoint, sha, args.state_scale))
    if not run_checks(net, sd_np, dims, model_bytes, forced_bytes, args.seed):
        print("error: verification failed, nothing written", file=sys.stderr)
        return 1
    out = os.path.abspath(args.out)
    os.makedirs(os.path.dirname(out), exist_ok=True)
    tmp = out + ".tmp"
    with open(tmp, "wb") as f:
        f.write(model_bytes)
    os.replace(tmp, out)
    print(f"wrote {args.out}: {len(model_bytes):,} bytes, sha256 {hashlib.sha256(model_bytes).hexdigest()}, "
          f"opset {onnx_graph.OPSET}, {_count_nodes(model.graph)} nodes ({len(model.graph.node)} top-level), "
          f"{len(model.graph.initializer)} initializers")
    print("  inputs:  " + ", ".join(_sig(v) for v in model.graph.input))
    print("  outputs: " + ", ".join(_sig(v) for v in model.graph.output))
    return 0


def _count_nodes(graph) -> int:
    n = 0
    for node in graph.node:
        n += 1
        for a in node.attribute:
            if a.g is not None and a.g.node:
                n += _count_nodes(a.g)
    return n


def _sig(v) -> str:
    import onnx

    t = v.type.tensor_type
    dims = [d.dim_param or str(d.dim_value) for d in t.shape.dim]
    return f"{v.name} {onnx.helper.tensor_dtype_to_np_dtype(t.elem_type).name}[{','.join(dims)}]"


if __name__ == "__main__":
    sys.exit(main())
