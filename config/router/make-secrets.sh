#!/usr/bin/env bash
# Writes a random password per service (config/router/secrets/<service>, for compose secrets) and
# the router's credentials.txt dictionary from them. Run once per deployment; never commit them.
# The users: the router users of schemas/processes.py (`python -m schemas.processes --users`);
# tests/test_dataflow.py fails where this list drifts from it.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
mkdir -p "$here/secrets"
: > "$here/credentials.txt"
for user in trajectory coordinator plant can_bridge perception clustering rendering grasp counting \
            recorder viz foxglove_bridge ros2_bridge operator ros2; do
  [ -s "$here/secrets/$user" ] || head -c 18 /dev/urandom | base64 | tr -d '/+=' > "$here/secrets/$user"
  echo "$user:$(cat "$here/secrets/$user")" >> "$here/credentials.txt"
done
chmod 600 "$here/credentials.txt" "$here"/secrets/*
echo "wrote $here/credentials.txt and $here/secrets/"
