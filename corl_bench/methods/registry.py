"""The registry: method names are the cards in methods/; each card names its three parts."""

from __future__ import annotations

from corl_bench.config import card_names, load_card
from corl_bench.errors import unknown_choice
from corl_bench.methods.base import Method
from corl_bench.methods.learners.bc import LEARNERS
from corl_bench.sequences import SequenceSpec


def learner_class(name: str):
    if name not in LEARNERS:
        raise unknown_choice("learner", name, list(LEARNERS))
    return LEARNERS[name]


def method_names() -> list[str]:
    return card_names()


def describe(name: str) -> dict:
    card = load_card(name)
    parts = card.get("method", {})
    from corl_bench.methods.strategies.basic import STRATEGIES

    strategy = STRATEGIES.get(parts.get("strategy"))
    return {
        "name": name,
        "alignment": parts.get("alignment"),
        "learner": parts.get("learner"),
        "strategy": parts.get("strategy"),
        "reference": bool(strategy and strategy.reference),
        "description": card.get("description", ""),
    }


def create_method(config: dict, sequence: SequenceSpec, seed: int, device: str = "cpu") -> Method:
    from corl_bench.methods.composed import ComposedMethod

    return ComposedMethod(sequence, config, seed, device)
