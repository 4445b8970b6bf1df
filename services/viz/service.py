"""Viz service: joint states -> "tf" (crane link transforms from encoder forward kinematics); logs,
the yard map, the piles and the grasp -> "markers" (with the crane's and the bunk's boxes), so that
Foxglove's 3D panel shows the crane and the yard, live (foxglove_bridge) and from a recording."""
from __future__ import annotations

from runtime import MalformedMessage, Service

from .scene import CraneTf, Scene
from .settings import Settings


def refusing(handler):
    """A handler whose ValueError (a message it cannot show) counts as malformed."""
    def wrapped(*args) -> None:
        try:
            handler(*args)
        except ValueError as exc:
            raise MalformedMessage(str(exc)) from None
    return wrapped


def main(argv=None):
    svc = Service("viz", Settings, argv)
    s = svc.settings
    crane, scene = CraneTf(), Scene(s.frame_logs_s)
    tf_out, markers_out = svc.publisher("tf"), svc.publisher("markers")

    def send_tf() -> None:
        msg = crane.tick()
        if msg is not None:
            tf_out.put(msg)

    svc.subscribe("joint_states", refusing(crane.on_joint_states), latest=True)
    svc.subscribe("logs", refusing(lambda m: scene.on_logs(m, svc.clock.now())), latest=True)
    svc.subscribe("yard_map", refusing(scene.on_yard_map), latest=True)
    svc.subscribe("clusters", refusing(scene.on_clusters), latest=True)
    svc.subscribe("grasp", refusing(scene.on_grasp))
    svc.every(1.0 / s.tf_hz, send_tf, name="tf")
    svc.every(1.0 / s.markers_hz, lambda: markers_out.put(scene.markers(svc.clock.now())), name="markers")
    svc.run()
