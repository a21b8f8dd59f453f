#!/usr/bin/env bash
# Set-up and the main job: installs what a fresh machine lacks, builds Troupe, and reconstructs the
# bundled example (examples/basketball1.png) with graph/graphs/image.toml into out/.
set -euo pipefail
root=$(cd -- "$(dirname -- "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
command -v cargo >/dev/null || { echo "cargo is missing: install Rust 1.95 or newer (https://rustup.rs)" >&2; exit 1; }
tools/python-env.sh
cargo build --release --workspace --bins
export ORT_DYLIB_PATH="${ORT_DYLIB_PATH:-$(tools/ort-dylib-path)}"
target/release/troupe run graph/graphs/image.toml --out out "$@"
echo
echo "Results: out/scenes/frame_*/ (scene.glb, scene.json, per-person OBJ/PLY/GLB)"
echo "Recording: .venv/bin/rerun out/rerun/*.rrd"
