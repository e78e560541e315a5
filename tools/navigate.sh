#!/usr/bin/env bash
# `make navigate` after set-up: navigation with a repertoire on the simulated lab (flags: README).
set -eo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
# shellcheck disable=SC1091
source .tqd-env.sh
exec "$ROOT/install/tensegrity_bringup/lib/tensegrity_bringup/navigate" "$@"
