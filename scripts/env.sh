# Copyright 2026 kite_mpc developers
# SPDX-License-Identifier: Apache-2.0
#
# Source this file (bash). It creates the pinned venv once (.venv, reused while
# requirements.txt is unchanged), builds kite_mpc with a plain `colcon build` into
# install/ exactly as a ROS user (or a binary release) would, and sources
# install/setup.bash. The tests run against that copy, never against the sources.
#   KITE_MPC_VENV   venv folder (default: <repo>/.venv)
#   KITE_MPC_SKIP_BUILD=1   reuse the existing install/ without rebuilding
#   KITE_MPC_SYMLINK=1      developer shell: build with --symlink-install into
#                           install-dev/ instead (edits take effect without a rebuild)

KITE_MPC_ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
KITE_MPC_VENV="${KITE_MPC_VENV:-$KITE_MPC_ROOT/.venv}"
_req="$KITE_MPC_ROOT/requirements.txt"
_stamp="$KITE_MPC_VENV/.kite_mpc_requirements.sha256"
_want="$(sha256sum "$_req" | cut -d' ' -f1)"

if [ ! -x "$KITE_MPC_VENV/bin/python" ] || [ "$(cat "$_stamp" 2>/dev/null)" != "$_want" ]; then
    echo "[kite_mpc] creating venv $KITE_MPC_VENV (pinned: requirements.txt)" >&2
    python3.11 -m venv "$KITE_MPC_VENV" 2>/dev/null || python3 -m venv "$KITE_MPC_VENV" || return 1
    _log="$KITE_MPC_VENV/pip-install.log"
    { "$KITE_MPC_VENV/bin/python" -m pip install --upgrade "pip<26" &&
      "$KITE_MPC_VENV/bin/python" -m pip install -r "$_req"; } >"$_log" 2>&1 || {
        echo "[kite_mpc] pip install failed, see $_log:" >&2; tail -n 20 "$_log" >&2; return 1; }
    echo "$_want" > "$_stamp"
fi

# The venv is an ament prefix (the ROS wheels install share/ament_index there).
export VIRTUAL_ENV="$KITE_MPC_VENV"
export PATH="$KITE_MPC_VENV/bin:$PATH"
case ":${AMENT_PREFIX_PATH:-}:" in
    *":$KITE_MPC_VENV:"*) ;;
    *) export AMENT_PREFIX_PATH="$KITE_MPC_VENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}" ;;
esac
# One BLAS thread: the second core belongs to the other ROS process / the solver.
export OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1
export MPLBACKEND=Agg
export PYTHONDONTWRITEBYTECODE=1

if [ "${KITE_MPC_SYMLINK:-0}" = "1" ]; then
    _kite_mpc_install=install-dev _kite_mpc_build=build-dev _kite_mpc_how=--symlink-install
else
    _kite_mpc_install=install _kite_mpc_build=build _kite_mpc_how=
fi
if [ "${KITE_MPC_SKIP_BUILD:-0}" != "1" ] || \
        [ ! -f "$KITE_MPC_ROOT/$_kite_mpc_install/setup.bash" ]; then
    mkdir -p "$KITE_MPC_ROOT/log"
    # a symlink build leaves links in build/ that a plain build would follow: start clean
    if [ -z "$_kite_mpc_how" ] && [ -L "$KITE_MPC_ROOT/build/kite_mpc/kite_mpc" ]; then
        rm -rf "$KITE_MPC_ROOT/build/kite_mpc" "$KITE_MPC_ROOT/install/kite_mpc"
    fi
    (cd "$KITE_MPC_ROOT" && colcon build $_kite_mpc_how --build-base "$_kite_mpc_build" \
        --install-base "$_kite_mpc_install" --event-handlers console_cohesion- summary- \
        >"$KITE_MPC_ROOT/log/colcon-build.txt" 2>&1) || {
        echo "[kite_mpc] colcon build failed:" >&2
        tail -n 40 "$KITE_MPC_ROOT/log/colcon-build.txt" >&2
        return 1
    }
fi
# shellcheck disable=SC1091
_kite_mpc_u=$([[ $- == *u* ]] && echo 1); set +u
. "$KITE_MPC_ROOT/$_kite_mpc_install/setup.bash"
[ -n "$_kite_mpc_u" ] && set -u; unset _kite_mpc_u _kite_mpc_install _kite_mpc_build _kite_mpc_how
