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
