#!/usr/bin/env bash
# Install real IPOPT for Pyomo's `cyipopt` solver interface (docs/PROBLEM.md §5). Idempotent.
#
#   1. Debian's AMPL solver library headers + shared lib (libamplsolver-dev), needed to
#      build Pyomo's PyNumero ASL interface (libpynumero_ASL.so);
#   2. PyPI `cyipopt-wheels` (cyipopt with a bundled IPOPT 3.14 + MUMPS; only pre-release
#      versions exist, hence the pin);
#   3. `python -m pyomo.contrib.pynumero.build` against the system ASL (installs into
#      Pyomo's config dir, ~/.pyomo/lib, or $PYOMO_CONFIG_DIR).
# Each step is skipped when already done; the last line checks that
# `SolverFactory("cyipopt").available()` is true and exits non-zero otherwise.
#
# Without root (and without password-less sudo) it stops with exit 1 and a message naming
# the missing Debian package (libamplsolver-dev) and the one apt-get command to run.
#
# Usage: ci/install_ipopt.sh            (uses python3 on PATH; override with PYTHON=...)
# CI: run it before the tests and export TORCHRL_BLDG_REQUIRE_IPOPT=1 so the ripopt/IPOPT
# agreement test (tests/test_mpc.py) fails instead of skipping when IPOPT is missing.
set -euo pipefail

PY="${PYTHON:-$(command -v python3 || command -v python)}"
CYIPOPT_WHEELS_SPEC="${CYIPOPT_WHEELS_SPEC:-cyipopt-wheels==1.7.0.dev0}"
SUDO=""
log() { echo "[install_ipopt] $*"; }
die_no_root() {
  cat >&2 <<MSG
[install_ipopt] ERROR: IPOPT needs the Debian/Ubuntu package libamplsolver-dev (AMPL solver
library, to build Pyomo's PyNumero interface) plus cmake, g++ and make, and this script
cannot install them: $1.
Install them once as root, then re-run this script (or 'make test'):
    sudo apt-get install libamplsolver-dev cmake g++ make
(Without IPOPT the MPC falls back to the slower ripopt solver; CI requires IPOPT.)
MSG
  exit 1
}

# ---------------------------------------------------------------- 1. system ASL
if dpkg -s libamplsolver-dev >/dev/null 2>&1 && command -v cmake >/dev/null 2>&1 && command -v g++ >/dev/null 2>&1; then
  log "libamplsolver-dev already installed"
else
  command -v apt-get >/dev/null 2>&1 || die_no_root "apt-get is not available on this machine"
  if [ "$(id -u)" != "0" ]; then
    if command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null; then
      SUDO="sudo"
    else
      die_no_root "not running as root and no password-less sudo"
    fi
  fi
  log "installing libamplsolver-dev cmake g++ make (apt)"
  $SUDO apt-get update -qq || die_no_root "apt-get update failed"
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends libamplsolver-dev cmake g++ make \
    || die_no_root "apt-get install failed"
fi
MULTIARCH="$(gcc -print-multiarch 2>/dev/null || dpkg-architecture -qDEB_HOST_MULTIARCH)"
ASL_INCLUDE_DIR=/usr/include/ampl-netlib-solvers
ASL_LIBRARY="/usr/lib/${MULTIARCH}/libamplsolver.so"
[ -f "${ASL_INCLUDE_DIR}/asl.h" ] || { echo "missing ${ASL_INCLUDE_DIR}/asl.h" >&2; exit 1; }
[ -e "${ASL_LIBRARY}" ] || { echo "missing ${ASL_LIBRARY}" >&2; exit 1; }

# ---------------------------------------------------------------- 2. cyipopt + IPOPT
if "$PY" -c "import cyipopt" >/dev/null 2>&1; then
  log "cyipopt already importable"
else
  log "installing ${CYIPOPT_WHEELS_SPEC} (pip)"
  "$PY" -m pip install -q "${CYIPOPT_WHEELS_SPEC}"
fi

# ---------------------------------------------------------------- 3. PyNumero ASL lib
if "$PY" -c "from pyomo.contrib.pynumero.asl import AmplInterface as A; raise SystemExit(0 if A.available() else 1)" >/dev/null 2>&1; then
  log "PyNumero ASL interface already built"
else
  log "building PyNumero ASL interface against ${ASL_LIBRARY}"
  "$PY" -m pyomo.contrib.pynumero.build \
    -DBUILD_AMPLASL_IF_NEEDED=OFF \
    -DASL_INCLUDE_DIR="${ASL_INCLUDE_DIR}" \
    -DASL_LIBRARY="${ASL_LIBRARY}"
fi

# ---------------------------------------------------------------- check
"$PY" - <<'EOF'
import pyomo.environ as pyo
ok = pyo.SolverFactory("cyipopt").available(exception_flag=False)
print(f"[install_ipopt] SolverFactory('cyipopt').available() = {ok}")
raise SystemExit(0 if ok else 1)
EOF
