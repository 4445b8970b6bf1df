"""Malformed payloads through real Zenoh into a real service: each is counted, none is fatal."""
import time

import zenoh

from hypothesis import given, settings, strategies as st

from schemas import codec, keys
from tests import procs

VALID = bytes(codec.encode(codec.msgtype("loader_msgs/msg/CycleCommand")(
    header=codec.header(12.5, "base"), command="start", cycle=3)).obj)


@st.composite
def mutated(draw):
    data = bytearray(VALID)
    for _ in range(draw(st.integers(1, 6))):
        i = draw(st.integers(0, len(data) - 1))
        data[i] = draw(st.integers(0, 255))
    cut = draw(st.integers(0, len(data)))
    return bytes(data[:cut])


def test_fuzzed_payloads_are_counted_and_never_fatal(zenoh_ns, wall_config):
    z = procs.session()
    try:
        _sub, inbox = procs.typed_sub(z, "cycle_events")
        raw = z.declare_publisher(keys.lookup("cycle_command").expr,
                                  congestion_control=zenoh.CongestionControl.BLOCK)
        sent = []
        with procs.running("tests.echo_service", service="echo", zsession=z) as proc:

            @settings(max_examples=250, deadline=None, database=None)
            @given(st.one_of(st.binary(max_size=200), mutated()))
            def send(payload):
                raw.put(payload)
                sent.append(payload)

            send()
            raw.put(VALID)  # still serving after all that
            deadline = time.monotonic() + 20
            while time.monotonic() < deadline:
                # arrivals are counted at once, outcomes once the worker has judged them
                health = procs.query_health(z, "echo")
                dropped = int(health.detail.split("dropped=")[1])
                judged = health.malformed + health.errors + dropped + inbox.qsize()
                if health.messages_in == len(sent) + 1 and judged == health.messages_in:
                    break
                time.sleep(0.2)
            assert health.messages_in == len(sent) + 1
            # every input was either answered or counted as malformed / an error / dropped
            assert judged == health.messages_in
            assert health.malformed > len(sent) // 2
            assert inbox.qsize() >= 1 and proc.poll() is None
    finally:
        z.close()
