"""What the training scripts in tools/ share: running in their pinned venv, and storing an ONNX
file's weights as float16."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path


def ensure_venv(venv: Path, requirements: Path) -> None:
    """Re-runs the calling script in `venv`, made from the pinned `requirements` if missing."""
    if Path(sys.prefix).resolve() == venv.resolve():
        return
    if not (venv / "bin" / "python").exists():
        print(f"+ python3 -m venv {venv}", flush=True)
        subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
        subprocess.run([str(venv / "bin" / "python"), "-m", "pip", "install", "--quiet",
                        "--disable-pip-version-check", "-r", str(requirements)], check=True)
    os.execv(str(venv / "bin" / "python"), [str(venv / "bin" / "python"), *sys.argv])


def float16_weights(path: Path) -> None:
    """Stores the float initializers of `path` (256 values or more) as float16, each turned back
    into float32 by a Cast node at the start of the graph."""
    import numpy as np
    import onnx
    from onnx import helper, numpy_helper

    m = onnx.load(str(path))
    g = m.graph
    casts = []
    for init in list(g.initializer):
        if init.data_type == onnx.TensorProto.FLOAT and int(np.prod(init.dims)) >= 256:
            half = numpy_helper.from_array(numpy_helper.to_array(init).astype(np.float16),
                                           init.name + "_f16")
            g.initializer.remove(init)
            g.initializer.append(half)
            casts.append(helper.make_node("Cast", [half.name], [init.name], to=onnx.TensorProto.FLOAT))
    nodes = casts + list(g.node)
    del g.node[:]
    g.node.extend(nodes)
    onnx.checker.check_model(m)
    tmp = path.with_suffix(".onnx.tmp")
    onnx.save(m, str(tmp))
    os.replace(tmp, path)
