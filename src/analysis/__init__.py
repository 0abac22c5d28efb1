"""Measurements that explain the results; not DVC stages (python -m src.analysis.<name>)."""
