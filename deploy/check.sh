#!/usr/bin/env bash
# Checks deploy/ with the tools an operator would run, installed fresh from the package
# registries (nothing cached between runs):
#   - checkov on the Dockerfile and the Kubernetes manifests: no failed check (the skipped ones
#     carry their reason in deploy/k8s as `checkov.io/skip` annotations);
#   - kubernetes-validate --strict on deploy/k8s and deploy/k8s/replicas;
#   - systemd-analyze security on deploy/clearance.service: exposure at most 2.0.
# A tool that cannot be installed (no registry reachable, no apt) is skipped with the reason
# printed; a tool that runs and finds a problem fails the script.
#
# Usage: deploy/check.sh            (from anywhere; CLEARANCE_DEPLOY_CHECK_VENV=DIR reuses a
#                                    virtual environment that has both tools)
set -uo pipefail
cd "$(dirname "$0")/.."

failed=0
skipped=()
started=$(date +%s)

skip() {
  echo "SKIPPED: $1" >&2
  skipped+=("$1")
}

fail() {
  echo "FAILED: $1" >&2
  failed=1
}

# --- checkov and kubernetes-validate, in a fresh virtual environment -----------------------
venv=${CLEARANCE_DEPLOY_CHECK_VENV:-}
cleanup=""
if [[ -z "$venv" ]]; then
  work=$(mktemp -d /tmp/clearance-deploy-check.XXXXXX)
  cleanup=$work
  venv=$work/venv
  if ! python3 -m venv "$venv" >/dev/null 2>&1; then
    skip "python3 -m venv failed: checkov and kubernetes-validate not run"
    venv=""
  else
    t0=$(date +%s)
    if "$venv/bin/pip" install --quiet --disable-pip-version-check --no-cache-dir \
        checkov kubernetes-validate >"$work/pip.log" 2>&1; then
      echo "deploy check: installed checkov and kubernetes-validate in $(( $(date +%s) - t0 )) s" >&2
    else
      tail -5 "$work/pip.log" >&2
      skip "pip could not install checkov and kubernetes-validate"
      venv=""
    fi
  fi
fi

if [[ -n "$venv" ]]; then
  echo "== checkov (dockerfile, kubernetes) on deploy/" >&2
  if ! "$venv/bin/checkov" --directory deploy --framework dockerfile kubernetes \
      --compact --quiet --skip-download --output cli; then
    fail "checkov found failed checks in deploy/"
  fi
  echo "== kubernetes-validate --strict deploy/k8s/*.yaml deploy/k8s/replicas/*.yaml" >&2
  if ! "$venv/bin/kubernetes-validate" --strict deploy/k8s/*.yaml deploy/k8s/replicas/*.yaml; then
    fail "kubernetes-validate --strict refused deploy/k8s"
  fi
fi
[[ -n "$cleanup" ]] && rm -rf "$cleanup"

# --- systemd-analyze security ---------------------------------------------------------------
if ! command -v systemd-analyze >/dev/null 2>&1 && command -v apt-get >/dev/null 2>&1 \
    && [[ $(id -u) -eq 0 ]]; then
  echo "installing systemd (Debian package) for systemd-analyze..." >&2
  apt-get update -qq >/dev/null 2>&1 || true
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends systemd \
    >/dev/null 2>&1 || true
fi
if command -v systemd-analyze >/dev/null 2>&1; then
  echo "== systemd-analyze security --offline=yes deploy/clearance.service" >&2
  report=$(systemd-analyze security --offline=yes deploy/clearance.service 2>&1)
  status=$?
  exposure=$(printf '%s\n' "$report" | sed -n 's/.*Overall exposure level for clearance.service: \([0-9.]*\).*/\1/p')
  if [[ $status -ne 0 || -z "$exposure" ]]; then
    printf '%s\n' "$report" | tail -20 >&2
    fail "systemd-analyze security did not rate the unit"
  else
    printf '%s\n' "$report" | grep '✗' >&2 || true
    echo "systemd-analyze security: exposure $exposure (limit 2.0)" >&2
    if ! awk -v e="$exposure" 'BEGIN { exit !(e <= 2.0) }'; then
      fail "the unit's exposure $exposure is above 2.0"
    fi
  fi
else
  skip "systemd-analyze is not installed and could not be installed"
fi

echo "deploy check: $(( $(date +%s) - started )) s" >&2
if [[ $failed -ne 0 ]]; then
  exit 1
fi
if [[ ${#skipped[@]} -gt 0 ]]; then
  echo "deploy check passed with ${#skipped[@]} tool(s) skipped" >&2
else
  echo "deploy check passed: checkov, kubernetes-validate --strict, systemd-analyze security" >&2
fi
