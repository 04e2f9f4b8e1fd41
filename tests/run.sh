#!/usr/bin/env bash
# The whole test suite on a machine with only python3: bootstraps .venv (with the test extra) like ./mpirun.sh,
# lints, then runs pytest. Extra arguments go to pytest.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
# shellcheck source=../mpirun.sh
source "$root/mpirun.sh"
py="$(a3c_python test)"
cd "$root"
"$py" -m ruff check a3c envs tests
exec "$py" -m pytest "$@"
