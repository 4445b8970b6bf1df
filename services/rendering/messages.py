"""Views as loader_msgs/VirtualDepth messages."""
from __future__ import annotations

from cameras import quaternion_from_rotation
from schemas import codec, frames

from .virtual_view import View, logs_from_cluster, render_views


def virtual_depth_message(view: View, t: float, cluster_id: int, request_id: int,
                          view_index: int, view_count: int):
    cam = view.camera
    return codec.msgtype("loader_msgs/msg/VirtualDepth")(
        header=codec.header(t, frames.BASE),
        depth=codec.image_from_array(view.depth, "32FC1", t, frames.VIRTUAL_CAMERA_OPTICAL),
        info=codec.camera_info(cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy, t, frames.VIRTUAL_CAMERA_OPTICAL),
        camera_pose=codec.pose(view.position, quaternion_from_rotation(view.rotation)),
        cluster_id=int(cluster_id), view_index=int(view_index), view_count=int(view_count),
        request_id=int(request_id),
    )


def render_messages(cluster, settings, grapple_width: float, t: float, request_id: int):
    """Every view of one pile as VirtualDepth messages sharing the request id."""
    views = render_views(logs_from_cluster(cluster, settings, grapple_width), settings)
    return [virtual_depth_message(v, t, cluster.id, request_id, i, len(views)) for i, v in enumerate(views)]
