#!/usr/bin/env bash
# The project's one test command (README "Quick start"; .ci/run calls exactly this): installs what
# the tests need and is missing, then runs every test of the workspace.
#   deploy/test.sh [extra cargo test arguments]
# Needs the Rust toolchain. The metrics end-to-end test runs a real Prometheus server: when no
# `prometheus` binary is on PATH (or at $PROMETHEUS), it is installed from Debian's packages
# (apt-get, as root or through sudo).
set -euo pipefail
cd "$(dirname "$0")/.."

have_prometheus() {
  [[ -n "${PROMETHEUS:-}" && -x "${PROMETHEUS}" ]] || command -v prometheus >/dev/null 2>&1
}

if ! have_prometheus; then
  sudo=""
  if [[ "$(id -u)" != 0 ]]; then
    command -v sudo >/dev/null 2>&1 || {
      echo "deploy/test.sh: prometheus is missing and neither root nor sudo is available to install it (apt-get install prometheus)" >&2
      exit 1
    }
    sudo="sudo"
  fi
  echo "deploy/test.sh: installing prometheus (Debian package) for the metrics end-to-end test" >&2
  export DEBIAN_FRONTEND=noninteractive
  $sudo apt-get install -y --no-install-recommends prometheus >/dev/null ||
    { $sudo apt-get update >/dev/null && $sudo apt-get install -y --no-install-recommends prometheus >/dev/null; }
  have_prometheus || { echo "deploy/test.sh: prometheus still not on PATH after apt-get" >&2; exit 1; }
fi
{ "${PROMETHEUS:-prometheus}" --version 2>&1 | head -n 1; } || true

cargo test --workspace "$@"
