"""L2M pre-training: sources never share a behaviour policy with the sequence, the cached
backbone is what the run loads (frozen), built from the run's own config with L2M's optimizer
and schedule, under a key that changes with every setting that changes the backbone."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
import torch

from corl_bench.config import resolve_config
from corl_bench.errors import UsageError
from corl_bench.methods.catalog import create_method
from corl_bench.methods.learners.dt import DecisionTransformerLearner
from corl_bench.pretraining import (
    CW10,
    backbone_file,
    backbone_key,
    default_source,
    disjoint_levels,
    overlap,
    pretraining_sequence,
    resolve_backbone,
    warmup_cosine,
)
from corl_bench.sequences import get_sequence


def test_mt40_is_mt50_minus_cw10():
    cw10 = get_sequence("cw10")
    mt40 = pretraining_sequence("mt40", cw10)
    assert len(mt40.tasks) == 40
    assert not set(mt40.task_names) & set(cw10.task_names)
    assert set(CW10) == set(cw10.task_names)


def test_d4rl_pretraining_never_uses_the_evaluation_level():
    d4rl = get_sequence("d4rl-m")
    levels = {t.quality for t in pretraining_sequence("d4rl-disjoint-levels", d4rl).tasks}
    assert "medium" not in levels and levels


def test_pretraining_sources_share_no_behaviour_policy_with_the_sequence():
    d4rl_m = get_sequence("d4rl-m")
    assert default_source(d4rl_m) == "d4rl-disjoint-levels"
    # medium-replay ends with the medium snapshot's own rollouts; medium-expert holds them too
    assert disjoint_levels(d4rl_m, "medium") == ["random", "expert"]
    source = pretraining_sequence("d4rl-disjoint-levels", d4rl_m)
    assert {t.quality for t in source.tasks} == {"random", "expert"} and len(source.tasks) == 6
    assert not overlap(source, d4rl_m, "medium")
    # medium-replay holds SAC's random warm-up: random is out, expert stays
    assert disjoint_levels(get_sequence("d4rl-mr"), "medium-replay") == ["expert"]
    assert disjoint_levels(get_sequence("d4rl-me"), "medium-expert") == ["random"]
    # full-replay holds every snapshot and the warm-up: nothing of these envs is disjoint
    with pytest.raises(UsageError, match="no quality level"):
        pretraining_sequence("d4rl-disjoint-levels", get_sequence("d4rl-fr"))
    for bad in (
        "d4rl-other-levels",
        "d4rl-levels:medium-replay",
        "d4rl-levels:random,medium-expert",
    ):
        with pytest.raises(UsageError, match="shares behaviour policies"):
            pretraining_sequence(bad, d4rl_m)
    with pytest.raises(UsageError, match="shares behaviour policies"):
        pretraining_sequence("d4rl-levels:expert", get_sequence("d4rl-fr"))
    assert [t.quality for t in pretraining_sequence("d4rl-levels:expert", d4rl_m).tasks] == [
        "expert"
    ] * 3
    with pytest.raises(UsageError, match="quality level"):
        pretraining_sequence("d4rl-levels:superb", d4rl_m)
    with pytest.raises(UsageError, match="MuJoCo"):
        pretraining_sequence("d4rl-disjoint-levels", get_sequence("cw3"))
    # a run that overrides the quality is checked at its own quality
    with pytest.raises(UsageError, match="shares behaviour policies"):
        pretraining_sequence("d4rl-levels:random", d4rl_m, quality="medium-replay")


def test_backbone_key_changes_with_every_setting_that_changes_the_backbone():
    seq = get_sequence("d4rl-m")
    base = resolve_config("l2m", seq, "smoke", ["strategy.backbone=pretrained"])
    key = backbone_key("l2m", "d4rl-disjoint-levels", base, seq)

    def key_with(*assignments):
        config = resolve_config("l2m", seq, "smoke", ["strategy.backbone=pretrained", *assignments])
        return backbone_key("l2m", "d4rl-disjoint-levels", config, seq)

    acting = DecisionTransformerLearner.evaluation_only
    changes = [f"learner.{k}={_other(v)}" for k, v in base["learner"].items() if k not in acting]
    changes += [f"alignment.{k}={_other(v)}" for k, v in base["alignment"].items()]
    changes += [
        "run.pretrain_steps=21",
        "run.dataset_transitions=3000",
        "run.precision=bf16",
        "strategy.pretrain_lr=2e-4",
        "strategy.pretrain_weight_decay=0.1",
        "strategy.pretrain_warmup_steps=7",
        "strategy.pretrain_lr_min=1e-5",
    ]
    assert len(changes) > 15
    for change in changes:
        assert key_with(change) != key, change
    assert backbone_key("l2m", "d4rl-levels:expert", base, seq) != key
    assert backbone_key("l2m", "d4rl-disjoint-levels", base, seq, limit=2) != key
    # unrelated to the backbone: continual-phase, evaluation and pool settings
    for same in (
        "run.eval_episodes=3",
        "run.steps_per_task=30",
        "run.num_envs=1",
        "strategy.pool_size=5",
        "strategy.rank=4",
        "strategy.pull_coefficient=0.1",
        "learner.target_return.hopper=1.0",
        "learner.action_selection=mean",  # how the DT acts, not what it learns
    ):
        assert key_with(same) == key, same


def _other(value):
    if isinstance(value, bool):
        return str(not value).lower()
    if isinstance(value, (int, float)):
        return value + 1
    if value is None:
        return 17
    if isinstance(value, str):
        return {"lower": "center", "output": "input", "gelu": "gelu_new"}.get(value, value + "x")
    return value


def test_warmup_cosine_is_l2ms_sequential_schedule():
    param = torch.nn.Parameter(torch.zeros(1))
    optimizer = torch.optim.AdamW([param], lr=1e-3)
    warmup, total = 5, 20
    schedule = torch.optim.lr_scheduler.SequentialLR(
        optimizer,
        [
            torch.optim.lr_scheduler.LambdaLR(optimizer, lambda s: min((s + 1) / warmup, 1)),
            torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=total, eta_min=1e-6),
        ],
        milestones=[warmup],
    )
    expected = []
    for _ in range(total):
        expected.append(optimizer.param_groups[0]["lr"])
        optimizer.step()
        schedule.step()
    ours = [warmup_cosine(s, total, warmup, 1e-3, 1e-6) for s in range(total)]
    assert ours == pytest.approx(expected, rel=1e-9)


def test_run_pretrains_what_it_lacks_and_loads_it_frozen(cw3, monkeypatch):
    torch.set_num_threads(1)
    import corl_bench.pretraining as pretraining
    from corl_bench.methods.composed import ComposedMethod

    real = pretraining.pretrain
    monkeypatch.setattr(pretraining, "pretrain", lambda *a, **k: real(*a, **{**k, "limit": 2}))
    seen = []
    train_steps = ComposedMethod.train_steps

    def recording(self, steps):
        seen.append(
            (
                type(self.optimizer),
                [g["lr"] for g in self.optimizer.param_groups],
                [g["weight_decay"] for g in self.optimizer.param_groups],
            )
        )
        return train_steps(self, steps)

    monkeypatch.setattr(ComposedMethod, "train_steps", recording)
    # the run's own --set reaches pre-training (a narrower learner than the preset's)
    config = resolve_config(
        "l2m",
        cw3,
        "smoke",
        ["strategy.backbone=pretrained", "learner.hidden=16", "strategy.pretrain_warmup_steps=5"],
    )
    resolve_backbone("l2m", config, cw3, "smoke", progress=False)
    path = backbone_file("l2m", "mt40", config, cw3, limit=2)
    assert config["strategy"]["backbone_path"] == str(path) and path.exists()
    assert (
        config["provenance"]["backbone"]["tasks"][:2]
        == pretraining_sequence("mt40", cw3, 2).task_names
    )
    assert config["provenance"]["backbone"]["settings"]["learner"]["hidden"] == 16
    method = create_method(config, cw3, seed=0)
    saved = torch.load(path, weights_only=True)
    assert saved["embed_state.weight"].shape[0] == 16
    learner = method.strategy.learner
    loaded = learner.backbone_state_dict()
    assert all(torch.equal(saved[k], loaded[k]) for k in saved)
    assert not any(p.requires_grad for _, p in learner.backbone_named_parameters())
    # L2M's optimizer: AdamW, decay on Linear weights only, warm-up then cosine to 1e-6
    steps = int(config["run"]["pretrain_steps"])
    assert len(seen) == steps and all(kind is torch.optim.AdamW for kind, _, _ in seen)
    assert seen[0][2] == [1e-2, 0.0]
    lr = float(config["strategy"]["pretrain_lr"])
    assert [s[1][0] for s in seen] == pytest.approx(
        [warmup_cosine(i, steps, 5, lr, 1e-6) for i in range(steps)]
    )
    assert seen[0][1][0] == pytest.approx(lr / 5) and seen[4][1][0] == pytest.approx(lr)


def test_corl_bench_run_pretrains_from_the_runs_config_and_its_jobs_load_it(
    tmp_path, monkeypatch, capsys
):
    import yaml

    import corl_bench.pretraining as pretraining
    from corl_bench.cli import main

    real = pretraining.pretrain
    calls = []

    def limited(*args, **kwargs):
        calls.append(kwargs.get("config"))
        return real(*args, **{**kwargs, "limit": 2})

    monkeypatch.setattr(pretraining, "pretrain", limited)
    from corl_bench.config import resolve_config
    from corl_bench.data import store
    from corl_bench.data.builders import task_dataset_id
    from corl_bench.sequences import get_sequence

    # 3 episodes per task, a size no other test builds: the pre-training's datasets are
    # always built here, whichever tests ran before in this process
    cw3 = get_sequence("cw3")
    size = resolve_config("l2m", cw3, "smoke", ["run.dataset_episodes=3"])["run"]
    to_build = [
        t.name
        for t in pretraining.pretraining_sequence("mt40", cw3, 2).tasks
        if not store.exists(task_dataset_id(t, t.quality or "expert", size))
    ]
    assert len(to_build) == 2
    out = tmp_path / "exp"
    code = main(
        [
            "run",
            "--methods",
            "l2m",
            "--seq",
            "cw3",
            "--preset",
            "smoke",
            "--seeds",
            "0",
            "--set",
            "strategy.backbone=pretrained",
            "--set",
            "learner.hidden=8",
            "--set",
            "run.steps_per_task=2",
            "--set",  # one evaluation episode on one env, of seen tasks: what is checked is
            "run.eval_episodes=1",  # the backbone
            "--set",
            "run.num_envs=1",
            "--set",
            "run.eval_unseen=false",
            "--set",
            "run.dataset_episodes=3",
            "--out",
            str(out),
            "--no-progress",
            "--device",
            "cpu",
        ]
    )
    assert code == 0
    assert (
        len(calls) == 1 and calls[0]["learner"]["hidden"] == 8
    )  # the run's own config, --set included
    config = yaml.safe_load((out / "cw3" / "l2m" / "seed0" / "config.yaml").read_text())
    path = config["strategy"]["backbone_path"]
    assert path and torch.load(path, weights_only=True)["embed_state.weight"].shape[0] == 8
    # pre-training is long work: on a stderr that is no terminal it logs its start, its
    # steps and its end, before the job starts
    lines = [
        line for line in capsys.readouterr().err.splitlines() if line.startswith("[corl-bench ")
    ]
    start = next(i for i, line in enumerate(lines) if "pre-train l2m on mt40: 2 tasks," in line)
    steps = [
        i for i, line in enumerate(lines) if re.search(r"pre-train l2m step \d+/\d+ loss=", line)
    ]
    end = next(i for i, line in enumerate(lines) if "pre-train l2m end: " in line)
    job = next(i for i, line in enumerate(lines) if "l2m seed0 start:" in line)
    assert start < min(steps, default=end) and max(steps, default=start) < end < job, lines
    # and each pre-training dataset it has to build gets a line before and after, as run's do
    built = [
        line.split("data build ", 1)[1].split(" ")[0]
        for line in lines[start:end]
        if "data build " in line
    ]
    assert built == to_build, lines
    assert sum("data built " in line for line in lines[start:end]) == len(to_build)
    assert Path(path).name in lines[end]


@pytest.mark.parametrize(
    "source, seq, expected",
    [
        ("d4rl-other-levels", "d4rl-m", "shares behaviour policies with d4rl-m's medium data"),
        ("d4rl-levels:medium-replay", "d4rl-m", "Hopper-v5 step_220000.pt"),
        ("d4rl-levels:bogus", "d4rl-m", "unknown quality level 'bogus'"),
        ("d4rl-disjoint-levels", "d4rl-fr", "no quality level of hopper, walker2d, halfcheetah"),
        ("imagenet", "d4rl-m", "unknown pre-training source 'imagenet'"),
    ],
)
def test_a_refused_source_is_one_line_exit_2(source, seq, expected, capfd):
    from corl_bench.cli import main

    capfd.readouterr()
    assert (
        main(
            [
                "pretrain",
                "--method",
                "l2m",
                "--on",
                source,
                "--seq",
                seq,
                "--preset",
                "smoke",
                "--no-progress",
            ]
        )
        == 2
    )
    lines = capfd.readouterr().err.strip().splitlines()
    assert (
        len(lines) == 1 and lines[0].startswith("corl-bench: error: ") and expected in lines[0]
    ), lines


def test_an_interrupted_pretraining_resumes_to_the_backbone_of_an_uninterrupted_one(
    cw3, monkeypatch
):
    torch.set_num_threads(1)
    import corl_bench.pretraining as pretraining
    from corl_bench.methods.composed import ComposedMethod

    monkeypatch.setattr(pretraining, "CHECKPOINT_EVERY", 2)
    sets = ["learner.hidden=12", "run.pretrain_steps=7", "strategy.pretrain_warmup_steps=2"]

    def run():
        path = pretraining.pretrain("l2m", "mt40", cw3, "smoke", sets, progress=False, limit=2)
        return path, torch.load(path, weights_only=True)

    path, uninterrupted = run()
    losses = [json.loads(path.with_suffix(".json").read_text())["loss_last_chunk"]]
    path.unlink()
    path.with_suffix(".json").unlink()

    class Killed(Exception):
        pass

    calls = []
    train_steps = ComposedMethod.train_steps

    def killed_at_the_sixth_step(self, steps):
        calls.append(steps)
        if len(calls) == 6:
            raise Killed
        return train_steps(self, steps)

    monkeypatch.setattr(ComposedMethod, "train_steps", killed_at_the_sixth_step)
    with pytest.raises(Killed):
        run()
    partial = pretraining.partial_file(path)
    assert partial.exists() and not path.exists()  # checkpoints after steps 2 and 4
    calls.clear()
    calls.append("not killed again")  # the resumed run is past the sixth call from its first
    resumed_path, resumed = run()
    assert len(calls) == 1 + 3  # steps 5 to 7 only: it resumed from the checkpoint at step 4
    assert resumed_path == path and not partial.exists()
    assert uninterrupted.keys() == resumed.keys()
    assert all(torch.equal(uninterrupted[k], resumed[k]) for k in uninterrupted)
    record = json.loads(path.with_suffix(".json").read_text())
    assert record["steps"] == 7 and record["loss_last_chunk"] == pytest.approx(losses[-1])


def test_a_shipped_backbone_stands_in_for_the_cache_and_is_checked(cw3, tmp_path, monkeypatch):
    """A backbone shipped under datasets/backbones/ (the file and sidecar `pretrain` writes)
    is what a run with its settings loads, with no pre-training; a shipped file whose bytes
    or sidecar do not match is a usage error, never loaded."""
    torch.set_num_threads(1)
    import shutil

    import corl_bench.pretraining as pretraining

    sets = ["strategy.backbone=pretrained", "learner.hidden=12", "run.pretrain_steps=3"]
    config = resolve_config("l2m", cw3, "smoke", sets)
    # two pre-training tasks, not MT40's 40; shipped under the name of the full source's key
    small = pretraining.pretrain(
        "l2m", "mt40", cw3, "smoke", config=config, progress=False, limit=2
    )
    built = backbone_file("l2m", "mt40", config, cw3)
    shipped = tmp_path / "backbones"
    shipped.mkdir()
    shutil.move(small, shipped / built.name)
    record = json.loads(small.with_suffix(".json").read_text())
    key = built.stem.rsplit("-", 1)[-1]
    (shipped / built.with_suffix(".json").name).write_text(json.dumps({**record, "key": key}))
    monkeypatch.setattr(pretraining, "SHIPPED_BACKBONES_DIR", shipped)

    def refused(*args, **kwargs):
        raise AssertionError("pre-trained although a shipped backbone matches")

    monkeypatch.setattr(pretraining, "pretrain", refused)
    config = resolve_config("l2m", cw3, "smoke", sets)
    resolve_backbone("l2m", config, cw3, "smoke", progress=False)
    assert config["strategy"]["backbone_path"] == str(shipped / built.name)
    assert config["provenance"]["backbone"]["sha256"] == pretraining.file_sha256(
        shipped / built.name
    )
    # a shipped backbone of other settings is not this one: another key, so pre-training
    with pytest.raises(AssertionError, match="pre-trained although"):
        resolve_backbone("l2m", resolve_config("l2m", cw3, "smoke", sets + ["learner.layers=2"]),
                         cw3, "smoke", progress=False)  # fmt: skip
    sidecar = shipped / built.with_suffix(".json").name
    record = json.loads(sidecar.read_text())
    data = bytearray((shipped / built.name).read_bytes())
    data[len(data) // 2] ^= 0xFF
    (shipped / built.name).write_bytes(bytes(data))
    with pytest.raises(UsageError, match="does not match the sha256"):
        resolve_backbone("l2m", resolve_config("l2m", cw3, "smoke", sets), cw3, "smoke")
    sidecar.write_text(json.dumps({k: v for k, v in record.items() if k != "sha256"}))
    with pytest.raises(UsageError, match="holds no sha256"):
        resolve_backbone("l2m", resolve_config("l2m", cw3, "smoke", sets), cw3, "smoke")
    sidecar.write_text("{")
    with pytest.raises(UsageError, match="no readable sidecar"):
        resolve_backbone("l2m", resolve_config("l2m", cw3, "smoke", sets), cw3, "smoke")


def test_the_shipped_d4rl_backbone_is_found_by_its_documented_settings():
    """The backbone in datasets/backbones/ is the one the quick pre-trained l2m of d4rl-m
    resolves to (docs/methods/l2m.md's command), and its checksum holds."""
    from corl_bench.paths import SHIPPED_BACKBONES_DIR
    from corl_bench.pretraining import check_backbone, find_backbone

    d4rl = get_sequence("d4rl-m")
    sets = [
        "strategy.backbone=pretrained",
        "run.pretrain_steps=50000",
        "strategy.pretrain_warmup_steps=200",
    ]
    config = resolve_config("l2m", d4rl, "quick", sets)
    found = find_backbone("l2m", "d4rl-disjoint-levels", config, d4rl)
    assert found is not None and found.parent == SHIPPED_BACKBONES_DIR
    record = check_backbone(found, shipped=True)
    assert record["steps"] == 50000
    assert record["tasks"] == [
        f"{env}-{level}" for level in ("random", "expert") for env in d4rl.task_names
    ]
    assert all(check_backbone(p, shipped=True) for p in SHIPPED_BACKBONES_DIR.glob("*.pt"))


@pytest.mark.parametrize(
    "make, expected",
    [
        (lambda p: None, "no such file"),
        (lambda p: p.write_bytes(b"garbage"), "is not a torch state dict of tensors"),
        (lambda p: torch.save({"x": 1}, p), "is not a state dict of tensors"),
        (lambda p: torch.save({"x": torch.zeros(1)}, p), "lacks"),
    ],
)
def test_a_bad_backbone_path_is_one_line_exit_2_before_any_file(make, expected, tmp_path, capfd):
    from corl_bench.cli import main

    path = tmp_path / "backbone.pt"
    make(path)
    out = tmp_path / "exp"
    capfd.readouterr()
    argv = ["run", "--methods", "l2m", "--seq", "cw3", "--preset", "smoke", "--seeds", "0"]
    argv += ["--set", "strategy.backbone=pretrained", "--set", f"strategy.backbone_path={path}"]
    assert main(argv + ["--out", str(out), "--no-progress"]) == 2
    lines = capfd.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and expected in lines[0], lines
    assert not out.exists()


def test_a_backbone_of_another_width_is_refused_by_shape(cw3):
    sets = ["strategy.backbone=pretrained", "learner.hidden=12", "run.pretrain_steps=2"]
    import corl_bench.pretraining as pretraining

    narrow = pretraining.pretrain("l2m", "mt40", cw3, "smoke", sets, progress=False, limit=2)
    config = resolve_config(
        "l2m", cw3, "smoke", ["strategy.backbone=pretrained", f"strategy.backbone_path={narrow}"]
    )
    with pytest.raises(UsageError, match=r"this config's learner needs"):
        resolve_backbone("l2m", config, cw3, "smoke")
