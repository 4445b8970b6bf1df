"""The coordinator as a real process, given a cycle_control command it does not know."""
from __future__ import annotations

import time

from schemas import codec, keys
from tests import procs

T = codec.msgtype


def control_command(text: str):
    return T("loader_msgs/msg/CycleCommand")(header=codec.header(time.time()), command=text, cycle=0)


def test_unknown_cycle_control_command_is_counted_malformed_and_the_next_one_works(zenoh_ns, wall_config, tmp_path):
    procs.set_in_config(wall_config, "coordinator", "autostart = false", f'state_file = "{tmp_path / "inventory.json"}"')
    zs = procs.session()
    try:
        _, events = procs.typed_sub(zs, "cycle_events")
        _, motions = procs.typed_sub(zs, "motion_request")
        control = procs.typed_pub(zs, "cycle_control")
        token = zs.liveliness().declare_token(keys.lookup("alive").format(service="trajectory"))
        with procs.running("services.coordinator", zsession=zs) as proc:
            before = procs.query_health(zs, "coordinator")
            assert before.malformed == 0 and before.errors == 0, before
            control(control_command("frobnicate"))
            health = procs.health_when(zs, "coordinator", lambda h: h.malformed >= 1, timeout=10)
            assert health.malformed == 1 and health.errors == 0 and health.status == "ok", health
            assert proc.poll() is None
            # the command changed nothing: no cycle event, no motion (checked with the start below)
            control(control_command("start"))
            first = events.get(timeout=10)
            assert first.kind == "transition" and first.from_state in ("idle", "stopped"), first
            assert "scanning the yard" in first.reason, first
            look = motions.get(timeout=10)
            assert look.action == "look", look
            assert procs.query_health(zs, "coordinator").malformed == 1
        token.undeclare()
        assert "unknown cycle_control command 'frobnicate'" in proc.output, proc.output[-3000:]
    finally:
        zs.close()
