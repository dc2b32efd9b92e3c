"""Test-wide hooks: Hypothesis profiles; a failing test that used a real cell shows its log.

The property tests draw the same examples on every run (profile ``ci``, the default), so that
``make test`` on a clean clone checks exactly what passed here. To explore new examples, run
them with ``HYPOTHESIS_PROFILE=explore`` (random draws, failures kept in ``.hypothesis``):
``HYPOTHESIS_PROFILE=explore make test ARGS=tests/test_planning_interpolator.py``.
"""

from __future__ import annotations

import os
from collections.abc import Generator
from typing import Any

import pytest
from cellproc import Cell
from hypothesis import settings

settings.register_profile("ci", derandomize=True, database=None)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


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


@pytest.fixture
def broken_envelope(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every path table the interpolator plans in the test gets a brake envelope B = 0 (a
    planner defect, on purpose): no feed step is ever safe, the feed stalls."""
    import dataclasses

    import numpy as np

    from agebot_core.planning import lookahead

    real = lookahead.build_table

    def broken(*args: Any, **kwargs: Any) -> Any:
        table = real(*args, **kwargs)
        return dataclasses.replace(table, brake=np.zeros_like(table.brake))

    monkeypatch.setattr(lookahead, "build_table", broken)
