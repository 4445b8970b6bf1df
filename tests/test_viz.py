"""The viz service: tf from encoder forward kinematics, markers of the crane, the bunk, the logs, the
piles and the grasp (its pure parts), and the service as a real process over real Zenoh."""
import math

import numpy as np
import pytest

from cameras.frames import rotation_from_quaternion, rotation_from_rpy
from crane import description as desc
from crane.kinematics import CraneModel
from crane.urdf import URDF_PATH
from schemas import codec, frames, keys
from services.viz.scene import ALONG_X, CraneTf, Scene, box_markers, urdf_boxes
from services.viz.settings import Settings
from tests import procs
from tests.test_clustering_piles import log_array, make_log

T = codec.msgtype
JOINTS = {"slew": 0.4, "main_boom": 0.6, "outer_boom": -0.9, "telescope": 0.7, "rotator": -0.3}
Marker = T("visualization_msgs/msg/Marker")


def joint_states(t, joints=JOINTS, names=None):
    names = list(joints) if names is None else names
    return T("sensor_msgs/msg/JointState")(
        header=codec.header(t, frames.BASE), name=names,
        position=np.array([joints.get(n, 0.0) for n in names], dtype=float),
        velocity=np.zeros(len(names)), effort=np.zeros(0))


def matrix(transform) -> np.ndarray:
    q, p = transform.rotation, transform.translation
    out = np.eye(4)
    out[:3, :3] = rotation_from_quaternion(q.x, q.y, q.z, q.w)
    out[:3, 3] = (p.x, p.y, p.z)
    return out


@pytest.fixture(scope="module")
def crane_tf():
    return CraneTf()


# --- tf

def test_tf_chains_to_the_models_link_poses_with_the_grapple_plumb(crane_tf):
    crane_tf.on_joint_states(joint_states(3.25))
    msg = codec.decode(codec.encode(crane_tf.tick()), keys.lookup("tf").msgtype)   # as on the wire
    world = {frames.BASE: np.eye(4)}
    for transform in msg.transforms:   # parents come first
        assert codec.seconds(transform.header.stamp) == pytest.approx(3.25)
        world[transform.child_frame_id] = world[transform.header.frame_id] @ matrix(transform.transform)
    model = CraneModel()
    expected = model.frame_poses(JOINTS, tuple(world), plumb=True)
    assert set(world) >= {"slew_link", "main_boom_link", "telescope_link", "rotator_link", "tong_left_link",
                          "bunk_link", "camera_optical_frame", "grasp_centre"}
    for name, pose in world.items():
        np.testing.assert_allclose(pose, expected[name], atol=1e-9, err_msg=name)
    np.testing.assert_allclose(world["camera_optical_frame"], model.camera_pose(JOINTS), atol=1e-9)
    np.testing.assert_allclose(world["grasp_centre"][:3, 3], model.grapple_centre(JOINTS), atol=1e-9)
    # the grapple hangs plumb: the rotator's z axis along gravity, whatever the booms do
    np.testing.assert_allclose(abs(world["rotator_link"][2, 2]), 1.0, atol=1e-9)


def test_tf_goes_out_once_per_new_joint_states(crane_tf):
    crane_tf.on_joint_states(joint_states(7.0))
    assert crane_tf.tick() is not None
    assert crane_tf.tick() is None             # nothing new
    crane_tf.on_joint_states(joint_states(7.0))
    assert crane_tf.tick() is None             # the same stamp again
    crane_tf.on_joint_states(joint_states(7.01))
    assert crane_tf.tick() is not None


@pytest.mark.parametrize("msg, why", [
    (joint_states(1.0, names=["slew", "main_boom"]), "no \\['outer_boom'"),
    (joint_states(1.0, {**JOINTS, "telescope": float("nan")}), "non-finite"),
])
def test_tf_refuses_joint_states_that_cannot_drive_the_model(crane_tf, msg, why):
    with pytest.raises(ValueError, match=why):
        crane_tf.on_joint_states(msg)
    short = joint_states(1.0)
    short.position = short.position[:2]
    with pytest.raises(ValueError, match="5 names but 2 positions"):
        crane_tf.on_joint_states(short)


# --- markers

def by_ns(array) -> dict[str, list]:
    out: dict[str, list] = {}
    for m in array.markers:
        out.setdefault(m.ns, []).append(m)
    return out


def test_the_crane_and_the_bunk_are_the_urdfs_boxes_locked_to_their_links():
    boxes = urdf_boxes()
    assert len(boxes) == URDF_PATH.read_text().count("<visual>")   # every visual is a box
    markers = box_markers(boxes, 1.0)
    bunk = [m for m in markers if m.ns == "bunk"]
    assert len(bunk) == 2 * 3   # two bolsters, each with two stakes (crane.description.Bunk)
    assert {m.header.frame_id for m in bunk} == {"bunk_link"}
    assert all(m.frame_locked and m.type == Marker.CUBE for m in markers)
    bolster = max(bunk, key=lambda m: m.scale.y)
    assert bolster.scale.y == pytest.approx(desc.BUNK.width)
    assert bolster.pose.position.y == pytest.approx(desc.BUNK.centre[1])
    crane = {m.header.frame_id for m in markers if m.ns == "crane"}
    assert {"slew_link", "main_boom_link", "telescope_link", "rotator_link"} <= crane
    assert len({(m.ns, m.id) for m in markers}) == len(markers)   # unique ids per namespace


def test_scene_replaces_everything_and_forgets_old_frame_logs():
    scene = Scene(frame_logs_s=2.0)
    log = make_log(4.0, 1.0, ident=7)
    yaw = 0.5
    qx, qy, qz, qw = 0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)
    log.pose.orientation.x, log.pose.orientation.y, log.pose.orientation.z, log.pose.orientation.w = qx, qy, qz, qw
    scene.on_logs(log_array([log]), now=10.0)
    array = codec.decode(codec.encode(scene.markers(11.0)), keys.lookup("markers").msgtype)
    assert array.markers[0].action == Marker.DELETEALL
    seen = by_ns(array)["logs"]
    assert [m.id for m in seen] == [7] and seen[0].type == Marker.CYLINDER
    axis = rotation_from_quaternion(*(getattr(seen[0].pose.orientation, c) for c in "xyzw"))[:, 2]
    np.testing.assert_allclose(axis, rotation_from_rpy(0, 0, yaw)[:, 0], atol=1e-9)   # along the log
    assert (seen[0].scale.x, seen[0].scale.z) == (pytest.approx(0.25), pytest.approx(2.0))
    assert "logs" not in by_ns(scene.markers(12.5))   # older than frame_logs_s


def test_scene_shows_the_map_the_piles_and_the_grasp():
    scene = Scene(frame_logs_s=2.0)
    near = [make_log(3.0, 3.0, ident=2), make_log(3.4, 2.0, ident=3)]
    far = [make_log(8.0, 0.0, ident=4)]
    Cluster = T("loader_msgs/msg/LogCluster")
    Point = T("geometry_msgs/msg/Point")
    clusters = T("loader_msgs/msg/LogClusters")(header=codec.header(5.0, frames.BASE), clusters=[
        Cluster(id=0, centre=Point(x=3.2, y=2.5, z=0.15), distance_to_base=4.1, logs=near),
        Cluster(id=1, centre=Point(x=8.0, y=0.0, z=0.15), distance_to_base=8.0, logs=far)], target_index=0)
    scene.on_clusters(clusters)
    yard_map = T("loader_msgs/msg/YardMap")(
        header=codec.header(5.0, frames.BASE), logs=near + far, left=[make_log(6.0, -3.0, ident=9)],
        left_reasons=["missed 2 times"], sector_bearings=np.zeros(1), sector_seen=np.zeros(1),
        sector_clear=np.zeros(1, bool), area_clear=False)
    scene.on_yard_map(yard_map)
    grasp = T("loader_msgs/msg/Grasp")(
        header=codec.header(5.0, frames.BASE), position=Point(x=3.1, y=2.4, z=0.3), yaw=0.2, quality=0.8,
        image_x=0.0, image_y=0.0, image_angle=0.0, image_length=0.0, cluster_id=0, request_id=3)
    scene.on_grasp(grasp)
    shown = by_ns(scene.markers(6.0))
    assert sorted(m.id for m in shown["yard_map"]) == [2, 3, 4]
    assert [m.id for m in shown["yard_map_left"]] == [9]
    assert shown["yard_map_left_reasons"][0].text == "missed 2 times"
    target, other = sorted(shown["piles"], key=lambda m: m.id)
    assert target.color.r > target.color.b and other.color.b > other.color.r   # the target is orange
    assert target.scale.x / 2 > np.hypot(3.4 - 3.2, 2.0 - 2.5) + 1.0          # the disc covers its logs
    assert [m.text for m in shown["pile_labels"]] == ["pile 0: 2 logs (target)", "pile 1: 1 logs"]
    arrow = next(m for m in shown["grasp"] if m.type == Marker.ARROW)
    assert (arrow.points[-1].x, arrow.points[-1].y, arrow.points[-1].z) == (3.1, 2.4, 0.3)
    assert "q=0.80" in next(m for m in shown["grasp"] if m.type == Marker.TEXT_VIEW_FACING).text
    assert shown["bunk"] and shown["crane"]


def test_scene_refuses_what_it_cannot_show():
    scene = Scene(frame_logs_s=2.0, boxes=[])
    flat = make_log(3.0, 3.0)
    flat.pose.orientation.w = 0.0
    with pytest.raises(ValueError, match="no rotation"):
        scene.on_logs(log_array([flat]), now=0.0)
    with pytest.raises(ValueError, match="non-finite"):
        scene.on_logs(log_array([make_log(float("nan"), 0.0)]), now=0.0)
    clusters = T("loader_msgs/msg/LogClusters")(header=codec.header(0.0), clusters=[], target_index=0)
    with pytest.raises(ValueError, match="target 0 of 0"):
        scene.on_clusters(clusters)
    assert len(scene.markers(0.0).markers) == 1   # only the delete-all: nothing refused was kept


def test_settings_refuse_non_positive_rates():
    with pytest.raises(ValueError, match="tf_hz must be positive"):
        Settings(tf_hz=0.0)
    with pytest.raises(ValueError, match="frame_logs_s must be positive"):
        Settings(frame_logs_s=-1.0)


# --- the process

@pytest.mark.slow
def test_viz_service_publishes_tf_and_markers(zenoh_ns, wall_config):
    z = procs.session()
    try:
        _tf_sub, tfs = procs.typed_sub(z, "tf")
        _markers_sub, markers = procs.typed_sub(z, "markers")
        send_joints = procs.typed_pub(z, "joint_states")
        send_logs = procs.typed_pub(z, "logs")
        with procs.running("services.viz", "--config", str(wall_config), zsession=z) as proc:
            send_joints.wait_matched()
            send_logs.wait_matched()
            send_joints(joint_states(0.0, names=["slew"]))   # refused: the booms are missing
            procs.health_when(z, "viz", lambda h: h.malformed == 1)
            send_joints(joint_states(42.0))
            msg = procs.next_of(tfs, lambda m: codec.seconds(m.transforms[0].header.stamp) == pytest.approx(42.0))
            assert len(msg.transforms) == len(CraneTf().links)
            send_logs(log_array([make_log(4.0, 1.0, ident=5)]))
            shown = procs.next_of(markers, lambda m: "logs" in by_ns(m))
            assert [m.id for m in by_ns(shown)["logs"]] == [5] and by_ns(shown)["bunk"]
            health = procs.query_health(z, "viz")
            assert health.malformed == 1 and health.errors == 0 and proc.poll() is None
    finally:
        z.close()
