"""Where the bundled data lives: scenarios, sweeps, the project's FMU port maps, input profiles."""

from __future__ import annotations

from pathlib import Path

HERE = Path(__file__).resolve().parent
SCENARIO_DIR = HERE / "scenarios"
PORTMAP_DIR = HERE / "portmaps"
PROFILE_DIR = HERE / "profiles"
SWEEP_DIR = HERE / "sweeps"


def default_portmap(model_name: str) -> Path | None:
    """The committed port map of one of the project's FMUs (by modelName), if it has one."""
    p = PORTMAP_DIR / f"{model_name}.toml"
    return p if p.is_file() else None
