#!/usr/bin/env bash
# The Python package's tests: build hmdkit's CLI (the tests compare against it; the MCAP
# files it writes are read back with the mcap project's own protobuf reader), install
# ./python into a fresh virtual environment (maturin, the workspace's dev profile and target
# folder, so only the bindings compile after `cargo test`), and run pytest. PyPI must be
# reachable for maturin, numpy and pytest (cached by pip after the first run).
#
# Usage: tools/python-tests.sh [pytest arguments]
set -euo pipefail
cd "$(dirname "$0")/.."
target_dir=${CARGO_TARGET_DIR:-$PWD/target}
venv=$target_dir/python-venv
cargo build --quiet --bin hmdkit
rm -rf "$venv"
python3 -m venv "$venv"
"$venv/bin/pip" install --quiet --disable-pip-version-check pytest mcap mcap-protobuf-support
"$venv/bin/pip" install --quiet --disable-pip-version-check ./python
HMDKIT_BIN="$target_dir/debug/hmdkit" "$venv/bin/python" -m pytest -q -rs python/tests "$@"
