#!/usr/bin/env bash
# ./loader.sh main   create the environment if missing, then run the full stack loading logs in simulation
# ./loader.sh test   create the environment if missing, then run the tests
# ./loader.sh env    only create the environment
# ./loader.sh run M  run `python -m M ...` in the environment (runtime.launcher, runtime.health,
#                    runtime.recording, sim.eval_yard, ...)
set -euo pipefail
cd "$(dirname "$0")"
venv=.venv
stamp="$venv/.installed-$(sha1sum pyproject.toml | cut -c1-12)"
if [ ! -f "$stamp" ]; then
  echo "loader.sh: creating $venv (first run or pyproject.toml changed)"
  [ -x "$venv/bin/python" ] || python3 -m venv "$venv"
  # uv installs the wheels in parallel: about 20 s from a clean clone instead of 70 s with pip.
  # uv does not look for the CPU torch that lies on disk, so it is given the file; without that
  # file (another machine), or if uv cannot be had or fails, pip does it all
  torch_wheel=$(ls /opt/wheels/torch-2.13.0+cpu-cp311-*.whl 2>/dev/null | head -n 1 || true)
  if [ -n "$torch_wheel" ] && "$venv/bin/python" -m pip install -q uv \
     && echo "loader.sh: [1/2] uv; [2/2] torch 2.13.0 (CPU, $torch_wheel), the project and its test tools" \
     && "$venv/bin/uv" pip install --python "$venv/bin/python" -q "$torch_wheel" -e '.[test]'; then
    :
  else
    echo "loader.sh: [1/3] pip"
    "$venv/bin/python" -m pip install -q --upgrade pip
    # the CPU build of torch first, so nothing pulls a CUDA build
    echo "loader.sh: [2/3] torch 2.13.0 (CPU)"
    "$venv/bin/python" -m pip install -q torch==2.13.0
    echo "loader.sh: [3/3] the project and its test tools (pyproject.toml)"
    "$venv/bin/python" -m pip install -q -e '.[test]'
  fi
  echo "loader.sh: environment ready"
  rm -f "$venv"/.installed-*
  touch "$stamp"
fi
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"
action="${1:-}"
[ $# -gt 0 ] && shift
case "$action" in
  main) exec "$venv/bin/python" -m sim.main_job "$@" ;;
  # two workers: most tests wait on processes and Zenoh, so two at a time fill the two cores
  # (three were slower: 5:35 against 4:30-5:20, and starved a CAN replay case); worksteal lets the
  # worker with the short tests take over the other's queue while it runs the long stack tests
  # (tests/conftest.py puts them first); `./loader.sh test -n 0` runs them one at a time
  test) exec "$venv/bin/python" -m pytest -n 2 --dist worksteal "$@" ;;
  env) ;;
  run) [ $# -gt 0 ] || { echo "usage: ./loader.sh run MODULE [args...]" >&2; exit 2; }
       module="$1"; shift; exec "$venv/bin/python" -m "$module" "$@" ;;
  *) echo "usage: ./loader.sh main|test|env|run [args...]" >&2; exit 2 ;;
esac
