"""The learning-budget study: its page a pure function of its records (current revisions in
the tables, each learner against BC on the same host), and the rule by which it resumes."""

from __future__ import annotations

import importlib.util

from corl_bench.paths import PROJECT_ROOT

_spec = importlib.util.spec_from_file_location(
    "learning_budget", PROJECT_ROOT / "benchmarks" / "scripts" / "learning_budget.py"
)
lb = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(lb)


def _record(
    learner: str, score: float, revision: int | None, updates: int = 1000, seed: int = 0
) -> dict:
    record = {
        "row": learner,
        "learner": learner,
        "task": "hopper",
        "seed": seed,
        "updates": updates,
        "score": score,
        "s_per_update": 0.1,
        "commit": "abc1234",
        "machine": "test machine",
        "date": "2026-12-17 00:00 UTC",
    }
    if revision is not None:
        record["revision"] = revision
    return record


def test_older_revisions_are_listed_apart_and_not_resumed():
    latest = max(lb.REVISIONS["diffuser-pad"])
    records = [
        _record("diffuser-pad", 0.011, None),  # made before revisions existed: revision 1
        _record("diffuser-pad", 0.222, latest),
        _record("bc", 0.333, None),  # bc's only revision is 1: current
    ]
    assert [lb.current(r) for r in records] == [latest == 1, True, True]
    page = lb.render_page(records)
    tables, _, superseded = page.partition("## Superseded rows")
    assert "0.222" in tables and "0.333" in tables and "0.011" not in tables
    assert "0.011" in superseded and lb.REVISIONS["diffuser-pad"][1] in superseded
    assert page == lb.render_page(list(records))  # byte-identical regeneration


def test_the_against_bc_table_pairs_seeds_and_names_the_first_point_at_the_target():
    """bc 0.4 / 0.5 at 1k / 2k (seeds 0 and 1); the diffuser 0.2 / 0.45 on seed 0 only: its
    ratios are over bc's seed 0 alone (0.50, 0.90), so it holds 0.8x BC from 2,000; a
    learner that reaches it and falls back (dt: 0.90 then 0.20) is 'not at' its last point."""
    latest = max(lb.REVISIONS["diffuser-pad"])
    records = [
        _record("bc", 0.4, None, 1000, seed=0),
        _record("bc", 0.8, None, 1000, seed=1),  # only seed 0 pairs with the diffuser
        _record("bc", 0.5, None, 2000, seed=0),
        _record("diffuser-pad", 0.2, latest, 1000),
        _record("diffuser-pad", 0.45, latest, 2000),
        _record("dt", 0.36, max(lb.REVISIONS["dt"]), 1000),
        _record("dt", 0.1, max(lb.REVISIONS["dt"]), 2000),
    ]
    rows = {
        line.split(" | ")[0].lstrip("| "): line
        for line in lb.render_page(records).partition("## Against BC")[2].splitlines()
        if line.startswith("| ") and " | hopper | " in line
    }
    assert rows["diffuser-pad"] == "| diffuser-pad | hopper | 0.50 (n=1) | 0.90 (n=1) | 2,000 |"
    assert rows["dt"].endswith("| 0.90 (n=1) | 0.20 (n=1) | not at 2,000 |")


def test_a_learner_is_compared_with_bc_only_on_the_same_hosts_data():
    """Each host builds its own data: BC's seed 0 on host X (0.6) does not pair with the
    diffuser's seed 0 on host Y; BC's seed 0 on Y (0.3) does, so the ratio is 0.28 / 0.3."""
    latest = max(lb.REVISIONS["diffuser-pad"])

    def on(record, machine):
        return dict(record, machine=f"{machine}, 2 cores, torch threads 1")

    records = [
        on(_record("bc", 0.3, None), "host Y"),
        on(_record("diffuser-pad", 0.28, latest), "host Y"),
        on(_record("bc", 0.6, None), "host X"),  # last: a seed-keyed table would keep it
    ]
    rows = [
        line
        for line in lb.render_page(records).partition("## Against BC")[2].splitlines()
        if line.startswith("| diffuser-pad | hopper |")
    ]
    assert rows == ["| diffuser-pad | hopper | 0.93 (n=1) | 1,000 |"]
    assert lb.render_page(records[1:]).count("no BC run to compare") == 1  # X's BC alone


def test_the_page_says_which_machine_made_which_records():
    """Records from two machines: the header labels them A and B (sorted by name) and a
    table gives, per row and task, each machine's record count and seeds; from one machine
    the page has no such table."""
    other = dict(_record("bc", 0.5, None, 2000, seed=1), machine="another machine")
    records = [_record("bc", 0.4, None, 1000), _record("bc", 0.3, None, 2000), other]
    page = lb.render_page(records)
    assert "- machines: A = another machine; B = test machine" in page
    where = page.partition("## Where the records ran")[2]
    assert "| bc | A: 1 (1), B: 2 (0) |" in where
    assert "## Where the records ran" not in lb.render_page(records[:2])


def test_a_page_refresh_waits_for_the_other_writer_and_reads_every_record(tmp_path, monkeypatch):
    """Two study processes each rewrite the page after an evaluation: a refresh waits while
    another holds the page lock and then reads the records as they are, so a record appended
    meanwhile is on the page (without the lock it writes at once, without that record)."""
    import fcntl
    import json
    import threading

    monkeypatch.setattr(lb, "RECORDS", tmp_path / "learning-budget" / "records.jsonl")
    monkeypatch.setattr(lb, "PAGE", tmp_path / "page.md")
    monkeypatch.setattr(lb, "FIGURE", tmp_path / "page.png")
    monkeypatch.setattr(lb, "render_figure", lambda records, path: None)
    lb.RECORDS.parent.mkdir(parents=True)
    lb.append_record(_record("bc", 0.111, None))
    with open(lb.RECORDS.parent / ".page.lock", "a") as held:
        fcntl.flock(held, fcntl.LOCK_EX)  # the other writer, mid-write
        refresher = threading.Thread(target=lb.refresh_page)
        refresher.start()
        refresher.join(timeout=0.5)
        assert refresher.is_alive()  # it waits for the lock
        lb.append_record(_record("bc", 0.333, None, seed=1))  # the other's record lands
    refresher.join(timeout=30)
    assert not refresher.is_alive()
    page = lb.PAGE.read_text()
    # bc's mean and std over both seeds (0.222, 0.157: far from a rounding tie on any CPU)
    assert "0.222 ± 0.157 (n=2)" in page  # both records read
    assert len(lb.RECORDS.read_text().splitlines()) == 2
    assert json.loads(lb.RECORDS.read_text().splitlines()[1])["score"] == 0.333


class _StudyMethod:
    """What run_one reads from a method: training, state, and its learners."""

    def __init__(self, loss=0.0, learner=None):
        self.loaded, self.trained, self.loss = False, [], loss
        self.learner = learner
        self.strategy = type("S", (), {"learners": lambda _self: [self.learner]})()

    def train_steps(self, steps):
        self.trained.append(steps)
        return {"loss": self.loss}

    def load_state_dict(self, state):
        self.loaded = True

    def state_dict(self):
        return {}


def _stub_study(monkeypatch, ckpt, records, make_method, score=lambda method: 0.5):
    """run_one without a real run: ``make_method()`` for each build, ``score(method)`` for
    each evaluation, records appended to ``records``; returns the list of methods built."""
    from corl_bench.protocol.evaluator import TaskScore

    class Evaluator:
        def __init__(self, *args, **kwargs):
            pass

        def evaluate_task(self, method, task):
            return TaskScore(score=score(method), mean_return=1.0, episodes=1, lengths=(1,))

        def close(self):
            pass

    class Task:
        index = 0

    built = []

    def build_run(name, sets, task_name, seed, budget=0):
        built.append(make_method())
        return built[-1], None, Task(), None, {}, ckpt

    monkeypatch.setattr(lb, "build_run", build_run)
    monkeypatch.setattr(lb, "Evaluator", Evaluator)
    monkeypatch.setattr(lb, "_plan_error", lambda *args: None)
    monkeypatch.setattr(lb, "append_record", records.append)
    monkeypatch.setattr(lb, "data_digest", lambda dataset_id: "0" * 12)
    monkeypatch.setattr(lb, "study_dataset_id", lambda task, sequence: "x")
    return built


def test_a_kept_state_past_an_undone_point_is_not_continued_from(tmp_path, monkeypatch):
    """A run kept at 2,000 updates continues from there when only 5,000 is still to do; when
    1,000 is to do as well (another host's record, redone with --here), it starts afresh,
    else 1,000 would never be evaluated."""
    import torch

    ckpt = tmp_path / "kept.pt"
    records = []
    built = _stub_study(monkeypatch, ckpt, records, _StudyMethod)

    def run(done):
        records.clear()
        state = {"updates": 2000, "train_s": 1.0, "method": {}, "torch_rng": torch.get_rng_state()}
        torch.save(state, ckpt)
        done = {("bc", "hopper", 0, p) for p in done}
        lb.run_one("bc", (), "hopper", 0, [1000, 2000, 5000], done, 1, lambda line: None)
        return built[-1], [r["updates"] for r in records]

    method, evaluated = run(done=[1000, 2000])
    assert method.loaded and method.trained == [3000] and evaluated == [5000]
    method, evaluated = run(done=[2000])
    assert not method.loaded and method.trained == [1000, 1000, 3000]
    assert evaluated == [1000, 5000]


def test_an_evaluation_only_variant_is_evaluated_on_the_rows_own_trained_state(
    tmp_path, monkeypatch
):
    """``--also learner.action_selection=mean``: each point is trained once and evaluated
    twice, as the row and as the row with the setting, which holds for that evaluation only;
    a kept state at a point the variant lacks is evaluated there, without training."""
    import torch

    class Learner:
        action_selection = "argmax"

        def set_action_selection(self, rule):
            self.action_selection = rule

    ckpt = tmp_path / "kept.pt"
    records = []
    built = _stub_study(
        monkeypatch,
        ckpt,
        records,
        lambda: _StudyMethod(loss=0.25, learner=Learner()),
        score=lambda method: {"argmax": 0.1, "mean": 0.3}[method.learner.action_selection],
    )
    also = ["learner.action_selection=mean"]
    variant = "dt [alignment.normalize=first_task, learner.action_selection=mean]"

    lb.run_one(
        "dt",
        ("alignment.normalize=first_task",),
        "hopper",
        0,
        [1000, 2000],
        set(),
        1,
        lambda line: None,
        also=also,
    )
    method = built[-1]
    assert method.trained == [1000, 1000] and not method.loaded
    assert [(r["row"], r["updates"], r["score"]) for r in records] == [
        ("dt [alignment.normalize=first_task]", 1000, 0.1),
        (variant, 1000, 0.3),
        ("dt [alignment.normalize=first_task]", 2000, 0.1),
        (variant, 2000, 0.3),
    ]
    assert records[1]["evaluation_only"] == also and "evaluation_only" not in records[0]
    assert method.learner.action_selection == "argmax"  # restored after each variant

    # the row has 1,000 and 2,000 (kept at 2,000); the variant only 1,000
    records.clear()
    torch.save(
        {
            "updates": 2000,
            "train_s": 1.0,
            "loss": 0.5,
            "method": {},
            "torch_rng": torch.get_rng_state(),
        },
        ckpt,
    )
    done = {("dt [alignment.normalize=first_task]", "hopper", 0, p) for p in (1000, 2000)}
    done.add((variant, "hopper", 0, 1000))
    lb.run_one(
        "dt",
        ("alignment.normalize=first_task",),
        "hopper",
        0,
        [1000, 2000, 5000],
        done,
        1,
        lambda line: None,
        also=also,
    )
    method = built[-1]
    assert method.loaded and method.trained == [3000]
    assert [(r["row"], r["updates"]) for r in records] == [
        (variant, 2000),
        ("dt [alignment.normalize=first_task]", 5000),
        (variant, 5000),
    ]
    assert records[0]["loss"] == 0.5  # the kept state's loss, not a training of this call
