"""Benchmarks: each module ``bench/<area>.py`` has ``run() -> list[dict]``."""
