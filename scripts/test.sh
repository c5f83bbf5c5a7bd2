#!/usr/bin/env bash
# Copyright 2026 kite_mpc developers
# SPDX-License-Identifier: Apache-2.0
#
# Run the whole test suite: creates/reuses the venv, builds kite_mpc with colcon into
# install/, then runs pytest against the installed package. Extra arguments go to pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
# shellcheck source=scripts/env.sh
. scripts/env.sh
# The venv's pytest script (not `python -m pytest`): kite_mpc is imported from install/.
# -rR: the summary names every rerun integration test (see test/conftest.py).
# Two pytest-xdist workers, each with its own ROS_DOMAIN_ID: one runs the tests judged on
# real time one after the other, the other the core tests by file beside it (conftest.py's
# groups). KITE_MPC_TEST_WORKERS=0 runs the suite in one process.
exec pytest -p no:cacheprovider -rR -n "${KITE_MPC_TEST_WORKERS:-2}" --dist loadgroup "$@"
