"""Lets pytest import the exporter's modules from this folder, and names every skipped test.

Each skip prints one line `SKIP <nodeid>: <reason>` in the terminal summary (also with -q), which the
CI script looks for: where ../shared is present, no test may skip.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))


def skip_reason(report):
    """The reason of a skipped test's report, on one line."""
    reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else str(report.longrepr)
    return " ".join(reason.removeprefix("Skipped: ").split())


def pytest_terminal_summary(terminalreporter):
    for report in terminalreporter.stats.get("skipped", []):
        terminalreporter.write_line(f"SKIP {report.nodeid}: {skip_reason(report)}")
