"""Clustering service: the yard map's logs (or each frame's) -> all piles ("clusters") and the
pile to load ("target_cluster")."""
from __future__ import annotations

from runtime import MalformedMessage, Service
from schemas import codec

from .clusters import cluster_message
from .settings import Settings


def main(argv=None):
    svc = Service("clustering", Settings, argv)
    clusters_out = svc.publisher("clusters")
    target_out = svc.publisher("target_cluster")

    def on_logs(log_array):
        try:
            clusters = cluster_message(log_array, svc.settings)
        except ValueError as exc:
            raise MalformedMessage(str(exc)) from None
        clusters_out.put(clusters)
        if clusters.target_index >= 0:
            target_out.put(clusters.clusters[clusters.target_index])

    if svc.settings.source == "yard_map":
        LogArray = codec.msgtype("loader_msgs/msg/LogArray")
        svc.subscribe("yard_map", lambda m: on_logs(LogArray(header=m.header, logs=m.logs)), latest=True)
    else:
        svc.subscribe("logs", on_logs, latest=True)
    svc.run()
