"""Simulated servo drives: PMSM cascade model, CiA 402 state machine, monitoring, drive process."""
