"""The dataflow graph as data (schemas/keys.py: who publishes and subscribes each key;
schemas/processes.py: the processes) and everything that must agree with it: each service's code
(read statically, with ast), compose.yaml, the router's access-control list, the secrets script,
the coordinator's list of the services it waits for, and the local launcher."""
from __future__ import annotations

import ast
import json
import re
from pathlib import Path

import pytest
import zenoh

from runtime import launcher
from schemas import acl, graph, keys, processes

ROOT = Path(__file__).resolve().parents[1]
EXTERNAL = {keys.EVERY, keys.OPERATOR, keys.HARNESS}
# keys nobody publishes yet: none (issue 13: "every key has a publisher or goes"); keep it so
NOT_YET_PUBLISHED: set[str] = set()


# --- the tables themselves

def test_every_name_in_the_key_table_is_a_process_or_an_external_user():
    for key in keys.KEYS.values():
        for name in key.publishers + key.subscribers:
            assert name in processes.PROCESSES or name in EXTERNAL, f"{key.name}: who is {name!r}?"
        assert len(set(key.publishers)) == len(key.publishers), key.name
        assert len(set(key.subscribers)) == len(key.subscribers), key.name
        for name, setting in key.when:
            assert name in key.publishers + key.subscribers and setting, key.name


def test_every_key_has_a_publisher_or_is_named_as_not_yet_published():
    orphans = {k.name for k in keys.KEYS.values() if not k.publishers}
    assert orphans == NOT_YET_PUBLISHED


def test_the_recorder_and_the_bridges_subscribe_to_every_recorded_topic_and_nothing_else():
    recorded = {k.name for k in keys.recorded_keys()}
    for name in keys.WILDCARD:
        assert {k.name for k in keys.KEYS.values() if name in k.subscribers} == recorded
    # of them only the ROS 2 bridge puts keys of ours: what ROS 2 sends back, cycle control and the e-stop
    assert not processes.publishes("recorder") and not processes.publishes("foxglove_bridge")
    assert {k.name for k in processes.publishes("ros2_bridge")} == {"cycle_control", "estop"}


def test_every_process_does_something_and_the_start_order_puts_needs_first():
    order = list(processes.PROCESSES)
    for p in processes.PROCESSES.values():
        assert processes.publishes(p.name) or p.name in keys.WILDCARD, f"{p.name} publishes nothing"
        assert processes.subscribes(p.name), f"{p.name} subscribes to nothing"
        assert p.restart in launcher.RESTARTING, p.name
        assert set(p.profiles) <= {"sim", "view", "ros2"}, p.name
        needs = list(p.needs) + [n for n, _ in p.needs_when]
        for need in needs:
            assert need in processes.upstream(p.name), f"{p.name} needs {need}, but reads nothing of it"
            assert order.index(need) < order.index(p.name), f"{p.name} starts before {need}, which it needs"
            assert not processes.lookup(need).profiles, f"{p.name} needs {need}, which is not always started"


def test_process_lookup_refuses_an_unknown_name():
    with pytest.raises(KeyError, match="not in the process table"):
        processes.lookup("nope")


# --- each service's code says the same (read statically: cheap, and no process is started)

def _resolve(arg: ast.expr, parents: dict) -> set[str] | None:
    """The strings an argument can be: a literal, or a loop variable over a literal tuple/list."""
    if isinstance(arg, ast.Constant) and isinstance(arg.value, str):
        return {arg.value}
    if not isinstance(arg, ast.Name):
        return None
    node = arg
    while node in parents:
        node = parents[node]
        loops = []
        if isinstance(node, (ast.ListComp, ast.SetComp, ast.DictComp, ast.GeneratorExp)):
            loops = [(g.target, g.iter) for g in node.generators]
        elif isinstance(node, ast.For):
            loops = [(node.target, node.iter)]
        for target, iterable in loops:
            if isinstance(target, ast.Name) and target.id == arg.id and isinstance(iterable, (ast.Tuple, ast.List)):
                values = {e.value for e in iterable.elts if isinstance(e, ast.Constant) and isinstance(e.value, str)}
                if len(values) == len(iterable.elts):
                    return values
    return None


def _conditional(node: ast.AST, parents: dict) -> bool:
    """Whether a call runs only under an `if` of its function (a setting chooses it)."""
    child = node
    while child in parents:
        parent = parents[child]
        if isinstance(parent, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Module)):
            return False
        if isinstance(parent, (ast.If, ast.IfExp)) and child is not parent.test:
            return True
        child = parent
    return False


def key_uses(paths: list[Path], strict: bool = True) -> dict:
    """What the code does with keys: {"publisher"|"subscribe"|"lookup"|"wildcard"|"service": {name: conditional}}.
    strict: a key the code names in a way this cannot follow fails (in a service it must be plain)."""
    found: dict[str, dict[str, bool]] = {k: {} for k in ("publisher", "subscribe", "lookup", "wildcard", "service")}
    for path in paths:
        tree = ast.parse(path.read_text(), str(path))
        parents = {child: node for node in ast.walk(tree) for child in ast.iter_child_nodes(node)}
        for node in ast.walk(tree):
            if not isinstance(node, ast.Call) or not node.args:
                continue
            func, where = node.func, f"{path.relative_to(ROOT)}:{node.lineno}"
            if isinstance(func, ast.Name) and func.id.endswith("Service"):
                kind = "service"
            elif not isinstance(func, ast.Attribute):
                continue
            elif func.attr in ("publisher", "subscribe"):
                kind = func.attr
            elif func.attr == "lookup" and isinstance(func.value, ast.Name) and func.value.id == "keys":
                kind = "lookup"
            elif func.attr == "declare_subscriber" and isinstance(node.args[0], ast.Constant):
                kind = "wildcard"
            else:
                continue
            names = _resolve(node.args[0], parents)
            assert names is not None or not strict, f"{where}: cannot tell which key {ast.unparse(node)} means"
            for name in names or ():
                found[kind][name] = found[kind].get(name, True) and _conditional(node, parents)
    return found


def process_sources(p: processes.Process) -> list[Path]:
    package = ROOT / p.module.replace(".", "/")
    return sorted(package.rglob("*.py"))


@pytest.mark.parametrize("name", list(processes.PROCESSES))
def test_each_process_publishes_and_subscribes_what_the_key_table_says(name):
    p = processes.lookup(name)
    uses = key_uses(process_sources(p))
    assert list(uses["service"]) == [name], f"{p.module} runs as {sorted(uses['service'])}, not {name!r}"
    for key_name in list(uses["publisher"]) + list(uses["subscribe"]) + list(uses["lookup"]):
        keys.lookup(key_name)   # every key the code names is in the table
    topics = {k for k in uses["lookup"] if keys.lookup(k).kind == "topic"}
    # a topic looked up but not subscribed is put on the session directly (the plant's render worker)
    published = set(uses["publisher"]) | (topics - set(uses["subscribe"]))
    assert published == {k.name for k in processes.publishes(name)}, f"{name}: publishers in the table"
    table_subscribed = {k.name for k in keys.KEYS.values() if k.kind == "topic" and name in k.subscribers}
    if name in keys.WILDCARD:
        assert set(uses["wildcard"]) == {"loader/**"} and not uses["subscribe"], name
    else:
        assert not uses["wildcard"], f"{name} has a raw subscriber: {sorted(uses['wildcard'])}"
        assert set(uses["subscribe"]) == table_subscribed, f"{name}: subscribers in the table"
    for kind in ("publisher", "subscribe"):
        for key_name, conditional in uses[kind].items():
            when = keys.lookup(key_name).condition(name)
            assert conditional == bool(when), (
                f"{name} {kind}s {key_name} {'only under an if' if conditional else 'always'}, "
                f"but the key table says {'when ' + when if when else 'always'}")
    # a liveliness watcher looks up "alive" (every process's own token is declared by runtime.Service)
    watches = "alive" in uses["lookup"]
    assert watches == (name in keys.lookup("alive").subscribers), f"{name}: watching liveliness"


def test_every_process_follows_the_sim_clock_through_the_runtime_only_when_told():
    uses = key_uses([ROOT / "runtime" / "service.py"], strict=False)   # its publisher(name) is generic
    assert uses["subscribe"] == {"sim_clock": True}   # under `if clock_settings.source == "sim"`
    clock = keys.lookup("sim_clock")
    assert keys.EVERY in clock.subscribers and "source = 'sim'" in clock.condition(keys.EVERY)
    assert {"health", "alive"} <= set(uses["lookup"])   # the queryable and token of every process
    assert keys.lookup("health").publishers == keys.lookup("alive").publishers == (keys.EVERY,)


def test_the_coordinator_waits_for_the_needs_of_the_process_table():
    path = ROOT / "services" / "coordinator" / "service.py"
    text = path.read_text()
    assert 'set(processes.lookup("coordinator").needs)' in text
    tree = ast.parse(text)
    parents = {child: node for node in ast.walk(tree) for child in ast.iter_child_nodes(node)}
    added = {}
    for node in ast.walk(tree):
        if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "add"
                and isinstance(node.func.value, ast.Name) and node.func.value.id == "needed"):
            added[node.args[0].value] = _conditional(node, parents)
    coordinator = processes.lookup("coordinator")
    assert added == {name: True for name, _ in coordinator.needs_when}
    assert "verify_source" in dict(coordinator.needs_when)["counting"]


# --- what is generated from the tables, or checked against them

def test_compose_runs_the_processes_of_the_table():
    doc = launcher.load_compose(ROOT / "compose.yaml")
    router = doc["services"][processes.ROUTER]
    assert router["x-local"] == {"skip": True}
    services = {n: b for n, b in doc["services"].items() if n != processes.ROUTER}
    assert list(services) == list(processes.PROCESSES), "compose.yaml: services or their order"
    for p in processes.PROCESSES.values():
        body = services[p.name]
        assert body["command"] == p.command, p.name
        assert body.get("profiles", []) == list(p.profiles), p.name
        assert body["restart"] == p.restart, p.name
        env = body["environment"]
        assert env["LOADER_CONFIG"] == processes.CONFIG, p.name
        assert env["LOADER_ZENOH_USER"] == p.name, p.name
        assert env["LOADER_ZENOH_PASSWORD_FILE"] == f"/run/secrets/zenoh_{p.name}", p.name
        assert body["secrets"] == [f"zenoh_{p.name}"], p.name
        assert body["healthcheck"]["test"] == ["CMD", "python", "-m", "runtime.health", p.name], p.name
        assert processes.ROUTER in body["depends_on"], p.name
    assert doc["secrets"] == {f"zenoh_{n}": {"file": f"./config/router/secrets/{n}"} for n in processes.PROCESSES}
    # the launcher reading compose.yaml would start what it starts from the table
    def rows(specs):
        return [(s.name, s.command, s.environment, s.restart, s.profiles) for s in specs]
    for profiles in ([], ["sim"], ["sim", "view"]):
        assert rows(launcher.local_services(doc, profiles)) == rows(launcher.table_services(profiles))


def test_the_secrets_script_writes_a_password_for_every_router_user():
    text = (ROOT / "config" / "router" / "make-secrets.sh").read_text()
    loop = re.search(r"for user in (.*?); do", text, re.S)
    assert loop, "make-secrets.sh: no `for user in ...; do` loop"
    users = loop.group(1).replace("\\\n", " ").split()
    assert sorted(users) == sorted(processes.router_users())


def test_the_router_file_is_written_from_the_tables():
    assert acl.ROUTER_FILE.read_text() == acl.router_json5(), \
        "config/router/router.json5 differs from the tables: run python -m schemas.acl --write"
    assert acl.main(["--check"]) == 0


def _allowed(acl_doc: dict, user: str, flow: str, message: str) -> set[str]:
    subjects = {s["id"] for s in acl_doc["subjects"] if user in (s.get("usernames") or [])}
    rules = {r["id"]: r for r in acl_doc["rules"]}
    exprs = set()
    for policy in acl_doc["policies"]:
        if subjects & set(policy["subjects"]):
            for rule in (rules[r] for r in policy["rules"]):
                if rule["permission"] == "allow" and flow in rule["flows"] and message in rule["messages"]:
                    exprs |= set(rule["key_exprs"])
    return exprs


def test_the_router_lets_each_user_put_exactly_the_keys_it_publishes():
    conf = zenoh.Config.from_file(str(acl.ROUTER_FILE))   # as zenoh reads it
    acl_doc = json.loads(conf.get_json("access_control"))
    assert acl_doc["enabled"] and acl_doc["default_permission"] == "deny"
    named = {u for s in acl_doc["subjects"] for u in s["usernames"]}
    assert named == set(processes.router_users())
    assert all(r["permission"] == "allow" for r in acl_doc["rules"])   # no deny rule to reason about
    ros2_inbound = {f"*/{k.expr}/**" for k in processes.publishes("ros2_bridge")}
    for user in processes.router_users():
        puts = _allowed(acl_doc, user, "ingress", "put")
        ours = {e for e in puts if e.startswith("loader/")}
        assert ours == {k.expr for k in processes.publishes(user)}, f"{user} may put {sorted(puts)}"
        assert all("*" not in expr for expr in ours), user
        # ROS 2 keys (<domain>/loader/...): the bridge puts its topics, a ROS 2 node only what the bridge takes in
        assert puts - ours == {"ros2_bridge": {"*/loader/**"}, "ros2": ros2_inbound}.get(user, set()), user
        # and may hear everything, answer health queries, hold and watch liveliness tokens
        assert _allowed(acl_doc, user, "egress", "put") == {"loader/**", "*/loader/**"}, user
        for message in ("declare_subscriber", "reply", "declare_queryable", "liveliness_token",
                        "declare_liveliness_subscriber", "query"):
            assert _allowed(acl_doc, user, "ingress", message) == {"loader/**", "*/loader/**", "@ros2_lv/**"}, \
                (user, message)
    assert ros2_inbound == {"*/loader/cycle/control/**", "*/loader/crane/estop/**"}
    # the rules the ACL exists for
    assert _allowed(acl_doc, "trajectory", "ingress", "put") >= {"loader/crane/setpoints", "loader/crane/grapple_command"}
    for user in set(processes.router_users()) - {"trajectory"}:
        assert "loader/crane/setpoints" not in _allowed(acl_doc, user, "ingress", "put"), user
    for user in set(processes.router_users()) - {"coordinator"}:
        assert "loader/cycle/command" not in _allowed(acl_doc, user, "ingress", "put"), user


# --- the launcher and the graph

def test_the_launcher_starts_the_process_table():
    names = [s.name for s in launcher.table_services(["sim"])]
    assert names == [p.name for p in processes.wanted(["sim"])]
    assert "foxglove_bridge" not in names and "plant" in names
    assert [s.name for s in launcher.table_services([])][0] == "can_bridge"
    with pytest.raises(launcher.ComposeError, match="schemas/processes.py: no local service 'nope'"):
        launcher.Stack(profiles=["sim"], only=["nope"], echo=lambda *_: None)


def test_the_graph_is_printed_and_drawn(tmp_path, capsys):
    png = tmp_path / "graph.png"
    graph.main(["--png", str(png)])
    out = capsys.readouterr().out
    for key in keys.KEYS.values():
        assert f"{key.name}  [{key.kind}] {key.expr}" in out
    for p in processes.PROCESSES.values():
        assert f"{p.name}  python -m {p.module}" in out
    orphans = "keys without a publisher: " + ", ".join(sorted(NOT_YET_PUBLISHED))
    assert (orphans in out) if NOT_YET_PUBLISHED else ("keys without a publisher" not in out)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
    dot = graph.dot_source()
    for key in keys.KEYS.values():
        assert (f'"key:{key.name}"' in dot) == (key.kind == "topic")
    assert (ROOT / "docs" / "dataflow.png").is_file()
