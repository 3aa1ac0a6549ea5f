#!/usr/bin/env bash
# Installs the libtorch that the trainer's `tch` 0.26 links against: torch==2.13.0 from PyPI in a
# virtual environment kept OUTSIDE the checkout, so fresh clones and CI reuse it.
#
#   scripts/setup-torch.sh            # install (or verify) and print the variables to export
#   eval "$(scripts/setup-torch.sh --env)"   # install if needed, then export them in this shell
#
# Location: ${COP_TORCH_VENV:-${COP_CACHE:-$HOME/.cache/cop-toolkit}/torch-venv}.
# Idempotent: a venv that already holds the right torch version is left as it is.
set -euo pipefail

TORCH_VERSION=2.13.0 # torch-sys 0.26's build script checks exactly this version
CACHE="${COP_CACHE:-$HOME/.cache/cop-toolkit}"
VENV="${COP_TORCH_VENV:-$CACHE/torch-venv}"
PYTHON="${COP_PYTHON:-python3}"

mode=print
case "${1:-}" in
--env) mode=env ;;
"") ;;
-h | --help)
  sed -n '2,9p' "$0" | sed 's/^# \{0,1\}//'
  exit 0
  ;;
*)
  echo "setup-torch.sh: unknown option '$1' (use --env or --help)" >&2
  exit 2
  ;;
esac

log() { echo "setup-torch: $*" >&2; }

installed_version() {
  [ -x "$VENV/bin/python" ] || return 1
  "$VENV/bin/python" -c 'import torch; print(torch.__version__.split("+")[0])' 2>/dev/null
}

have="$(installed_version || true)"
if [ "$have" = "$TORCH_VERSION" ]; then
  log "torch $TORCH_VERSION already in $VENV"
else
  start=$(date +%s)
  if [ ! -x "$VENV/bin/python" ]; then
    log "creating venv $VENV"
    mkdir -p "$(dirname "$VENV")"
    "$PYTHON" -m venv "$VENV"
  elif [ -n "$have" ]; then
    log "venv has torch $have, replacing it with $TORCH_VERSION"
  fi
  log "installing torch==$TORCH_VERSION (a ~4.7 GB CUDA wheel: PyPI has no CPU-only Linux wheel)"
  "$VENV/bin/python" -m pip install --disable-pip-version-check -q "torch==$TORCH_VERSION" >&2
  have="$(installed_version || true)"
  if [ "$have" != "$TORCH_VERSION" ]; then
    log "install failed: venv reports torch '${have:-none}'"
    exit 1
  fi
  log "installed torch $TORCH_VERSION in $(($(date +%s) - start)) s"
fi

TORCH_LIB="$("$VENV/bin/python" -c 'import os, torch; print(os.path.join(os.path.dirname(torch.__file__), "lib"))' 2>/dev/null)"
if [ "$mode" = print ]; then
  log "export these before building or running the trainer (or: eval \"\$($0 --env)\"):"
fi
# trainer/build.rs sets an rpath to torch's lib dir, so LD_LIBRARY_PATH is only needed by
# binaries built outside this workspace; it is exported for them.
cat <<VARS
export VIRTUAL_ENV="$VENV"
export PATH="$VENV/bin:\$PATH"
export LIBTORCH_USE_PYTORCH=1
export LD_LIBRARY_PATH="$TORCH_LIB\${LD_LIBRARY_PATH:+:\$LD_LIBRARY_PATH}"
VARS
