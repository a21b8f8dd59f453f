#!/usr/bin/env bash
# Makes the project's Python environment `.venv` at the repository root (or in the folder given, as
# tools/install.sh does for an installation's home), with the runtime pieces Troupe needs from
# PyPI: the ONNX Runtime library that the stages load (onnxruntime), the Rerun viewer and CLI
# (rerun-sdk), the static ffmpeg executable that the source decodes videos with (imageio-ffmpeg),
# and for stages written in Python the iceoryx2 bindings and numpy with Troupe's own stage SDK,
# `troupe-stage` (python/; editable in the repository's own .venv, so edits there take effect).
# Idempotent: does nothing when all are already there at these versions.
set -euo pipefail
root=$(cd -- "$(dirname -- "${BASH_SOURCE[0]}")/.." && pwd)
cd "${1:-$root}"
want="onnxruntime==1.31.1 rerun-sdk==0.36.3 imageio-ffmpeg==0.8.2 iceoryx2==0.10.0 numpy==2.4.6"
if [ -x .venv/bin/python ] && .venv/bin/python - <<'PY' 2>/dev/null
import importlib.metadata as m
assert m.version("onnxruntime") == "1.31.1" and m.version("rerun-sdk") == "0.36.3"
assert m.version("imageio-ffmpeg") == "0.8.2"
assert m.version("iceoryx2") == "0.10.0" and m.version("numpy") == "2.4.6"
assert m.version("troupe-stage") == "0.1.0"
PY
then
    exit 0
fi
command -v python3 >/dev/null || { echo "python3 is missing: install Python 3.11 or newer" >&2; exit 1; }
echo "setting up .venv ($want troupe-stage)" >&2
[ -x .venv/bin/python ] || python3 -m venv .venv
.venv/bin/python -m pip install --quiet --disable-pip-version-check $want
if [ "$(pwd)" = "$root" ]; then
    .venv/bin/python -m pip install --quiet --disable-pip-version-check --no-deps -e "$root/python"
else
    .venv/bin/python -m pip install --quiet --disable-pip-version-check --no-deps "$root/python"
fi
