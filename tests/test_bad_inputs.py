"""Every bad input the harness knows of: one line on stderr, exit code 2, nothing overwritten.

Each row prepares a situation (a fresh --out, a copy of a finished experiment, the same
with ``--force``, a copy whose job was interrupted, a corrupted file), runs the command,
and checks that the results directory (and the dataset store, where a row touches it) is
byte for byte as before.
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from corl_bench.cli import main

BASE = {"--methods": "finetune", "--seq": "cw3", "--preset": "smoke", "--seeds": "0"}
FLAGS = ["--no-progress", "--device", "cpu"]


@pytest.fixture(scope="module")
def finished(tmp_path_factory, cw3_smoke_data):
    out = tmp_path_factory.mktemp("finished") / "exp"
    assert main(["run", *sum(BASE.items(), ()), "--out", str(out), *FLAGS]) == 0
    return out


def _interrupted(out):
    """The job looks interrupted after its last task: --resume would continue its checkpoint."""
    status = out / "cw3" / "finetune" / "seed0" / "status.json"
    status.write_text(json.dumps({"status": "running"}))
    return out / "cw3" / "finetune" / "seed0" / "checkpoints" / "last.pt"


def _truncate_checkpoint(out, tmp_path):
    path = _interrupted(out)
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def _garble_checkpoint(out, tmp_path):
    path = _interrupted(out)
    data = bytearray(path.read_bytes())
    data[100:400] = bytes(300)
    path.write_bytes(bytes(data))


def _foreign_checkpoint(out, tmp_path):  # a pickle with a numpy object: weights_only refuses it
    import torch

    torch.save({"task_index": 0, "method": np.zeros(3)}, _interrupted(out))


def _corrupt_dataset(out, tmp_path, monkeypatch, private_roots, cw3_smoke_data):
    minari = tmp_path / "minari"
    shutil.copytree(private_roots / "minari", minari)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(minari))
    data = minari / cw3_smoke_data["hammer-v3"] / "data" / "main_data.hdf5"
    raw = bytearray(data.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    data.write_bytes(bytes(raw))
    return minari


def _mismatched_dataset(tmp_path):
    import h5py

    path = tmp_path / "five-d.hdf5"
    with h5py.File(path, "w") as handle:
        handle["observations"] = np.zeros((10, 5), np.float32)
        handle["actions"] = np.zeros((10, 4), np.float32)
        handle["rewards"] = np.zeros(10, np.float32)
        handle["terminals"] = np.zeros(10, bool)
    return path


def _damaged_file(tmp_path, damage: str):
    """A D4RL-format file for hammer-v3 (39-d / 4-d) with one kind of damage."""
    import h5py

    rows = 10
    arrays = {
        "observations": np.zeros((rows, 39), np.float32),
        "actions": np.zeros((rows, 4), np.float32),
        "rewards": np.zeros(rows, np.float32),
        "terminals": np.zeros(rows, bool),
    }
    path = tmp_path / f"{damage}.hdf5"
    if damage == "text":
        path.write_text("this is not HDF5\n")
        return path
    if damage == "half-flag":
        arrays["terminals"] = np.where(np.arange(rows) == 4, 0.5, 0.0).astype(np.float32)
    elif damage == "long-rewards":
        arrays["rewards"] = np.zeros(rows + 1, np.float32)
    elif damage == "no-rows":
        arrays = {key: value[:0] for key, value in arrays.items()}
    elif damage == "flat-observations":
        arrays["observations"] = np.zeros(rows, np.float32)
    elif damage == "nan-observation":
        arrays["observations"][3, 7] = np.nan
    elif damage == "inf-reward":
        arrays["rewards"][2] = np.inf
    with h5py.File(path, "w") as handle:
        for key, value in arrays.items():
            handle[key] = value
    if damage == "truncated":
        path.write_bytes(path.read_bytes()[:1000])
    return path


DAMAGED = {  # damage -> the expected text of the one line
    "text": "text.hdf5: not a readable HDF5 file",
    "truncated": "truncated.hdf5: not a readable HDF5 file",
    "half-flag": "half-flag.hdf5: terminals: float32 flag values other than 0 and 1",
    "long-rewards": "long-rewards.hdf5: rewards: has 11 rows, observations has 10",
    "no-rows": "no-rows.hdf5: observations: has no rows",
    "flat-observations": (
        "flat-observations.hdf5: observations: has shape (10,); expected (rows, dim)"
    ),
    "nan-observation": (
        "nan-observation.hdf5: observations: 1 rows hold NaN or inf (first at row 3)"
    ),
    "inf-reward": "inf-reward.hdf5: rewards: 1 rows hold NaN or inf (first at row 2)",
}


# (id, situation, changes to BASE, extra arguments, expected text of the one line)
ROWS = [
    (
        "unknown-method",
        "forced",
        {"--methods": "finetun"},
        [],
        "unknown method 'finetun'; valid: finetune",
    ),
    ("unknown-sequence", "forced", {"--seq": "cw4"}, [], "unknown sequence 'cw4'; valid: cw3"),
    ("unknown-preset", "forced", {"--preset": "quik"}, [], "unknown preset 'quik'; valid: quick"),
    (
        "unknown-set-key",
        "forced",
        {},
        ["--set", "learner.lrr=1"],
        "unknown key (in --set) 'learner.lrr'",
    ),
    ("set-without-value", "forced", {}, ["--set", "novalue"], "--set expects key=value"),
    (
        "wrong-type-number",
        "forced",
        {},
        ["--set", "learner.lr=abc"],
        "learner.lr (in --set) expects a number",
    ),
    (
        "wrong-type-integer",
        "forced",
        {},
        ["--set", "run.steps_per_task=2.5"],
        "expects an integer, got 2.5",
    ),
    (
        "wrong-type-list",
        "forced",
        {},
        ["--set", "learner.hidden=64"],
        "learner.hidden (in --set) expects a list",
    ),
    (
        "negative-steps",
        "forced",
        {},
        ["--set", "run.steps_per_task=-5"],
        "run.steps_per_task must be >= 1, got -5",
    ),
    (
        "zero-eval-episodes",
        "forced",
        {},
        ["--set", "run.eval_episodes=0"],
        "run.eval_episodes must be >= 1, got 0",
    ),
    (
        "zero-data-episodes",
        "forced",
        {},
        ["--set", "run.dataset_episodes=0"],
        "run.dataset_episodes must be >= 1",
    ),
    ("zero-lr", "forced", {}, ["--set", "learner.lr=0"], "learner.lr must be > 0"),
    (
        "infinite-lr",
        "forced",
        {},
        ["--set", "learner.lr=.inf"],
        "learner.lr must be a finite number, got inf",
    ),
    (
        "unknown-precision",
        "forced",
        {},
        ["--set", "run.precision=fp16"],
        "run.precision must be one of fp32, bf16, got 'fp16'",
    ),
    (
        "unknown-compile-mode",
        "forced",
        {},
        ["--set", "run.compile=fast"],
        "run.compile must be one of off, default",
    ),
    (
        "seeds-not-integers",
        "forced",
        {"--seeds": "a,b"},
        [],
        "--seeds expects integers like 0,1,2, got 'a,b'",
    ),
    ("seeds-negative", "forced", {"--seeds": "-1"}, [], "--seeds expects non-negative integers"),
    ("seeds-twice", "forced", {"--seeds": "0,1,0"}, [], "--seeds names a seed twice"),
    ("seeds-empty", "forced", {"--seeds": ","}, [], "--seeds needs at least one value"),
    ("seeds-empty-item", "forced", {"--seeds": "0,,1"}, [], "--seeds has an empty item in '0,,1'"),
    (
        "seeds-trailing-comma",
        "forced",
        {"--seeds": "0,1,"},
        [],
        "--seeds has an empty item in '0,1,'",
    ),
    (
        "seeds-underscore",
        "forced",
        {"--seeds": "1_0"},
        [],
        "--seeds expects integers like 0,1,2, got '1_0'",
    ),
    ("seeds-same-number", "forced", {"--seeds": "0,00"}, [], "--seeds names a seed twice: '0,00'"),
    (
        "methods-empty-item",
        "forced",
        {"--methods": "finetune,,separate"},
        [],
        "--methods has an empty item",
    ),
    (
        "methods-twice",
        "forced",
        {"--methods": "finetune,finetune"},
        [],
        "--methods names a method twice (finetune): 'finetune,finetune'",
    ),
    (
        "set-twice",
        "forced",
        {},
        ["--set", "learner.lr=1e-3", "--set", "learner.lr=2e-3"],
        "--set names learner.lr twice",
    ),
    (
        "source-not-a-string",
        "forced",
        {},
        ["--set", "data.sources.hammer-v3=[1, 2]"],
        "a dataset source is a path ending in .hdf5 / .h5 or a Minari id, got [1, 2]",
    ),
    *[
        (f"damaged-file-{damage}", f"damaged:{damage}", {}, [], text)
        for damage, text in DAMAGED.items()
    ],
    # a key a learner, strategy or alignment declares in its ``choices``: refused when the
    # config is resolved, before any job starts (not a job that fails when it builds its part)
    *[
        (
            f"bad-choice-{method}-{key}",
            "new",
            # vqcd aligns with QSA where the spaces differ (d4rl-m), not on cw3's one space
            {"--methods": method, "--seq": "d4rl-m" if key.startswith("alignment.") else "cw3"},
            ["--set", f"{key}=nonsense"],
            f"{key} must be one of {valid}, got 'nonsense'",
        )
        for method, key, valid in [
            ("finetune", "learner.activation", "leaky_relu, mish, relu, tanh"),
            ("l2m", "learner.activation", "gelu, gelu_new"),
            ("l2m", "learner.action_selection", "argmax, sample, mean"),
            ("l2m", "strategy.backbone", "first-task, pretrained"),
            ("vqcd", "learner.prediction", "epsilon, x0"),
            ("vqcd", "strategy.inverse_dynamics", "shared, per_task, frozen_after_first"),
            ("ewc", "strategy.fisher", "exact, sampled"),
            ("ewc", "strategy.mode", "sum, online"),
            ("vqcd", "alignment.aligned_states", "quantized, encoded"),
            ("finetune", "learner.optimizer_reset", "rebuild, moments"),
        ]
    ],
    ("jobs-zero", "new", {}, ["--jobs", "0"], "--jobs must be at least 1, got 0"),
    ("jobs-not-integer", "new", {}, ["--jobs", "two"], "argument --jobs: invalid int value: 'two'"),
    ("unknown-executor", "new", {}, ["--executor", "dask"], "unknown executor 'dask'"),
    ("address-without-ray", "new", {}, ["--address", "auto"], "--address is for --executor ray"),
    ("unknown-tracker", "new", {}, ["--tracker", "wandb"], "unknown tracker 'wandb'; valid: "),
    ("out-under-a-file", "under-file", {}, [], "is not writable"),
    ("out-is-a-file", "file", {}, [], "is a file, not a directory"),
    (
        "existing-results",
        "finished",
        {},
        [],
        "already holds results; add --resume to continue them or --force",
    ),
    (
        "resume-and-force",
        "finished",
        {},
        ["--resume", "--force"],
        "--resume and --force exclude each other",
    ),
    ("resume-without-out", "no-out", {}, ["--resume"], "--resume needs the --out directory"),
    (
        "corrupted-dataset",
        "corrupt-dataset",
        {},
        [],
        "is corrupted (main_data.hdf5 is missing or does not match",
    ),
    (
        "mismatched-dataset",
        "mismatched-dataset",
        {},
        [],
        "has observations 5-d / actions 4-d, but task hammer-v3 needs 39-d / 4-d",
    ),
    (
        "truncated-checkpoint",
        "truncated-checkpoint",
        {},
        ["--resume"],
        "checkpoints/last.pt cannot be read",
    ),
    (
        "garbled-checkpoint",
        "garbled-checkpoint",
        {},
        ["--resume"],
        "checkpoints/last.pt cannot be read",
    ),
    (
        "foreign-checkpoint",
        "foreign-checkpoint",
        {},
        ["--resume"],
        "checkpoints/last.pt cannot be read",
    ),
    (
        "checkpoint-of-another-config",
        "interrupted",
        {},
        ["--resume", "--set", "learner.lr=5e-4"],
        "was written with another config, seed, dataset or device",
    ),
    ("out-in-use", "locked", {}, ["--resume"], "is in use by pid"),
]


def _snapshot(root):
    if not root.exists():
        return None
    if root.is_file():
        return root.read_bytes()
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


@pytest.mark.parametrize(
    "situation, changes, extra, expected", [r[1:] for r in ROWS], ids=[r[0] for r in ROWS]
)
def test_bad_input_is_one_line_exit_2_and_overwrites_nothing(
    situation,
    changes,
    extra,
    expected,
    tmp_path,
    finished,
    monkeypatch,
    capfd,
    private_roots,
    cw3_smoke_data,
):
    out = tmp_path / "exp"
    watched = [out]
    if situation not in (
        "new",
        "under-file",
        "file",
        "no-out",
        "mismatched-dataset",
        "corrupt-dataset",
    ) and not situation.startswith("damaged:"):
        shutil.copytree(finished, out)
    if situation == "under-file":
        (tmp_path / "plain.txt").write_text("x")
        out = tmp_path / "plain.txt" / "exp"
    elif situation == "file":
        out.write_text("not a directory")
    elif situation == "truncated-checkpoint":
        _truncate_checkpoint(out, tmp_path)
    elif situation == "garbled-checkpoint":
        _garble_checkpoint(out, tmp_path)
    elif situation == "foreign-checkpoint":
        _foreign_checkpoint(out, tmp_path)
    elif situation == "interrupted":
        _interrupted(out)
    elif situation == "locked":  # a live process (the one that started this test) holds the --out
        import os
        import socket

        from corl_bench.lock import LOCK_NAME, process_start

        _interrupted(out)
        holder = {
            "host": socket.gethostname(),
            "pid": os.getppid(),
            "started": process_start(os.getppid()),
        }
        (out / LOCK_NAME).write_text(json.dumps(holder))
    elif situation == "corrupt-dataset":
        watched.append(_corrupt_dataset(out, tmp_path, monkeypatch, private_roots, cw3_smoke_data))
    elif situation == "mismatched-dataset":
        extra = ["--set", f"data.sources.hammer-v3={_mismatched_dataset(tmp_path)}"]
    elif situation.startswith("damaged:"):
        extra = [
            "--set",
            f"data.sources.hammer-v3={_damaged_file(tmp_path, situation.split(':')[1])}",
        ]
    if situation == "forced":  # --force: even so, a bad input deletes nothing
        extra = [*extra, "--force"]
    args = {**BASE, **changes}
    argv = ["run", *sum(args.items(), ()), *FLAGS, *extra]
    if situation != "no-out":
        argv += ["--out", str(out)]
    before = [_snapshot(path) for path in watched]
    capfd.readouterr()
    assert main(argv) == 2
    captured = capfd.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith("corl-bench: error: ") and expected in lines[0], lines[0]
    assert [_snapshot(path) for path in watched] == before, "a bad input changed files"


def test_a_tuning_study_resumed_with_other_options_is_refused(tmp_path, monkeypatch, capfd):
    import optuna
    from optuna.storages.journal import JournalFileBackend

    monkeypatch.chdir(tmp_path)
    journal = tmp_path / "results" / "tuning" / "s.journal"
    journal.parent.mkdir(parents=True)
    storage = optuna.storages.JournalStorage(JournalFileBackend(str(journal)))
    study = optuna.create_study(study_name="s", storage=storage, direction="maximize")
    study.set_user_attr(
        "budget",
        {
            "trials": 2,
            "preset": "smoke",
            "tuning_seeds": [10000],
            "fixed": [],
            "forgetting_penalty": 0.0,
            "sequence": "cw3",
        },
    )
    before = journal.read_bytes()
    capfd.readouterr()
    assert (
        main(
            [
                "tune",
                "--method",
                "finetune",
                "--seq",
                "cw3",
                "--trials",
                "3",
                "--preset",
                "quick",
                "--study",
                "s",
                "--no-progress",
            ]
        )
        == 2
    )
    lines = capfd.readouterr().err.strip().splitlines()
    assert (
        len(lines) == 1 and "study 's'" in lines[0] and "preset 'smoke' (now 'quick')" in lines[0]
    ), lines
    assert journal.read_bytes() == before


@pytest.mark.parametrize(
    "assignment, expected",
    [
        ("learner.lr=1e-3", "--set learner.lr: is a key of finetune's search space"),
        ("learner.nosuchkey=1", "learner.nosuchkey"),
    ],
)
def test_a_tuning_budget_setting_that_cannot_hold_is_one_line_exit_2(
    assignment, expected, tmp_path, monkeypatch, capfd
):
    """``tune --set`` fixes a setting for every trial (the per-trial budget): one that the
    study itself tunes, or one the card does not have, stops before any trial or journal."""
    monkeypatch.chdir(tmp_path)
    capfd.readouterr()
    argv = ["tune", "--method", "finetune", "--seq", "cw3", "--trials", "1", "--set", assignment]
    assert main([*argv, "--no-progress"]) == 2
    lines = capfd.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and expected in lines[0], lines
    assert not (tmp_path / "results").exists()
