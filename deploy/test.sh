#!/usr/bin/env bash
# The project's one test command (README "Quick start"; .ci/run calls exactly this): installs what
# the tests need and is missing, then runs every test of the workspace.
#   deploy/test.sh [extra cargo test arguments]
# Needs the Rust toolchain. The metrics end-to-end test runs a real Prometheus server: when no
# `prometheus` binary is on PATH (or at $PROMETHEUS), it is installed from Debian's packages
# (apt-get, as root or through sudo). The Kubernetes manifests' test runs deploy/k8s/validate.sh,
# which needs kubernetes-validate (PyPI): when it is neither on PATH nor at $KUBERNETES_VALIDATE,
# it is installed into a virtual environment in target/test-venv (needs python3 with venv and pip).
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

kubernetes_validate_version=1.37.0
test_venv=target/test-venv
if [[ -n "${KUBERNETES_VALIDATE:-}" ]]; then
  [[ -x "$KUBERNETES_VALIDATE" ]] || { echo "deploy/test.sh: KUBERNETES_VALIDATE=$KUBERNETES_VALIDATE is not an executable file" >&2; exit 1; }
elif command -v kubernetes-validate >/dev/null 2>&1; then
  KUBERNETES_VALIDATE="$(command -v kubernetes-validate)"
else
  if [[ "$("$test_venv/bin/kubernetes-validate" --version 2>/dev/null)" != "$kubernetes_validate_version" ]]; then
    command -v python3 >/dev/null 2>&1 || {
      echo "deploy/test.sh: kubernetes-validate is missing and python3 is not installed to install it (apt-get install python3 python3-venv)" >&2
      exit 1
    }
    echo "deploy/test.sh: installing kubernetes-validate $kubernetes_validate_version (PyPI) into $test_venv for the Kubernetes manifests' test" >&2
    rm -rf "$test_venv"
    python3 -m venv "$test_venv" >/dev/null || {
      rm -rf "$test_venv"
      echo "deploy/test.sh: python3 -m venv failed: install the venv module (apt-get install python3-venv)" >&2
      exit 1
    }
    "$test_venv/bin/python" -m pip install --quiet --disable-pip-version-check "kubernetes-validate==$kubernetes_validate_version" || {
      rm -rf "$test_venv"
      echo "deploy/test.sh: pip could not install kubernetes-validate==$kubernetes_validate_version into $test_venv" >&2
      exit 1
    }
  fi
  KUBERNETES_VALIDATE="$PWD/$test_venv/bin/kubernetes-validate"
fi
export KUBERNETES_VALIDATE
echo "kubernetes-validate $("$KUBERNETES_VALIDATE" --version 2>&1 | head -n 1)"

cargo test --workspace "$@"
