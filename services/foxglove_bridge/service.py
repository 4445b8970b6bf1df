"""Foxglove live view: the recorded keys of the table served over WebSocket (foxglove-sdk).

Open the Foxglove app, "Open connection", ws://127.0.0.1:8765. Channels carry the CDR payloads as
they are on Zenoh, with ros2msg schemas, so the same panels work on live data and on recordings.
"""
from __future__ import annotations

import foxglove

from runtime import Service

from .bridge import Bridge, channel_specs
from .settings import Settings


def main(argv=None):
    svc = Service("foxglove_bridge", Settings, argv)
    settings = svc.settings
    context = foxglove.Context()
    bridge = Bridge(channel_specs(settings.keys), context)
    try:
        server = foxglove.start_server(name="loader", host=settings.host, port=settings.port,
                                       context=context, message_backlog_size=settings.backlog)
    except Exception as exc:  # the port is taken, or the host is not ours
        svc.log.error("cannot serve", extra={"host": settings.host, "port": settings.port, "error": str(exc)})
        svc.close()
        raise SystemExit(2) from None
    svc.detail = lambda: (f"port={server.port} channels={len(bridge.channels)} forwarded={bridge.forwarded} "
                          f"unwatched={bridge.unwatched} other={bridge.other}")

    def on_sample(sample):
        svc.counters.messages_in += 1
        bridge.forward(str(sample.key_expr), sample.payload.to_bytes)
        svc.counters.messages_out = bridge.forwarded

    svc.session.declare_subscriber("loader/**", on_sample)
    svc.log.info("serving", extra={"url": f"ws://{settings.host}:{server.port}", "channels": len(bridge.channels)})
    try:
        svc.run()
    finally:
        server.stop()
