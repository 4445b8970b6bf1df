"""Grasp inference service: loader_msgs/VirtualDepth -> loader_msgs/Grasp and a quality image."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from cameras import PinholeCamera
from crane.description import GRAPPLE
from models.grasp.dataset import normalise_depth
from models.grasp.inference import WEIGHTS_DIR, load_network, maps_for, post_process
from runtime import MalformedMessage, Service
from schemas import codec, frames

from .planning import ViewAverager, average_grasps, check_view, quality_image, to_world
from .settings import Settings



def grasp_message(t: float, position, yaw: float, quality: float, first, cluster_id: int, request_id: int):
    geo = "geometry_msgs/msg/"
    x, y, z = (float(v) for v in position)
    return codec.msgtype("loader_msgs/msg/Grasp")(
        header=codec.header(t, frames.BASE), position=codec.msgtype(geo + "Point")(x=x, y=y, z=z),
        yaw=float(yaw), quality=float(quality), image_x=first.image.x, image_y=first.image.y,
        image_angle=first.image.angle, image_length=float(first.image_length),
        cluster_id=int(cluster_id), request_id=int(request_id))


def main(argv=None):
    svc = Service("grasp", Settings, argv)
    s = svc.settings
    torch.set_num_threads(s.threads)
    weights = Path(s.weights) if s.weights else WEIGHTS_DIR / "ours.pt"
    model = load_network(weights, channels_last=s.channels_last)
    tong_width = s.tong_width or GRAPPLE.tong_width
    averager = ViewAverager(s.view_timeout_s)
    grasp_out = svc.publisher("grasp")
    quality_out = svc.publisher("grasp_quality")
    svc.log.info("grasp network loaded", extra={"weights": str(weights)})

    def on_depth(msg):
        try:
            depth = codec.array_from_image(msg.depth) if msg.depth.encoding == "32FC1" else None
            if depth is None:
                raise ValueError(f"depth encoding is {msg.depth.encoding!r}, expected 32FC1")
            camera = PinholeCamera.from_camera_info(msg.info)
            o, p = msg.camera_pose.orientation, msg.camera_pose.position
            view = check_view(depth, camera, (p.x, p.y, p.z), (o.x, o.y, o.z, o.w), s.image_size)
        except (ValueError, codec.DecodeError) as exc:
            raise MalformedMessage(f"virtual_depth request {msg.request_id} view {msg.view_index}: {exc}") from None
        image_grasp = post_process(*maps_for(model, normalise_depth(view.depth)), s.smoothing_sigma)
        try:
            grasp = to_world(image_grasp, view, s.depth_window, tong_width)
            done = averager.add(msg.request_id, msg.cluster_id, msg.view_index, msg.view_count, grasp, svc.clock.now())
        except ValueError as exc:
            raise MalformedMessage(f"virtual_depth request {msg.request_id}: {exc}") from None
        t = svc.clock.now()
        quality_out.put(codec.image_from_array(quality_image(image_grasp.quality_map), "mono8", t,
                                               msg.depth.header.frame_id))
        if done is not None:
            position, yaw, quality = average_grasps(done)
            grasp_out.put(grasp_message(t, position, yaw, quality, done[0], msg.cluster_id, msg.request_id))
            svc.log.info("grasp", extra={"request_id": int(msg.request_id), "views": len(done),
                                         "position": np.round(position, 3).tolist(), "yaw": round(yaw, 3),
                                         "quality": round(quality, 3)})

    def expire():
        for request_id, cluster_id, got, count in averager.expire(svc.clock.now()):
            svc.log.warning("views incomplete, dropped", extra={"request_id": request_id, "cluster_id": cluster_id,
                                                                 "views": got, "view_count": count})

    svc.subscribe("virtual_depth", on_depth, queue=16)
    svc.every(1.0, expire)
    svc.run()
