#!/usr/bin/env bash
# Submit a sweep to a running Ray cluster as a Ray job (see cluster/README.md).
#
#   bash cluster/submit.sh                                   # the quick K sweep
#   bash cluster/submit.sh configs/sweeps/other.yaml         # another sweep config
#   bash cluster/submit.sh -- rrt-ray run configs/x.yaml     # any entrypoint after --
#
# Environment:
#   RAY_ADDRESS      job server (dashboard) address; default http://127.0.0.1:8265,
#                    i.e. a local head, or a remote one reached through
#                    `ray dashboard <cluster yaml>` / an SSH tunnel / kubectl port-forward.
#   RUNTIME_ENV      runtime env YAML; default cluster/runtime_env.yaml.
#   SUBMIT_OPTS      extra `ray job submit` options, e.g. "--no-wait --submission-id my-run".
#   RAY_AUTH_TOKEN / RAY_AUTH_TOKEN_PATH / ~/.ray/auth_token: the cluster's token, when it
#                    runs with token authentication (read by the ray CLI itself).
#
# Run it from anywhere: it changes to the repository root, which becomes the job's
# working_dir (uploaded minus the runtime env's excludes).
set -euo pipefail

cd "$(dirname "${BASH_SOURCE[0]}")/.."

address="${RAY_ADDRESS:-http://127.0.0.1:8265}"
runtime_env="${RUNTIME_ENV:-cluster/runtime_env.yaml}"
read -r -a submit_opts <<< "${SUBMIT_OPTS:-}"

if [[ $# -eq 0 ]]; then
  entrypoint=(rrt-ray sweep configs/sweeps/quick_k.yaml)
elif [[ "$1" == "--" ]]; then
  shift
  entrypoint=("$@")
else
  entrypoint=(rrt-ray sweep "$@")
fi

if [[ ${#entrypoint[@]} -eq 0 ]]; then
  echo "submit.sh: empty entrypoint after --" >&2
  exit 2
fi

# ${a[@]+"${a[@]}"}: an empty array under `set -u` on bash < 4.4 (macOS) too.
# Without --no-wait, `ray job submit` follows the job's logs and exits 1 if it fails.
# Reattach later with: ray job logs -f <submission id> --address "$address"
exec ray job submit \
  --address "$address" \
  --working-dir . \
  --runtime-env "$runtime_env" \
  ${submit_opts[@]+"${submit_opts[@]}"} \
  -- "${entrypoint[@]}"
