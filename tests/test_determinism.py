"""Same seed on CPU gives byte-identical results files."""

from __future__ import annotations

from corl_bench.config import resolve_config
from corl_bench.protocol.driver import load_datasets, run_method


def _run(cw3, ids, data, path, method="finetune", seed=0):
    config = resolve_config(method, cw3, "smoke", ["run.steps_per_task=30", "run.eval_every=15"])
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
