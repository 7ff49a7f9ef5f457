"""The Python packages the training and export scripts need, checked before they are imported, so
that a machine without them gets one line saying what to install instead of a traceback.
(`evaluate.py` needs none of them: it only runs `eph-solve`.)"""

from __future__ import annotations

import importlib.util
import os
import sys

PACKAGES = ("numpy", "torch", "onnx", "onnxruntime")
# The same command as models/README.md, "Install and run" (torch: ~5 GB with its CUDA wheels; it
# runs on CPU).
INSTALL = "python3 -m pip install torch onnx onnxruntime==1.31.1 numpy"


def check(script: str) -> None:
    """Exits with status 2 and the install command if any of PACKAGES cannot be imported."""
    missing = [p for p in PACKAGES if importlib.util.find_spec(p) is None]
    if missing:
        print(f"error: {os.path.basename(script)} needs the Python package(s) {', '.join(missing)}, "
              f"which {sys.executable} cannot import\n"
              f"fix: {INSTALL} (or run it with a Python that has them, e.g. a venv)", file=sys.stderr)
        sys.exit(2)
