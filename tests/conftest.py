import sys
import uuid
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


@pytest.fixture
def zenoh_ns(monkeypatch):
    """A Zenoh namespace of this test's own, inherited by the processes it starts."""
    ns = f"test-{uuid.uuid4().hex[:10]}"
    monkeypatch.setenv("LOADER_ZENOH_NAMESPACE", ns)
    return ns


@pytest.fixture
def wall_config(tmp_path, monkeypatch):
    """config/sim.toml with the wall clock (no plant needed), as $LOADER_CONFIG."""
    text = (ROOT / "config" / "sim.toml").read_text()
    text = text.replace('source = "sim"', 'source = "wall"')
    path = tmp_path / "wall.toml"
    path.write_text(text)
    monkeypatch.setenv("LOADER_CONFIG", str(path))
    return path


# The longest tests (--durations on an idle 2-core machine), longest first. They start the
# collection, so that under `--dist worksteal` one worker runs them one after another from the
# start while the other takes the short tests and steals from the first one's tail. Two whole
# stacks at once on two cores starve each other: with one test at the head of each worker's share
# the suite took longer (408 s against 330 s) and a restarted service missed its 60 s to come back.
LONGEST_FIRST = (
    "tests/test_yard_job.py::",                                                             # 124 s
    "tests/test_loading_restart.py::",                                                      # 98 s
    "tests/test_process_replay.py::test_case_reproduces_its_recorded_outputs[coordinator]",  # 38 s
)


def _rank(item) -> int:
    return next((i for i, prefix in enumerate(LONGEST_FIRST) if item.nodeid.startswith(prefix)), len(LONGEST_FIRST))


def pytest_collection_modifyitems(config, items):
    items.sort(key=_rank)   # stable: the rest keep their order
