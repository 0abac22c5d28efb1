"""Checks of a composed experiment config, before any model loads or rig opens: each error names its field."""

from __future__ import annotations

from src.core.labels import MUSCLES
from src.experiments.conditions import CONDITION_KEYS, NOMINAL
from src.experiments.outputs import safe_name
from src.experiments.targets import user_voltages

EXP_KEYS = {"name", "title", "module_counts", "postures", "trials", "variants", "conditions", "mask_drop",
            "random_targets"}


def _count(value: object) -> bool:
    """A positive integer (YAML's `true` is an int to Python, not a count)."""
    return isinstance(value, int) and not isinstance(value, bool) and value >= 1


def _path_value(cfg: dict, key: str, absent: str | None) -> None:
    """A path setting: a non-empty string; null only where it may be absent (`absent` says what null means)."""
    section, _, name = key.rpartition(".")
    value = (cfg[section] if section else cfg).get(name)
    if value is None and absent is not None:
        return
    if not isinstance(value, str) or not value.strip():
        hint = f"give a PATH or leave it null ({absent})" if absent is not None else "give a PATH"
        what = "not given" if value is None else "empty" if isinstance(value, str) else "not a path"
        raise ValueError(f"{key}: {what} ({value!r}); {hint}")


def validate(cfg: dict) -> None:
    """Fail early, naming the field, on anything a run would trip over later. An empty list or string is refused
    where a value is expected: only null (or a key not given) means absent."""
    _validate_exp(cfg)
    _validate_conditions(cfg["exp"])
    _validate_settings(cfg)
    _validate_target(cfg)


def _validate_exp(cfg: dict) -> None:
    """The experiment's plan: its keys, module counts, postures, trials, variants and mask drop."""
    exp = cfg["exp"]
    where = f"exp {exp.get('name')!r}"
    missing, unknown = EXP_KEYS - {"title"} - set(exp), set(exp) - EXP_KEYS
    if missing or unknown:
        raise ValueError(f"{where}: missing keys {sorted(missing)}, unknown keys {sorted(unknown)}")
    if not isinstance(exp["name"], str) or not safe_name(exp["name"]):
        raise ValueError(f"exp.name: expected a name, got {exp['name']!r}")
    if "title" in exp and exp["title"] is not None and (not isinstance(exp["title"], str) or not exp["title"].strip()):
        raise ValueError(f"{where}: title is empty ({exp['title']!r}); give one or leave it out")
    counts = exp["module_counts"]
    if not counts or any(isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= 5 for n in counts):
        raise ValueError(f"{where}: module_counts must be 1..5, got {counts!r}")
    if not exp["postures"]:
        raise ValueError(f"{where}: postures is empty (name some of {sorted(cfg['postures'])})")
    for p in exp["postures"]:
        if p not in cfg["postures"]:
            raise ValueError(f"{where}: posture {p!r} is not in postures ({sorted(cfg['postures'])})")
    if not _count(exp["trials"]):
        raise ValueError(f"{where}: trials must be a positive integer, got {exp['trials']!r}")
    if not exp["variants"]:
        raise ValueError(f"{where}: no controller variants")
    chosen = cfg.get("only_variants")
    if chosen is not None and (isinstance(chosen, str) or not chosen or set(chosen) - set(exp["variants"])):
        what = "an empty list" if chosen in ([], "") else repr(chosen)
        raise ValueError(f"only_variants: {what}; name some of the variants of {where} ({sorted(exp['variants'])}) or "
                         "leave it null (all)")
    _validate_random_targets(exp["random_targets"], where)
    drop = exp["mask_drop"]
    if drop is not None and (not isinstance(drop, dict) or drop.get("channel") not in MUSCLES):
        raise ValueError(f"{where}: mask_drop must be null or {{channel: left|center|right}}, got {drop!r}")


def _validate_random_targets(spec: object, where: str) -> None:
    if spec is None:
        return
    if not isinstance(spec, dict) or set(spec) != {"per_n", "seed", "coherence"}:
        raise ValueError(f"{where}: random_targets must be null or {{per_n, seed, coherence}}, got {spec!r}")
    per_n, seed, coherence = spec["per_n"], spec["seed"], spec["coherence"]
    counts = list(per_n.values()) if isinstance(per_n, dict) else [per_n]
    if isinstance(per_n, dict) and not all(isinstance(n, int) and not isinstance(n, bool) for n in per_n):
        raise ValueError(f"{where}: random_targets.per_n keys must be module counts, got {sorted(map(str, per_n))}")
    if any(isinstance(c, bool) or not isinstance(c, int) or c < 0 for c in counts):
        raise ValueError(f"{where}: random_targets.per_n must be a count (0: none) or {{N: count}}, got {per_n!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"{where}: random_targets.seed must be a non-negative integer, got {seed!r}")
    if (not isinstance(coherence, list) or len(coherence) != 2
            or not all(isinstance(c, int | float) and 0 <= c <= 1 for c in coherence) or coherence[0] > coherence[1]):
        raise ValueError(f"{where}: random_targets.coherence must be [low, high] within [0, 1], got {coherence!r}")


def _validate_conditions(exp: dict) -> None:
    where = f"exp {exp.get('name')!r}"
    if NOMINAL not in (exp["conditions"] or {}):  # targets are captured, and every condition compared, there
        raise ValueError(f"{where}: conditions must include nominal: {{}} (got {sorted(exp['conditions'] or {})})")
    for name, cond in exp["conditions"].items():
        bad = set(cond or {}) - CONDITION_KEYS
        if bad:
            raise ValueError(f"{where}: condition {name!r} has unknown keys {sorted(bad)} "
                             f"(expected {sorted(CONDITION_KEYS)})")
        for key, value in (cond or {}).items():  # an empty change would run the condition as nominal, unsaid
            if value is not None and not value and value != 0:
                raise ValueError(f"{where}: conditions.{name}.{key} is empty ({value!r}); give it or leave it null")


def _validate_settings(cfg: dict) -> None:
    """The run settings and the paths."""
    for key, ok in (("steps", _count), ("frames_per_capture", _count), ("max_skipped_steps", _count),
                    ("initial_volts", lambda v: isinstance(v, int | float) and 0 <= v <= float(cfg["rig"]["v_max"])),
                    ("perception", lambda v: v in (None, "learned", "oracle"))):
        if not ok(cfg[key]):
            raise ValueError(f"{key}: invalid value {cfg[key]!r}")
    _path_value(cfg, "models_dir", None)
    _path_value(cfg, "out_dir", f"reports/experiments/{cfg['exp']['name']}/")


def _validate_target(cfg: dict) -> None:
    """A target given by the user instead of the experiment's postures: voltages or an image, not both."""
    target = cfg["target"]
    _path_value(cfg, "target.image", "the experiment's postures")
    _path_value(cfg, "target.labels", "no ground truth for the image")
    if target["voltages"] is not None:
        if isinstance(target["voltages"], list) and not target["voltages"]:
            raise ValueError("target.voltages: an empty list; give [[v_L, v_C, v_R], ...] (one triple per module "
                             "from the base) or leave it null (the experiment's postures)")
        user_voltages(target["voltages"], float(cfg["rig"]["v_max"]))  # its own checks, before any model loads
    if target["image"] is not None and target["voltages"] is not None:
        raise ValueError("target: give target.image or target.voltages, not both")
    if target.get("labels") is not None and target["image"] is None:
        raise ValueError("target.labels: the label map of target.image, which is null; give both or neither")
