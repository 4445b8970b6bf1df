"""The router's configuration with its access-control list, written from the key and process tables.

    python -m schemas.acl            print config/router/router.json5 as the tables make it
    python -m schemas.acl --write    write it
    python -m schemas.acl --check    exit 1 if the committed file differs (tests/test_dataflow.py)

Every router user (one per process of schemas/processes.py, and the operator) may put exactly the
topics the key table names it a publisher of; nothing else under loader/ is put by anyone.
ROS 2 (rmw_zenoh) keys are <domain>/loader/...: the ROS 2 bridge may put them all (its topics), and
the user "ros2", a ROS 2 node, only those the bridge takes back (cycle control and the e-stop).
Subscribing, queries, replies (health) and liveliness are open to every user on loader/**,
*/loader/** and @ros2_lv/** (rmw_zenoh's graph), and every put that was let in is delivered to
whoever subscribes. Anything else is denied.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from . import keys, processes

ROOT = Path(__file__).resolve().parent.parent
ROUTER_FILE = ROOT / "config" / "router" / "router.json5"

READABLE = ["loader/**", "*/loader/**", "@ros2_lv/**"]
DELIVERED = ["loader/**", "*/loader/**"]
OPEN_MESSAGES = ["declare_subscriber", "query", "declare_queryable", "reply", "liveliness_token",
                 "declare_liveliness_subscriber", "liveliness_query"]


def puts(user: str) -> list[str]:
    """The key expressions a router user may put: the topics it publishes, and the ROS 2 ones."""
    exprs = [k.expr for k in processes.publishes(user)]
    if user == "ros2_bridge":
        exprs.append("*/loader/**")    # every topic it republishes, in any ROS domain
    elif user == processes.ROS2_USER:
        exprs += [f"*/{k.expr}/**" for k in processes.publishes("ros2_bridge")]
    return exprs


def access_control() -> dict:
    """The access_control section, as zenoh reads it."""
    rules = [
        {"id": "open", "permission": "allow", "flows": ["ingress", "egress"],
         "messages": OPEN_MESSAGES, "key_exprs": READABLE},
        {"id": "deliver", "permission": "allow", "flows": ["egress"],
         "messages": ["put", "delete"], "key_exprs": DELIVERED},
    ]
    subjects, policies = [], []
    users = processes.router_users()
    for user in users:
        subjects.append({"id": user, "usernames": [user]})
        exprs = puts(user)
        if exprs:
            rules.append({"id": f"put {user}", "permission": "allow", "flows": ["ingress"],
                          "messages": ["put", "delete"], "key_exprs": exprs})
            policies.append({"rules": [f"put {user}"], "subjects": [user]})
    policies.insert(0, {"rules": ["open", "deliver"], "subjects": users})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def _dump(value, indent: int = 0, width: int = 100) -> str:
    """JSON, a list wrapped to `width` with continuation lines under its first item."""
    text = json.dumps(value, ensure_ascii=True)
    if not isinstance(value, list) or indent + len(text) <= width:
        return text
    rows, row = [], ""
    for item in (json.dumps(v, ensure_ascii=True) for v in value):
        if row and indent + 1 + len(row) + 2 + len(item) > width:
            rows.append(row + ",")
            row = item
        else:
            row = f"{row}, {item}" if row else item
    rows.append(row)
    return "[" + ("\n" + " " * (indent + 1)).join(rows) + "]"


def router_json5() -> str:
    acl = access_control()
    lines = [
        "// Zenoh router for a multi-host deployment (the zenoh-router service of compose.yaml, or",
        "// `python -m runtime.router config/router/router.json5` where no zenohd is installed).",
        "// WRITTEN BY `python -m schemas.acl --write` from schemas/keys.py and schemas/processes.py:",
        "// edit the tables, not this file (tests/test_dataflow.py fails where they differ).",
        "// Every service connects as a client with its own user (usrpwd); each user may put exactly",
        "// the keys the key table names it a publisher of (so only the trajectory service puts joint",
        "// setpoints and grapple commands, only the cycle coordinator cycle commands). A ROS 2 node",
        "// (user ros2, rmw_zenoh) may put only cycle control and the e-stop topics. Subscribing,",
        "// queries, replies and liveliness are open on loader/**, */loader/** and @ros2_lv/**.",
        "// Anything not allowed is denied.",
        "{",
        '  mode: "router",',
        '  listen: { endpoints: ["tcp/0.0.0.0:7447"] },',
        "  scouting: { multicast: { enabled: false } },",
        "  transport: {",
        "    auth: {",
        "      usrpwd: {",
        '        user: "router",',
        '        password: "router",',
        "        // one `user:password` per line (config/router/make-secrets.sh writes it)",
        '        dictionary_file: "credentials.txt",',
        "      },",
        "    },",
        "  },",
        "  access_control: {",
        "    enabled: true,",
        '    default_permission: "deny",',
        "    rules: [",
    ]
    for rule in acl["rules"]:
        lines.append("      {")
        for field in ("id", "permission", "flows", "messages"):
            lines.append(f"        {field}: {_dump(rule[field], 10 + len(field))},")
        lines.append("        key_exprs: [")
        lines += [f"          {_dump(expr)}," for expr in rule["key_exprs"]]
        lines.append("        ],")
        lines.append("      },")
    lines.append("    ],")
    lines.append("    subjects: [")
    lines += [f'      {{ id: {_dump(s["id"])}, usernames: {_dump(s["usernames"])} }},' for s in acl["subjects"]]
    lines.append("    ],")
    lines.append("    policies: [")
    for p in acl["policies"]:
        head = f'      {{ rules: {_dump(p["rules"])}, subjects: '
        lines.append(f'{head}{_dump(p["subjects"], len(head))} }},')
    lines += ["    ],", "  },", "}", ""]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m schemas.acl", description=__doc__.splitlines()[0])
    group = ap.add_mutually_exclusive_group()
    group.add_argument("--write", action="store_true", help=f"write {ROUTER_FILE.relative_to(ROOT)}")
    group.add_argument("--check", action="store_true", help="exit 1 if the file differs from the tables")
    args = ap.parse_args(argv)
    text = router_json5()
    if args.write:
        ROUTER_FILE.write_text(text)
        print(f"wrote {ROUTER_FILE.relative_to(ROOT)}")
    elif args.check:
        if ROUTER_FILE.read_text() != text:
            print(f"{ROUTER_FILE.relative_to(ROOT)} differs from the tables: run python -m schemas.acl --write",
                  file=sys.stderr)
            return 1
        print(f"{ROUTER_FILE.relative_to(ROOT)} matches the tables")
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
