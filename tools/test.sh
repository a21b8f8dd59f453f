#!/usr/bin/env bash
# The test suite: formatting and lint checks, then unit tests of every crate and end-to-end tests that
# run real graphs of real stage processes over real shared memory, on real model files and images.
# One build (the dev profile, dependencies optimised), then the tests.
set -euo pipefail
root=$(cd -- "$(dirname -- "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
tools/python-env.sh
export ORT_DYLIB_PATH="${ORT_DYLIB_PATH:-$(tools/ort-dylib-path)}"
# the habits first: formatting, and clippy with every warning an error (lints: Cargo.toml, clippy.toml)
cargo fmt --all --check
cargo clippy --workspace --all-targets --locked -- -D warnings
# the end-to-end tests start the stage binaries, so build all of them first
cargo build --workspace --bins --locked
cargo test --workspace --locked "$@"
