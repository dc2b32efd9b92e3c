"""Test-wide hooks: a failing test that used a real cell shows that cell's log."""

from __future__ import annotations

from collections.abc import Generator
from typing import Any

import pytest
from cellproc import Cell


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[Any]
                              ) -> Generator[None, Any, None]:
    """Attach the tail of ``agebot serve``'s log (alarms included) to a failed test's report,
    so that a failure in CI says what the cell saw."""
    outcome = yield
    report = outcome.get_result()
    if not report.failed:
        return
    for name, value in getattr(item, "funcargs", {}).items():
        if isinstance(value, Cell):
            try:
                report.sections.append((f"agebot serve log ({name})", value.log()))
            except OSError as exc:
                report.sections.append((f"agebot serve log ({name})", f"unreadable: {exc}"))
