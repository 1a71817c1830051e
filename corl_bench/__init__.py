"""corl-bench: a benchmark harness for continual offline reinforcement learning."""

__version__ = "0.1.0"


def _register_envs() -> None:
    try:
        from corl_bench.envs.registration import register_envs
    except ImportError:  # gymnasium missing: nothing to register
        return
    register_envs()


_register_envs()
