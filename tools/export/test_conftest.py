"""conftest.py's summary: one `SKIP <nodeid>: <reason>` line per skipped test, nothing for the others."""

import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

CONFTEST = Path(__file__).resolve().parent / "conftest.py"
TESTS = """
import pytest

@pytest.fixture
def data():
    pytest.skip("fixture data\\nis absent")

def test_passes():
    pass

@pytest.mark.skipif(True, reason="../shared is absent")
def test_marked():
    pass

@pytest.mark.parametrize("k", [1, 2])
def test_inline(k):
    if k == 2:
        pytest.skip("k is 2")

def test_fixture(data):
    pass
"""


def test_every_skip_prints_one_line(tmp_path):
    shutil.copy(CONFTEST, tmp_path / "conftest.py")
    (tmp_path / "test_some.py").write_text(textwrap.dedent(TESTS))
    # A separate process with its output captured: its SKIP lines never reach this run's output.
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "test_some.py"]
    done = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=300)
    lines = done.stdout.splitlines()
    assert done.returncode == 0, done.stdout[-2000:]
    assert "2 passed, 3 skipped" in lines[-1]
    assert [line for line in lines if line.startswith("SKIP ")] == [
        "SKIP test_some.py::test_marked: ../shared is absent",
        "SKIP test_some.py::test_inline[2]: k is 2",
        "SKIP test_some.py::test_fixture: fixture data is absent",
    ]
