"""Perception service: crane camera RGB-D frames + encoder joint states -> logs in the base frame."""
from __future__ import annotations

from collections import Counter

from crane.kinematics import CraneModel
from runtime import MalformedMessage, Service
from schemas import codec

from .camera_pose import JointHistory, camera_pose
from .crane_body import CraneBody
from .pipeline import make_mask_source, perceive
from .settings import Settings


def main(argv=None):
    svc = Service("perception", Settings, argv)
    source = make_mask_source(svc.settings)
    crane = CraneModel()
    body = CraneBody(crane) if svc.settings.mask_crane_body else None
    history = JointHistory()
    out = svc.publisher("logs")
    skipped = Counter()     # frames left unprocessed: taken while the crane moved
    svc.detail = lambda: f"dropped={svc.counters.dropped} in_motion={skipped['in_motion']}"

    def on_joints(msg):
        try:
            history.add(msg)
        except ValueError as exc:
            raise MalformedMessage(str(exc)) from None

    def on_frame(rgbd):
        stamp = codec.seconds(rgbd.header.stamp)
        slew = history.slew_at(stamp, svc.settings.max_joint_gap_s)
        if slew is None:
            raise MalformedMessage(f"no slew encoder reading within {svc.settings.max_joint_gap_s} s "
                                   f"of the frame at t={stamp:.3f}: camera pose unknown")
        window = svc.settings.still_window_s
        if window > 0 and not history.still(stamp, window, svc.settings.still_tolerance):
            skipped["in_motion"] += 1
            return
        position, rotation = camera_pose(crane, slew)
        not_logs = None
        if body is not None:
            joints = history.joints_near(stamp)
            not_logs = lambda points: body.inside(points, joints)
        try:
            logs = perceive(rgbd, position, rotation, source, svc.settings, not_logs)
        except (ValueError, codec.DecodeError) as exc:
            raise MalformedMessage(str(exc)) from None
        out.put(logs)

    svc.subscribe("joint_states", on_joints, inline=True)
    svc.subscribe("crane_camera", on_frame, latest=True)
    svc.run()
