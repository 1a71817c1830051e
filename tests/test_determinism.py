"""Same seed on CPU gives byte-identical results files."""

from __future__ import annotations

from corl_bench.config import resolve_config
from corl_bench.protocol.driver import load_datasets, run_method

# one evaluation episode on one env at each task's end: determinism does not depend on how
# much is evaluated (an evaluation is most of a smoke run's time)
SHORT = ["run.steps_per_task=30", "run.eval_every=0", "run.eval_episodes=1", "run.num_envs=1"]


def _run(cw3, ids, data, path, method="finetune", seed=0):
    config = resolve_config(method, cw3, "smoke", SHORT)
    run_method(method, cw3, seed, config, data, ids, path, progress=False)
    return (path / "matrix.csv").read_bytes(), (path / "curves.csv").read_bytes()


def test_same_seed_gives_identical_matrix_and_curves(cw3, cw3_smoke_data, tmp_path):
    data = load_datasets(cw3, cw3_smoke_data)
    first = _run(cw3, cw3_smoke_data, data, tmp_path / "a")
    second = _run(cw3, cw3_smoke_data, data, tmp_path / "b")
    assert first == second
    # curves carry mean returns to 6 decimals, so a different seed really does change them
    other = _run(cw3, cw3_smoke_data, data, tmp_path / "c", seed=1)
    assert other[1] != first[1]


def test_skipping_unseen_tasks_leaves_every_evaluated_cell_and_the_training_unchanged(
    cw3, cw3_smoke_data, tmp_path
):
    """run.eval_unseen false (the quick preset's): R's upper triangle is nan and absent from
    the curves, and everything else is exactly what the full evaluation gives (evaluations
    draw from their own seeded streams, so skipping some changes nothing else)."""
    import numpy as np

    from corl_bench.metrics import average_performance, backward_transfer, forgetting
    from corl_bench.results import read_matrix

    data = load_datasets(cw3, cw3_smoke_data)
    runs = {}
    for unseen in (True, False):
        config = resolve_config(
            "finetune",
            cw3,
            "smoke",
            [*SHORT, f"run.eval_unseen={str(unseen).lower()}"],
        )
        path = tmp_path / str(unseen)
        run_method("finetune", cw3, 0, config, data, cw3_smoke_data, path, progress=False)
        runs[unseen] = (
            read_matrix(path / "matrix.csv"),
            (path / "curves.csv").read_text().splitlines(),
        )
    (last_all, best_all, _), curves_all = runs[True]
    (last_seen, best_seen, _), curves_seen = runs[False]
    lower = np.tril(np.ones_like(last_all, dtype=bool))
    for full, seen in ((last_all, last_seen), (best_all, best_seen)):
        assert np.isfinite(full).all()
        np.testing.assert_array_equal(seen[lower], full[lower])
        assert np.isnan(seen[~lower]).all()
    for metric in (average_performance, forgetting, backward_transfer):
        assert metric(last_seen) == metric(last_all)
    header = curves_all[0].split(",")
    phase, task = header.index("phase"), header.index("eval_task")
    kept = [
        row for row in curves_all[1:] if int(row.split(",")[task]) <= int(row.split(",")[phase])
    ]
    assert curves_seen[1:] == kept


def test_async_evaluation_envs_give_the_same_results(cw3, cw3_smoke_data, tmp_path, monkeypatch):
    """run.async_envs steps the evaluation envs in worker processes (gymnasium's
    AsyncVectorEnv); the episodes are seeded per episode, so the results are byte-identical
    to the in-process envs'."""
    import gymnasium as gym

    from corl_bench.protocol import evaluator

    built = []

    def recording(task, num_envs, asynchronous=False):
        venv = make_vector_env(task, num_envs, asynchronous)
        built.append(type(venv))
        return venv

    make_vector_env = evaluator.make_vector_env
    monkeypatch.setattr(evaluator, "make_vector_env", recording)
    data = load_datasets(cw3, cw3_smoke_data)
    files = {}
    for asynchronous in (False, True):
        config = resolve_config(
            "finetune", cw3, "smoke", [f"run.async_envs={str(asynchronous).lower()}"]
        )
        path = tmp_path / str(asynchronous)
        run_method("finetune", cw3, 0, config, data, cw3_smoke_data, path, progress=False)
        files[asynchronous] = (path / "matrix.csv").read_bytes(), (path / "curves.csv").read_bytes()
    assert built == [gym.vector.SyncVectorEnv] * 3 + [gym.vector.AsyncVectorEnv] * 3  # one per task
    assert files[True] == files[False]
