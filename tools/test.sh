#!/usr/bin/env bash
# The README's test command (`make test`) after set-up: ruff, mypy, then pytest over tests/.
#   tools/test.sh [--lint-only] [pytest args...]
set -eo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
[ -f .tqd-env.sh ] || { echo "[test] run tools/setup.sh first (make test does)" >&2; exit 1; }
# shellcheck disable=SC1091
source .tqd-env.sh
PACKAGES=(src/tensegrity_common/tensegrity_common tensegrity_driver/tensegrity_driver mocap_bridge/mocap_bridge tensegrity_qd/tensegrity_qd
          src/tensegrity_sim/tensegrity_sim src/tensegrity_bringup/tensegrity_bringup
          src/tensegrity_live/tensegrity_live src/tensegrity_nav/tensegrity_nav)
LINT_ONLY=0
if [ "${1:-}" = "--lint-only" ]; then LINT_ONLY=1; shift; fi

echo "[test] ruff check"
ruff check .
echo "[test] mypy (strict) on ${#PACKAGES[@]} packages"
mypy "${PACKAGES[@]}"
[ "$LINT_ONLY" = 1 ] && exit 0

echo "[test] pytest"
set +e
python -m pytest tests -q -p no:cacheprovider --timeout=600 "$@"
rc=$?
set -e
if [ "$rc" = 5 ]; then echo "[test] pytest collected no tests: that is a failure" >&2; exit 1; fi
exit "$rc"
