"""Virtual rendering service: the target pile -> virtual D435 depth images for grasp inference."""
from __future__ import annotations

from crane.description import GRAPPLE
from runtime import MalformedMessage, Service

from .messages import render_messages
from .settings import Settings

# request_id of renders made for a target_cluster message (render_request ids start at 1)
UNREQUESTED = 0


def main(argv=None):
    svc = Service("rendering", Settings, argv)
    grapple_width = svc.settings.grapple_width or GRAPPLE.tong_width
    out = svc.publisher("virtual_depth")

    def render(cluster, request_id):
        try:
            messages = render_messages(cluster, svc.settings, grapple_width, svc.clock.now(), request_id)
        except ValueError as exc:
            raise MalformedMessage(str(exc)) from None
        for msg in messages:
            out.put(msg)

    if svc.settings.render_on_target:
        svc.subscribe("target_cluster", lambda cluster: render(cluster, UNREQUESTED), latest=True)
    svc.subscribe("render_request", lambda req: render(req.cluster, req.request_id), queue=16)
    svc.run()
