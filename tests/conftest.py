import os
import pickle
import sys
import uuid
from pathlib import Path

import pytest
from filelock import FileLock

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


@pytest.fixture(scope="session")
def once_per_run(tmp_path_factory):
    """once_per_run(name, compute): compute() once for the whole run, its value shared by the
    xdist workers (pickled in the run's common temp folder): a module fixture is otherwise built
    again by every worker that runs one of its tests (50 yards, or every service started with a
    bad setting, took 10-14 s each)."""
    root = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        root = root.parent

    def once(name: str, compute):
        path = root / f"{name}.pickle"
        with FileLock(f"{path}.lock"):
            if path.exists():
                return pickle.loads(path.read_bytes())
            value = compute()
            path.write_bytes(pickle.dumps(value))
            return value
    return once
