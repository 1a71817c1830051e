"""Offline learners: networks and their losses, independent of any continual strategy."""
