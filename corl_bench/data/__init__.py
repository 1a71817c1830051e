"""Offline datasets: the Minari-format store, builders and in-memory arrays."""
