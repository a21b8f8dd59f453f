#!/usr/bin/env bash
# Installs Troupe under PREFIX (default ~/.local): the programs in PREFIX/bin and the files they
# read in PREFIX/share/troupe (models/, assets/, the example and the graph files, and a .venv with
# the ONNX Runtime library and the Rerun viewer). `troupe` then works from any folder:
#   tools/install.sh ~/.local
#   cd ~/photos && troupe run ~/.local/share/troupe/graph/graphs/image.toml --set 'source.paths=["me.png"]'
# Model paths resolve against the installation (troupe_schemas::home: $TROUPE_HOME, else the folder
# found from the executable); paths in a graph file against the graph file's folder; --set paths
# against the current folder.
set -euo pipefail
root=$(cd -- "$(dirname -- "${BASH_SOURCE[0]}")/.." && pwd)
prefix=${1:-$HOME/.local}
mkdir -p "$prefix"
prefix=$(cd -- "$prefix" && pwd)
cd "$root"
command -v cargo >/dev/null || { echo "cargo is missing: install Rust 1.95 or newer (https://rustup.rs)" >&2; exit 1; }
cargo build --release --workspace --bins --locked
share="$prefix/share/troupe"
mkdir -p "$prefix/bin" "$share/graph"
# every program of the workspace except the test stages
for exe in target/release/troupe target/release/troupe-*; do
    case "$exe" in *.d|*/troupe-test-*) continue ;; esac
    [ -f "$exe" ] && [ -x "$exe" ] && install -m 755 "$exe" "$prefix/bin/"
done
# the files, copied whole (a re-install replaces them)
for dir in models assets examples graph/graphs python; do
    rm -rf "${share:?}/$dir"
    cp -R "$dir" "$share/$dir"
done
tools/python-env.sh "$share"
echo "installed: $prefix/bin/troupe (home: $share)"
case ":$PATH:" in *":$prefix/bin:"*) ;; *) echo "add $prefix/bin to PATH to run \`troupe\` by name" ;; esac
