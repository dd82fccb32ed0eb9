"""The LightningCLI configs shipped in the package (a checkout also has them as ``conf/*.yaml``).

``pepso fit -c soyuz_cpu`` takes one by name; ``pepso config soyuz > soyuz.yaml`` prints one to edit.

>>> names()
['soyuz', 'soyuz_cpu', 'soyuz_keypoints_cpu']
>>> packaged_config_path("soyuz_cpu.yaml").name, packaged_config_path("no_such_config")
('soyuz_cpu.yaml', None)
"""

from __future__ import annotations

from pathlib import Path

_FOLDER = Path(__file__).resolve().parent


def names() -> list[str]:
    """Names of the packaged configs (file names without ``.yaml``)."""
    return sorted(p.stem for p in _FOLDER.glob("*.yaml"))


def packaged_config_path(name: str) -> Path | None:
    """The file of the packaged config ``name`` (``soyuz`` or ``soyuz.yaml``), or None if there is none."""
    stem = name[: -len(".yaml")] if name.endswith(".yaml") else name
    if "/" in stem or "\\" in stem or stem not in names():
        return None
    return _FOLDER / f"{stem}.yaml"
