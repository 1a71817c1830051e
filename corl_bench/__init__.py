"""corl-bench: a benchmark harness for continual offline reinforcement learning."""

__version__ = "0.1.0"
