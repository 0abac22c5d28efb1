"""Where configuration comes from: `params.yaml` (what `dvc repro` tracks) and `conf/` (Hydra).

Every value has one home. Stages read their own section of `params.yaml`; when
`profile: smoke`, the matching section under `smoke:` is merged over it (same keys, tiny sizes).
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
PROFILES = ("default", "smoke")


def deep_merge(base: dict, override: dict) -> dict:
    out = copy.deepcopy(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = deep_merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def load_params(stage: str, path: str | Path = "params.yaml", profile: str | None = None) -> dict[str, Any]:
    """The `stage` section of params.yaml for the active profile (or `profile`), plus `profile` itself."""
    path = Path(path)
    with path.open() as f:
        params = yaml.safe_load(f) or {}
    profile = profile or params.get("profile", "default")
    if profile not in PROFILES:
        raise ValueError(f"{path}: profile must be one of {PROFILES}, got {profile!r}")
    if stage not in params:
        raise KeyError(f"{path}: no section {stage!r}")
    section = params[stage]
    if profile != "default":
        section = deep_merge(section, (params.get(profile) or {}).get(stage) or {})
    return {**section, "profile": profile}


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
