"""Where configuration comes from: `params.yaml` (what `dvc repro` tracks) and `conf/` (Hydra).

Every value has one home. Stages read their own section of `params.yaml`. A profile
(`params.smoke.yaml`: the same keys, tiny sizes) is merged over it once, into the params.yaml of a
scratch workspace (`with_profile`, `python -m src.smoke`), so what DVC tracks there is what runs.
Rig physics lives in `conf/rig/*.yaml` and the learned perception chain's settings in
`conf/perception_chain.yaml`; Hydra composes both into an experiment's config, and the stages read the
very same files, so `dvc repro` and `python -m src.run_experiment` cannot disagree.
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parents[1]
CONF_DIR = ROOT / "conf"


def deep_merge(base: dict, override: dict) -> dict:
    out = copy.deepcopy(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = deep_merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def with_profile(params: dict, profile: dict, name: str, where: str = "params.smoke.yaml") -> dict:
    """`params` with `profile` merged over it and `profile: name` set. The profile changes values, never adds keys:
    a key `params` lacks is refused by its path, as a typo would otherwise silently change nothing."""
    def check(base: dict, override: dict, path: str) -> None:
        for key, value in override.items():
            if not isinstance(base, dict) or key not in base:
                raise KeyError(f"{where}: {path}{key} is not a key of params.yaml")
            if isinstance(value, dict):
                check(base[key], value, f"{path}{key}.")

    check(params, profile, "")
    return {**deep_merge(params, profile), "profile": name}


def load_params(stage: str, path: str | Path = "params.yaml") -> dict[str, Any]:
    """The `stage` section of params.yaml, plus the `profile` it belongs to (default unless a workspace says)."""
    path = Path(path)
    with path.open() as f:
        params = yaml.safe_load(f) or {}
    if stage not in params:
        raise KeyError(f"{path}: no section {stage!r}")
    return {**params[stage], "profile": params.get("profile", "default")}


def load_rig_config(name: str = "sim", overrides: list[str] | tuple[str, ...] = ()) -> dict[str, Any]:
    """Compose `conf/rig/<name>.yaml` with Hydra; overrides are relative to the rig (`scene.noise_std=0`)."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose(config_name="config", overrides=[f"rig={name}", *(f"rig.{o}" for o in overrides)])
    return OmegaConf.to_container(cfg.rig, resolve=True)


def load_perception_chain(path: str | Path = CONF_DIR / "perception_chain.yaml") -> dict[str, Any]:
    """The learned perception chain's settings (patches, module score threshold and floors), as experiments get them."""
    path = Path(path)
    with path.open() as f:
        doc = yaml.safe_load(f) or {}
    if not isinstance(doc.get("perception_chain"), dict):
        raise KeyError(f"{path}: no section 'perception_chain'")
    return doc["perception_chain"]
