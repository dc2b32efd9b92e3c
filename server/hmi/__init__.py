"""The operator HMI (viser): a client of the public Zenoh API like any script.

:func:`run_hmi` is what ``agebot serve`` runs (through ``agebot hmi``); :func:`start_hmi` starts
it in the background for tests and tools.
"""

from __future__ import annotations

from server.hmi.app import HmiApp, run_hmi, start_hmi

__all__ = ["HmiApp", "run_hmi", "start_hmi"]
