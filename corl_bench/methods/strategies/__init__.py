"""Continual strategies: what happens to the learner between and across tasks."""
