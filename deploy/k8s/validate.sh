#!/usr/bin/env bash
# Validates deploy/k8s offline, no cluster needed: every manifest against the Kubernetes API's
# schemas in strict mode (unknown fields are errors), with the PyPI package kubernetes-validate;
# that kustomization.yaml lists every manifest of the folder and nothing else; when kubectl is
# installed, that the kustomization builds (and its output validates too); when promtool is
# installed, the Prometheus config in configmap-prometheus.yaml.
#   deploy/k8s/validate.sh
# Prints one line per check, exits 1 if any failed. The validator is $KUBERNETES_VALIDATE, else
# kubernetes-validate on PATH, else the one in target/test-venv (deploy/test.sh installs it there).
# KUBERNETES_VERSION picks the API version to validate against (default 1.35.0).
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
root="$(cd "$here/../.." && pwd)"
version="${KUBERNETES_VERSION:-1.35.0}"

find_validator() {
  if [[ -n "${KUBERNETES_VALIDATE:-}" ]]; then
    [[ -x "$KUBERNETES_VALIDATE" ]] || {
      echo "validate.sh: KUBERNETES_VALIDATE=$KUBERNETES_VALIDATE is not an executable file" >&2
      return 1
    }
    echo "$KUBERNETES_VALIDATE"
  elif command -v kubernetes-validate >/dev/null 2>&1; then
    command -v kubernetes-validate
  elif [[ -x "$root/target/test-venv/bin/kubernetes-validate" ]]; then
    echo "$root/target/test-venv/bin/kubernetes-validate"
  else
    echo "validate.sh: kubernetes-validate not found (not in \$KUBERNETES_VALIDATE, on PATH or in" \
      "target/test-venv); install it with: pip install kubernetes-validate, or run deploy/test.sh" >&2
    return 1
  fi
}
validator="$(find_validator)"

failed=0
fail() {
  echo "FAIL $*"
  failed=$((failed + 1))
}
# The validator's lines on one line, without the level and the file's path.
oneline() {
  sed -e 's/^\(INFO\|WARN\|ERROR\) [^ ]* //' <<<"$1" | paste -sd ';' - | sed 's/;/; /g'
}
rendered="" prometheus_yml=""
trap 'rm -f "$rendered" "$prometheus_yml"' EXIT

# The manifests: every YAML file of the folder but kustomization.yaml.
manifests=()
for path in "$here"/*.yaml; do
  name="$(basename "$path")"
  [[ "$name" == kustomization.yaml ]] || manifests+=("$name")
done

echo "== schemas (kubernetes-validate --strict, Kubernetes $version)"
for name in "${manifests[@]}"; do
  if output="$("$validator" --strict -k "$version" "$here/$name" 2>&1)"; then
    echo "ok   $name: $(oneline "$output")"
  else
    fail "$name: $(oneline "$output")"
  fi
done

echo "== kustomization.yaml resources"
failed_before=$failed
# The entries of its top-level `resources:` list, one `  - file` a line.
listed="$(awk '/^resources:/ { on = 1; next } on && /^[^ #]/ { on = 0 } on && /^ *- / { sub(/^ *- */, ""); sub(/ *#.*/, ""); print }' \
  "$here/kustomization.yaml")"
for name in "${manifests[@]}"; do
  grep -qxF "$name" <<<"$listed" || fail "kustomization.yaml does not list $name"
done
while IFS= read -r entry; do
  [[ -z "$entry" ]] && continue
  [[ -f "$here/$entry" && "$entry" != kustomization.yaml ]] || fail "kustomization.yaml lists $entry, which is no manifest of deploy/k8s"
done <<<"$listed"
[[ "$failed" != "$failed_before" ]] || echo "ok   kustomization.yaml lists exactly the ${#manifests[@]} manifests"

echo "== kustomize build"
if command -v kubectl >/dev/null 2>&1; then
  rendered="$(mktemp)"
  if kubectl kustomize "$here" >"$rendered" 2>&1; then
    objects="$(grep -c '^kind:' "$rendered" || true)"
    if output="$("$validator" --strict -k "$version" "$rendered" 2>&1)"; then
      echo "ok   kubectl kustomize: $objects objects, all valid"
    else
      fail "kubectl kustomize output: $(oneline "$output")"
    fi
  else
    fail "kubectl kustomize: $(tr '\n' ' ' <"$rendered")"
  fi
else
  echo "skip kubectl is not installed"
fi

echo "== Prometheus config (configmap-prometheus.yaml)"
if command -v promtool >/dev/null 2>&1; then
  prometheus_yml="$(mktemp --suffix=.yml)"
  # The block scalar under `prometheus.yml: |`, its 4-space indent removed.
  awk '/^  prometheus\.yml: \|$/ { on = 1; next }
       on && /^    / { sub(/^    /, ""); print; next }
       on && /^$/ { print; next }
       on { exit }' "$here/configmap-prometheus.yaml" >"$prometheus_yml"
  if output="$(promtool check config "$prometheus_yml" 2>&1)"; then
    echo "ok   promtool check config"
  elif grep -q "field kubernetes_sd_configs not found" <<<"$output"; then
    echo "skip this promtool is built without Kubernetes service discovery (Debian's is)"
  else
    fail "promtool check config: $(oneline "$output")"
  fi
else
  echo "skip promtool is not installed"
fi

if [[ "$failed" != 0 ]]; then
  echo "validate.sh: $failed check(s) FAILED" >&2
  exit 1
fi
echo "validate.sh: all checks passed"
