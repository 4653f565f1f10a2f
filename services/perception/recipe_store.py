"""Per-recipe entries in one ``.npz`` file (no pickle): entry i's arrays are stored as ``NAME_i`` and its recipe
as ``KEY_i``. The embedded backend's fitted assets use it: the label priors (key ``recipe``) and the learned
projections (key ``base_recipe``), one entry per recipe ``bench/perception.py --fit-embedded`` was run for."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def read_entries(path: Path, key: str) -> dict[str, dict[str, np.ndarray]]:
    """recipe -> {array name: array} of every entry; {} when the file does not exist."""
    out: dict[str, dict[str, np.ndarray]] = {}
    if not path.exists():
        return out
    with np.load(path, allow_pickle=False) as z:
        names = z.files
        for k in names:
            if k.startswith(f"{key}_"):
                i = k.removeprefix(f"{key}_")
                out[str(z[k])] = {n.removesuffix(f"_{i}"): z[n] for n in names
                                  if n.endswith(f"_{i}") and n != k and not n.startswith(f"{key}_")}
    return out


def write_entries(path: Path, key: str, entries: dict[str, dict[str, np.ndarray]], *,
                  extra: dict[str, np.ndarray] | None = None) -> None:
    """Write every entry (sorted by recipe) and the ``extra`` arrays, replacing the file."""
    arrays: dict[str, np.ndarray] = dict(extra or {})
    for i, (recipe, fields) in enumerate(sorted(entries.items())):
        arrays[f"{key}_{i}"] = np.array(recipe)
        arrays.update({f"{name}_{i}": value for name, value in fields.items()})
    np.savez_compressed(path, **arrays)  # type: ignore[arg-type]
