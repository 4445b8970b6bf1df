"""The yard's grapple-frame harvest (sim/grapple_harvest.py): which frames are kept and how they
are labelled (the wiring through processes is in tests/test_yard_job.py)."""
import numpy as np
import zenoh

from schemas import codec
from sim.grapple_harvest import FaceWindows, Harvest, nearest, samples


def test_frames_are_kept_from_a_face_motions_end_until_the_next_request():
    w = FaceWindows()
    w.on_request(1, "grasp", 0.0)
    w.on_status(1, "done", 5.0)                  # a grasp's end opens nothing
    assert not w.inside(6.0)
    w.on_request(2, "face", 10.0)
    assert not w.inside(11.0)                    # still turning
    w.on_status(2, "done", 13.0)
    assert w.inside(13.5) and w.inside(20.0)
    w.on_request(3, "unload", 16.0)              # carried away
    assert w.inside(14.0) and not w.inside(16.5)
    w.on_request(4, "face", 30.0)
    w.on_status(4, "refused", 30.1)              # a refused turn opens nothing
    assert not w.inside(31.0)


def test_nearest_takes_the_closest_reading_within_the_gap_only():
    times, values = [1.0, 2.0, 3.0], ["a", "b", "c"]
    assert nearest(times, values, 2.2, 0.5) == "b" and nearest(times, values, 2.6, 0.5) == "c"
    assert nearest(times, values, 3.6, 0.5) is None and nearest([], [], 1.0, 0.5) is None


def test_samples_pair_frames_with_their_labels_and_the_truth_count():
    w = FaceWindows()
    w.on_request(7, "face", 0.0)
    w.on_status(7, "done", 1.0)
    w.on_request(8, "unload", 3.0)
    image = np.zeros((4, 4, 3), np.uint8)
    depth = np.ones((4, 4), np.float32)
    frames = {0.8: (image, depth), 1.2: (image, depth), 1.6: (image, depth), 2.0: (image, depth), 3.4: (image, depth)}
    labels = {t: np.full((4, 4), 2, np.uint8) for t in (0.8, 1.2, 2.0, 3.4)}      # 1.6 lost its labels
    truths = ([1.0, 1.25, 1.9], [(2, 10.0), (2, 11.0), (1, 20.0)])
    data = samples(frames, labels, truths, w, max_gap_s=0.25)
    # 0.8 before the turn ended, 1.6 without labels, 3.4 after the unload request: left out
    assert data["count"].tolist() == [2, 1] and data["opening_cm"].tolist() == [11.0, 20.0]
    assert data["rgb"].shape == (2, 4, 4, 3) and data["facing"].all() and data["labels"].dtype == np.uint8
    assert samples({}, {}, truths, w) is None


def test_a_malformed_payload_is_counted_and_skipped_and_the_harvest_goes_on(tmp_path, capsys):
    session = zenoh.open(zenoh.Config())
    try:
        harvest = Harvest(session)
        harvest.receive("motion_request", b"not cdr")
        status = codec.msgtype("loader_msgs/msg/MotionStatus")(
            header=codec.header(2.0), request_id=5, action="face", phase="done", state="done", reason="")
        harvest.receive("motion_status", codec.encode(status).tobytes())
        assert harvest.malformed == {"motion_request": 1} and "motion_request" in harvest.last_error
        assert harvest.write(tmp_path / "none.npz") == 0 and not (tmp_path / "none.npz").exists()
        assert "malformed messages skipped {'motion_request': 1}" in capsys.readouterr().out
    finally:
        session.close()
