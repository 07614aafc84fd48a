#!/usr/bin/env bash
# The device check (benchmarks/device_check.py) in one command, for a lent accelerator machine.
#
# Here, before sending the tree:
#   bash benchmarks/device_check.sh --download-wheels
# fetches the Python 3.12 x86-64 wheels of what the accelerator image lacks (grain and its
# array-record and portpicker, tensorboardX, and beartype for the tests' shape checks), at the
# versions installed here, into .device-wheels/ (git-ignored: send it with the tree, about 13 MB).
# There:
#   bash benchmarks/device_check.sh [--smoke] [--out DIR]
# installs those wheels into a folder of their own (nothing of the image is replaced), then runs
# the four steps; DIR defaults to $OUT where it is set, else benchmarks/results/device_check.
# `JAX_PLATFORMS=cpu bash benchmarks/device_check.sh --smoke` checks the whole script here.
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
wheels="$repo/.device-wheels"
python="${PYTHON:-python3}"

if [[ "${1:-}" == "--download-wheels" ]]; then
  mkdir -p "$wheels"
  pins=$("$python" - <<'PY'
from importlib.metadata import version
print(" ".join(f"{n}=={version(n)}" for n in ("grain", "array-record", "portpicker", "tensorboardX", "beartype")))
PY
)
  platforms=()
  for p in manylinux_2_28_x86_64 manylinux_2_27_x86_64 manylinux_2_24_x86_64 manylinux_2_17_x86_64 manylinux2014_x86_64 manylinux1_x86_64; do
    platforms+=(--platform "$p")
  done
  # shellcheck disable=SC2086  # the pins are words
  "$python" -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 \
    --implementation cp "${platforms[@]}" -d "$wheels" $pins
  ls -l "$wheels"
  exit 0
fi

out="${OUT:-$repo/benchmarks/results/device_check}"
args=()
while [[ $# -gt 0 ]]; do
  case "$1" in
    --smoke) args+=(--smoke); shift ;;
    --out) out="$2"; shift 2 ;;
    *) echo "device_check.sh: unknown argument $1 (see the header of this script)" >&2; exit 2 ;;
  esac
done

if compgen -G "$wheels/*.whl" > /dev/null; then
  site="$(mktemp -d)/site"
  "$python" -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --target "$site" \
    "$wheels"/*.whl
  export PYTHONPATH="$site${PYTHONPATH:+:$PYTHONPATH}"
fi
export PYTHONPATH="$repo${PYTHONPATH:+:$PYTHONPATH}" PYTHONUNBUFFERED=1
exec "$python" "$repo/benchmarks/device_check.py" --out "$out" "${args[@]}"
