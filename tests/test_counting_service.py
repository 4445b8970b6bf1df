"""The counting service as a real process over real Zenoh, with the shipped weights."""

import numpy as np
import pytest

from models.counting.branch import COUNT_CLASSES
from models.counting.pipeline import WEIGHTS_DIR
from schemas import codec
from tests import procs

SAMPLES = WEIGHTS_DIR.parent / "samples.npz"   # a few held-out plant frames with their truth


def rgbd_frame(rgb, depth, t, rgb_encoding="rgb8"):
    h, w = depth.shape
    return codec.msgtype("loader_msgs/msg/RgbdFrame")(
        header=codec.header(t, "camera_optical_frame"),
        rgb=codec.image_from_array(rgb, rgb_encoding, t), depth=codec.image_from_array(depth, "32FC1", t),
        info=codec.camera_info(w, h, 100.0, 100.0, (w - 1) / 2, (h - 1) / 2, t))


@pytest.mark.slow
def test_counting_service_answers_frames_and_refuses_malformed_ones(zenoh_ns, wall_config):
    samples = np.load(SAMPLES)
    z = procs.session()
    try:
        sub, inbox = procs.typed_sub(z, "grapple_state")
        send = procs.typed_pub(z, "grapple_camera")
        with procs.running("services.counting", zsession=z, timeout=60) as proc:
            good_rgb, good_depth = samples["rgb"][0], samples["depth"][0]
            malformed = [
                rgbd_frame(good_rgb, good_depth, 1.0, rgb_encoding="bgr8"),
                rgbd_frame(good_rgb[:64, :64], good_depth[:64, :64], 2.0),
                rgbd_frame(good_rgb, np.full_like(good_depth, np.nan), 3.0),
            ]
            for k, msg in enumerate(malformed, 1):   # one at a time: the service keeps only the newest
                send(msg)
                procs.health_when(z, "counting", lambda h, k=k: h.malformed == k)
            answers, right = [], 0
            for i in range(len(samples["count"])):
                send(rgbd_frame(samples["rgb"][i], samples["depth"][i], 10.0 + i))
                state = inbox.get(timeout=15)
                answers.append(state)
                right += state.log_count == samples["count"][i]
            assert inbox.empty()
            # Every answer is stamped like the frame it answers and carries a full distribution.
            for i, state in enumerate(answers):
                assert codec.seconds(state.header.stamp) == pytest.approx(10.0 + i)
                assert len(state.count_probabilities) == COUNT_CLASSES
                assert state.count_probabilities.sum() == pytest.approx(1.0)
                assert 0.0 <= state.opening_confidence <= 1.0
            assert right >= len(answers) - 1, [a.log_count for a in answers]
            errors = np.abs([a.opening_cm - o for a, o in zip(answers, samples["opening_cm"])])
            # the README's Table 5.1 figures: RMSE 3.5 cm empty .. 8.2 cm with 3 logs
            assert np.median(errors) < 3.5 and np.sqrt(np.mean(errors ** 2)) < 8.2, errors
            # the answer goes out before the counter moves: wait for the counter, not race it
            health = procs.health_when(z, "counting", lambda h: h.messages_out >= len(answers))
            assert health.malformed == 3 and health.messages_out == len(answers)
            assert proc.poll() is None
    finally:
        z.close()
