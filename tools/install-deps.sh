#!/usr/bin/env bash
# Install the Debian 12 packages hmdkit builds against (OpenCV headers, libclang for the
# opencv crate's binding generator, HDF5 for events.h5) and the Python modules of the
# cross-check tests. With --tests, also what only the tests use (headless Chromium, which
# renders the HTML calibration report). Safe to run again: it installs only what is missing.
set -euo pipefail
PKGS="libopencv-dev clang libclang-dev pkg-config libhdf5-dev python3 python3-numpy python3-pil python3-h5py python3-venv python3-pip"
if [ "${1:-}" = "--tests" ]; then
  PKGS="$PKGS chromium"
fi
missing=""
for p in $PKGS; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing="$missing $p"
done
if [ -n "$missing" ]; then
  SUDO=""
  [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq $missing
fi
command -v cargo >/dev/null || { echo "cargo not found: install Rust (rustup) first" >&2; exit 1; }
rustup component list --installed 2>/dev/null | grep -q rustfmt || rustup component add rustfmt clippy 2>/dev/null || true
