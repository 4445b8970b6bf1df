#!/usr/bin/env bash
# ./loader.sh main   create the environment if missing, then run the full stack loading logs in simulation
# ./loader.sh test   create the environment if missing, then run the tests
# ./loader.sh env    only create the environment
set -euo pipefail
cd "$(dirname "$0")"
venv=.venv
stamp="$venv/.installed-$(sha1sum pyproject.toml | cut -c1-12)"
if [ ! -f "$stamp" ]; then
  echo "loader.sh: creating $venv (first run or pyproject.toml changed)" >&2
  [ -x "$venv/bin/python" ] || python3 -m venv "$venv"
  "$venv/bin/python" -m pip install -q --upgrade pip
  # the CPU build of torch first (it lies on disk here), so nothing pulls a CUDA build
  "$venv/bin/python" -m pip install -q torch==2.13.0
  "$venv/bin/python" -m pip install -q -e '.[test]'
  rm -f "$venv"/.installed-*
  touch "$stamp"
fi
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"
action="${1:-}"
[ $# -gt 0 ] && shift
case "$action" in
  main) exec "$venv/bin/python" -m sim.main_job "$@" ;;
  test) exec "$venv/bin/python" -m pytest "$@" ;;
  env) ;;
  *) echo "usage: ./loader.sh main|test|env [args...]" >&2; exit 2 ;;
esac
