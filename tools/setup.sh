#!/bin/bash
# One source of truth for setting up multiscale on Debian 12 (bookworm) or 13 (trixie).
# Used by `make demo`, `make test`, the Dockerfile and CI. Idempotent: when everything is present it
# only checks (a few seconds).
#   1. Debian packages (dolfinx, petsc4py, mpi4py, h5py, meshio, matplotlib, liggghts, yade, OpenMPI),
#      installed with apt-get when missing (needs root);
#   2. .venv made with the system interpreter and --system-site-packages (dolfinx only imports
#      under /usr/bin/python3), and `pip install -e ".[test]"` into it when pyproject.toml changed.
set -euo pipefail
cd "$(dirname "$0")/.."

# Everything comes from Debian, including the build and test tools, so set-up needs no PyPI access.
PKGS="python3-dolfinx python3-petsc4py python3-mpi4py python3-h5py python3-meshio python3-matplotlib
python3-venv python3-pip python3-setuptools python3-wheel python3-pytest liggghts openmpi-bin make
yade python3-yade"

missing=""
for p in $PKGS; do
  st=$(dpkg-query -W -f='${Status}' "$p" 2>/dev/null || true)
  [[ "$st" == "install ok installed" ]] || missing="$missing $p"
done
if [[ -n "$missing" ]]; then
  echo "setup: installing Debian packages:$missing"
  if [[ $(id -u) -ne 0 ]] || ! command -v apt-get >/dev/null; then
    echo "setup: cannot install packages (needs root and apt-get). Run as root:" >&2
    echo "  apt-get update && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends$missing" >&2
    exit 1
  fi
  apt-get update -q
  # --no-install-recommends: without it liggghts pulls in ParaView and hundreds of packages.
  # yade + python3-yade: the second DEM engine (multiscale/yade: periodic cells that shear).
  DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends $missing
fi

if [[ ! -x .venv/bin/python ]]; then
  echo "setup: creating .venv (system interpreter, --system-site-packages)"
  /usr/bin/python3 -m venv --system-site-packages .venv
fi
stamp=.venv/.multiscale-installed
want=$(sha256sum pyproject.toml | cut -d' ' -f1)
if [[ ! -f $stamp ]] || [[ "$(cat $stamp)" != "$want" ]] || ! .venv/bin/python -c "import multiscale" 2>/dev/null; then
  echo "setup: pip install -e .[test] (offline: dependencies are the Debian packages above)"
  .venv/bin/python -m pip install -q --disable-pip-version-check --no-build-isolation --no-index -e ".[test]"
  echo "$want" > $stamp
fi
