"""Compose conf/config.yaml (rig, exp and its controller variants) outside `@hydra.main`."""

from __future__ import annotations

from typing import Any

from src.config import CONF_DIR


def experiment_names() -> list[str]:
    """The experiments conf/exp/ defines (a leading underscore marks a shared base, not an experiment)."""
    return sorted(p.stem for p in (CONF_DIR / "exp").glob("*.yaml") if not p.stem.startswith("_"))


def compose_config(overrides: list[str] | tuple[str, ...] = ()) -> dict[str, Any]:
    """The composed, resolved configuration as plain dicts, e.g. `compose_config(["exp=payload", "steps=4"])`."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose(config_name="config", overrides=list(overrides))
    return OmegaConf.to_container(cfg, resolve=True)
