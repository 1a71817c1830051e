"""Method cards and config resolution.

Resolution order (later wins): card defaults < the card's per-sequence overrides <
preset scaling < tuned values (``--tuned``) < ``--set key=value``.
"""

from __future__ import annotations

import copy
from pathlib import Path

import yaml

from corl_bench.errors import UsageError, unknown_choice
from corl_bench.methods.registry import learner_class
from corl_bench.paths import CARDS_DIR
from corl_bench.presets import get_preset
from corl_bench.sequences import SequenceSpec

CONFIG_SECTIONS = ("method", "alignment", "learner", "strategy", "run", "data")


def _base_cards(cards_dir: Path) -> list[str]:
    return sorted(p.stem for p in cards_dir.glob("*.yaml") if not p.name.startswith("_"))


def _raw(path: Path) -> dict:
    return yaml.safe_load(path.read_text()) or {}


def _variants(base: str, cards_dir: Path) -> dict:
    """A card's variants, with those of the cards it includes (t-dgr has dgr's -bc and -vq)."""
    return _load_file(cards_dir / f"{base}.yaml", cards_dir).get("variants") or {}


def card_names(cards_dir: Path = CARDS_DIR) -> list[str]:
    """Every method: each card, and each of its ``variants`` as ``<card>-<variant>``."""
    names = []
    for base in _base_cards(cards_dir):
        names.append(base)
        names += [f"{base}-{variant}" for variant in _variants(base, cards_dir)]
    return names


def _split(name: str, cards_dir: Path) -> tuple[str, str | None]:
    """``ewc-bc`` -> (``ewc``, ``bc``) when ewc.yaml declares that variant."""
    if not name.startswith("_") and (cards_dir / f"{name}.yaml").exists():
        return name, None
    base, _, variant = name.rpartition("-")
    if base and (cards_dir / f"{base}.yaml").exists() and variant in _variants(base, cards_dir):
        return base, variant
    raise unknown_choice("method", name, card_names(cards_dir))


def card_path(name: str, cards_dir: Path = CARDS_DIR) -> Path:
    return cards_dir / f"{_split(name, cards_dir)[0]}.yaml"


def card_text(name: str, cards_dir: Path = CARDS_DIR) -> str:
    """The card as written (sources are its comments), with the files it includes."""
    path = card_path(name, cards_dir)
    text = path.read_text()
    for include in _includes(_raw(path)):
        text += f"\n# ---- included from {include} ----\n" + (cards_dir / include).read_text()
    return text


def _includes(card: dict) -> list[str]:
    include = card.get("include") or []
    return [include] if isinstance(include, str) else list(include)


def deep_merge(base: dict, update: dict) -> dict:
    merged = copy.deepcopy(base)
    for key, value in update.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = deep_merge(merged[key], value)
        else:
            merged[key] = copy.deepcopy(value)
    return merged


def _load_file(path: Path, cards_dir: Path, depth: int = 0) -> dict:
    if depth > 5:
        raise UsageError(f"{path.name}: includes nest too deep")
    card = _raw(path)
    merged: dict = {}
    for include in _includes(card):  # later includes and the card itself win
        merged = deep_merge(merged, _load_file(cards_dir / include, cards_dir, depth + 1))
    card.pop("include", None)
    return deep_merge(merged, card)


def load_card(name: str, cards_dir: Path = CARDS_DIR) -> dict:
    """A card with its includes; a variant swaps in its learner part and applies its overrides."""
    base, variant = _split(name, cards_dir)
    card = _load_file(cards_dir / f"{base}.yaml", cards_dir)
    variants = card.pop("variants", None) or {}
    if variant is None:
        return card
    spec = dict(variants[variant])
    for part_file in spec.pop(
        "parts", []
    ):  # swap whole sections (learner, alignment) and their scaling
        part = _load_file(cards_dir / part_file, cards_dir)
        sections = [k for k in ("learner", "alignment") if k in part]
        presets = card.setdefault("presets", {})
        for section in sections:
            card[section] = part[section]
            for preset in list(presets):
                presets[preset] = {
                    k: v for k, v in presets[preset].items() if not k.startswith(f"{section}.")
                }
        for preset, values in (part.get("presets") or {}).items():
            presets[preset] = {**presets.get(preset, {}), **values}
    for dotted, value in spec.get("set", {}).items():
        set_dotted(card, dotted, value)
    card["description"] = spec.get("description", card.get("description", ""))
    card["variant_of"] = base
    return card


def flatten(config: dict, prefix: str = "") -> dict:
    flat = {}
    for key, value in config.items():
        dotted = f"{prefix}{key}"
        if isinstance(value, dict) and value:
            flat.update(flatten(value, dotted + "."))
        else:
            flat[dotted] = value
    return flat


def set_dotted(config: dict, dotted: str, value) -> None:
    *parents, leaf = dotted.split(".")
    node = config
    for part in parents:
        node = node.setdefault(part, {})
    node[leaf] = value


def get_dotted(config: dict, dotted: str):
    node = config
    for part in dotted.split("."):
        node = node[part]
    return node


def parse_assignments(assignments: list[str]) -> dict[str, object]:
    parsed = {}
    for item in assignments:
        key, sep, raw = item.partition("=")
        if not sep or not key.strip():
            raise UsageError(f"--set expects key=value, got '{item}'")
        if key.strip() in parsed:  # the same rule as --methods / --seeds: nothing given twice
            raise UsageError(f"--set names {key.strip()} twice")
        try:
            parsed[key.strip()] = _number_or_self(yaml.safe_load(raw))
        except yaml.YAMLError as err:
            raise UsageError(
                f"--set {key}: cannot parse value '{raw}' ({err.__class__.__name__})"
            ) from err
    return parsed


def _number_or_self(value):
    """YAML 1.1 reads '3e-4' as a string; a value that Python reads as a number is one."""
    if isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            return value
    return value


def _apply(config: dict, values: dict, origin: str, check_types: bool = False) -> None:
    valid = flatten(config)
    for dotted, value in values.items():
        if dotted not in valid:
            raise unknown_choice(f"key (in {origin})", dotted, sorted(valid))
        if check_types:
            value = checked_type(dotted, valid[dotted], value, origin)
        set_dotted(config, dotted, value)


def checked_type(dotted: str, current, value, origin: str = "--set"):
    """``value`` for a key whose default is ``current``, of the default's type: an int key
    takes integers (``1e3`` too), a float key any number, a bool key true/false, a string
    key a string, a list key a list. A key whose default is null takes anything."""
    if current is None or value is None or dotted in _choices():
        return value  # a key of a few values (a flag that also takes a word): check_ranges

    def wrong(expected: str):
        return UsageError(f"{dotted} (in {origin}) expects {expected}, got {value!r}")

    if isinstance(current, bool):
        if not isinstance(value, bool):
            raise wrong("true or false")
    elif isinstance(current, int):
        if (
            isinstance(value, bool)
            or not isinstance(value, (int, float))
            or not float(value).is_integer()
        ):
            raise wrong("an integer")
        value = int(value)
    elif isinstance(current, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise wrong("a number")
        value = float(value)
    elif isinstance(current, str):
        if not isinstance(value, str):
            raise wrong("a string")
    elif isinstance(current, list):
        if not isinstance(value, list):
            raise wrong("a list like [64, 64]")
    return value


# values outside these ranges are refused whatever set them (card, preset, tuned, --set)
RANGES: dict[str, tuple[float, str]] = {
    "run.steps_per_task": (1, ">= 1"),
    "run.eval_every": (0, ">= 0 (0: at the end of each task)"),
    "run.eval_episodes": (1, ">= 1"),
    "run.num_envs": (1, ">= 1"),
    "run.dataset_episodes": (1, ">= 1"),
    "run.dataset_transitions": (1, ">= 1"),
    "run.pretrain_steps": (0, ">= 0"),
}


# keys that take one of a few values (the fast path: corl_bench/methods/accel.py; the
# state normalizers: corl_bench/methods/align.py)
def _choices() -> dict[str, tuple]:
    from corl_bench.methods.accel import COMPILE_MODES, PRECISIONS
    from corl_bench.methods.align import NORMALIZE_MODES
    from corl_bench.methods.composed import OPTIMIZER_RESETS

    return {
        "run.precision": PRECISIONS,
        "run.compile": COMPILE_MODES,
        "alignment.normalize": tuple(NORMALIZE_MODES),
        "learner.optimizer_reset": OPTIMIZER_RESETS,
    }


def _word(value) -> str:
    return str(value).lower() if isinstance(value, bool) else str(value)


def _parts(config: dict) -> dict[str, type]:
    """The classes of the method's learner, strategy and alignment, by config section (an
    unknown part is left out: it is reported where the method is built)."""
    from corl_bench.methods.registry import alignment_class, learner_class, strategy_class

    method = config.get("method", {})
    found: dict[str, type] = {}
    for section, lookup in (
        ("learner", learner_class),
        ("strategy", strategy_class),
        ("alignment", alignment_class),
    ):
        name = method.get(section)
        if isinstance(name, str):
            try:
                found[section] = lookup(name)
            except UsageError:
                pass
    return found


def check_ranges(config: dict) -> None:
    parts = _parts(config)
    declared = {
        f"{section}.{key}": tuple(valid)
        for section, part in parts.items()
        for key, valid in part.choices.items()
    }
    for dotted, valid in {**_choices(), **declared}.items():
        section, key = dotted.split(".")
        value = config.get(section, {}).get(key)
        if value is not None and value not in valid:
            words = ", ".join(_word(v) for v in valid)
            raise UsageError(f"{dotted} must be one of {words}, got {_word(value)!r}")
    flat = flatten({k: v for k, v in config.items() if k != "provenance"})
    for dotted, value in flat.items():
        if not isinstance(value, (int, float)) or isinstance(value, bool):
            continue
        leaf = dotted.rsplit(".", 1)[-1]
        if value != value or value in (
            float("inf"),
            float("-inf"),
        ):  # before the ranges: inf > 0 holds
            raise UsageError(f"{dotted} must be a finite number, got {value}")
        if dotted in RANGES:
            low, text = RANGES[dotted]
            if value < low:
                raise UsageError(f"{dotted} must be {text}, got {value}")
        elif (leaf == "lr" or leaf.startswith("lr_")) and not value > 0:
            raise UsageError(f"{dotted} must be > 0, got {value}")
        elif leaf.endswith("batch_size") and value < 1:
            raise UsageError(f"{dotted} must be >= 1, got {value}")
    strategy = parts.get("strategy")
    refusal = strategy.config_error(config) if strategy is not None else None
    if refusal:
        raise UsageError(refusal)


def resolve_config(
    name: str,
    sequence: SequenceSpec,
    preset: str,
    assignments: list[str] | None = None,
    tuned: bool = False,
    cards_dir: Path = CARDS_DIR,
) -> dict:
    """The full config of one run; every key a --set may change is present in it."""
    card = load_card(name, cards_dir)
    preset_spec = get_preset(preset)
    config = {section: copy.deepcopy(card.get(section) or {}) for section in CONFIG_SECTIONS}
    config["method"]["name"] = name
    config["run"] = {
        **copy.deepcopy(preset_spec["run"]),
        "quality": None,
        "reference_scores": None,
        "precision": "fp32",
        "compile": "off",  # the fast path: methods/accel.py
        "async_envs": False,  # evaluation envs in worker processes (gymnasium AsyncVectorEnv)
        **config["run"],
    }
    # where each task's data comes from: null = the dataset corl-bench builds; drop_nonfinite:
    # drop the transitions holding NaN or inf instead of refusing the dataset (data/validate.py)
    config["data"] = {
        "sources": {task.name: task.source for task in sequence.tasks},
        "drop_nonfinite": False,
    }
    overrides = (card.get("overrides") or {}).get(sequence.name, {})
    _apply(config, overrides, f"{name}.yaml overrides.{sequence.name}")
    if preset_spec.get("width"):
        config["learner"] = learner_class(config["method"]["learner"]).scale_width(
            config["learner"], preset_spec["width"]
        )
    # the card's own preset section: how this method scales (e.g. a tiny U-Net for smoke)
    card_preset = (card.get("presets") or {}).get(preset, {})
    _apply(config, card_preset, f"{name}.yaml presets.{preset}")
    tuned_values, tuned_entry = {}, {}
    if tuned:
        tuned_entry = (card.get("tuned") or {}).get(f"{name}@{sequence.name}")
        if not tuned_entry:
            raise UsageError(
                f"--tuned: {card_path(name, cards_dir).name} has no tuned values for "
                f"{name} on {sequence.name}; run `corl-bench tune --method {name} --seq "
                f"{sequence.name} --export` first"
            )
        tuned_values = tuned_entry.get("values", {})
        _apply(
            config, tuned_values, f"{card_path(name, cards_dir).name} tuned.{name}@{sequence.name}"
        )
    user = parse_assignments(assignments or [])
    _apply(config, user, "--set", check_types=True)
    user = {key: get_dotted(config, key) for key in user}  # as applied (1e3 -> 1000 for an int key)
    check_ranges(config)
    if any(task.score == "d4rl_normalized" for task in sequence.tasks):
        from corl_bench.data.references import load_reference_scores, resolve_pair

        config["run"]["reference_scores"] = resolve_pair(
            load_reference_scores(), config["run"]["reference_scores"]
        )
    config["provenance"] = {
        "card": str(card_path(name, cards_dir).name),
        "sequence_overrides": overrides,
        "preset": preset,
        "card_preset": card_preset,
        "tuned": {
            "values": tuned_values,
            **({k: v for k, v in tuned_entry.items() if k != "values"} if tuned else {}),
        },
        "set": user,
    }
    return config
