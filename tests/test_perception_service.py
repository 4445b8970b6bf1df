"""The perception service as a real process over real Zenoh: joint states + an RGB-D frame in, logs out."""
import time

import numpy as np
import pytest

from schemas import codec
from tests import procs
from tests.test_perception_logs import render_frame, rgbd_message, truth_logs


def joint_state(t, slew):
    names = ["slew", "main_boom", "outer_boom", "telescope", "rotator"]
    return codec.msgtype("sensor_msgs/msg/JointState")(
        header=codec.header(t), name=names, position=np.array([slew, 1.1, -1.6, 0.13, 0.0]),
        velocity=np.zeros(5), effort=np.zeros(0))


@pytest.mark.slow
def test_perception_service_finds_logs_with_the_encoder_pose(zenoh_ns, wall_config):
    logs = truth_logs([(4.5, 0.4, 0.12, 0.6, 2.6, 0.24), (4.0, -1.2, 0.13, -0.4, 2.2, 0.26)])
    depth, *_ = render_frame(logs, slew=0.0)
    z = procs.session()
    try:
        logs_sub, found = procs.typed_sub(z, "logs")
        send_frame = procs.typed_pub(z, "crane_camera")
        send_joints = procs.typed_pub(z, "joint_states")
        with procs.running("services.perception", "--config", str(wall_config), zsession=z, timeout=60) as proc:
            # latest-only input: wait for each bad frame to be judged before the next one comes
            def malformed_reaches(n):
                procs.health_when(z, "perception", lambda h: h.malformed >= n, timeout=20)

            send_frame(rgbd_message(depth, t=1.0))          # no encoder reading yet: pose unknown
            malformed_reaches(1)
            arrived = procs.query_health(z, "perception").messages_in
            for k in range(6):
                send_joints(joint_state(9.8 + 0.1 * k, 0.0))
            # joint states are handled as they arrive, one after another: once the sixth has
            # arrived, the first five are in the history
            procs.health_when(z, "perception", lambda h: h.messages_in >= arrived + 6)
            bad = rgbd_message(depth, t=10.0)
            bad.info.width = 640
            send_frame(bad)                                   # CameraInfo does not fit the image
            malformed_reaches(2)
            time.sleep(1.1)   # malformed input is logged at most once a second per key
            send_frame(rgbd_message(np.full_like(depth, np.nan), t=10.0))   # stereo found nothing
            malformed_reaches(3)
            send_frame(rgbd_message(depth, t=10.0))
            out = found.get(timeout=20)
            assert out.header.stamp.sec == 10 and len(out.logs) == 2
            for i, centre in enumerate(logs.centres):
                nearest = min(out.logs, key=lambda l: np.hypot(l.pose.position.x - centre[0],
                                                              l.pose.position.y - centre[1]))
                assert np.hypot(nearest.pose.position.x - centre[0], nearest.pose.position.y - centre[1]) < 0.03
                assert abs(nearest.diameter - logs.diameters[i]) < 0.015
            assert found.empty()
            def in_motion(h):
                return int(h.detail.split("in_motion=")[1])
            moving = in_motion(procs.query_health(z, "perception"))
            for k in range(6):                                # the crane slews: a frame then is dropped
                send_joints(joint_state(10.1 + 0.1 * k, 0.04 * k))
            procs.health_when(z, "perception", lambda h: h.messages_in >= arrived + 15)
            send_frame(rgbd_message(depth, t=10.6))
            procs.health_when(z, "perception", lambda h: in_motion(h) > moving)
            for k in range(4):                                # at rest again
                send_joints(joint_state(10.7 + 0.1 * k, 0.2))
            procs.health_when(z, "perception", lambda h: h.messages_in >= arrived + 20)
            send_frame(rgbd_message(depth, t=11.0))
            assert found.get(timeout=20).header.stamp.sec == 11 and found.empty()
            health = procs.query_health(z, "perception")
            assert health.malformed == 3 and health.errors == 0 and proc.poll() is None
        assert "depth has no valid pixel" in proc.output
    finally:
        z.close()


@pytest.mark.parametrize("field, value", [("still_window_s", -0.1), ("still_tolerance", 0.0)])
def test_a_bad_still_setting_is_refused_by_name(field, value):
    from services.perception.settings import Settings
    with pytest.raises(ValueError, match="still_window_s must not be negative and still_tolerance must be positive"):
        Settings(**{field: value})


def test_joint_history_tells_a_crane_at_rest_from_one_moving():
    from services.perception.camera_pose import JointHistory
    history = JointHistory()
    assert not history.still(1.0, 0.3, 0.005)                     # nothing known
    history.add(joint_state(1.0, 0.0))
    assert history.still(1.0, 0.3, 0.005)                         # one reading: nothing moved
    for k in range(1, 6):
        history.add(joint_state(1.0 + 0.1 * k, 0.05 * k))            # slewing 0.5 rad/s
    assert not history.still(1.5, 0.3, 0.005)
    for k in range(1, 5):
        history.add(joint_state(1.5 + 0.1 * k, 0.25 + 0.001 * k))    # settling, within the tolerance
    assert not history.still(1.7, 0.3, 0.005)                     # 1.4 (0.20 rad) is in the window
    assert history.still(1.9, 0.3, 0.005)
