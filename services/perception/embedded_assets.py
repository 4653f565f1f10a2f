"""The ``embedded`` backend's stored tables (``assets/``): the ImageNet class names' MiniLM embeddings, the
training proposals' f per recipe for the label prior adjustment b (with the label counts of its target prior),
and the visual prior of ``visual_calibration``; written by ``bench/perception.py``."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .recipe_store import read_entries, write_entries

ASSETS = Path(__file__).resolve().parent / "assets"
PRIOR_PATH = ASSETS / "embedded_visual_prior.npz"
LABEL_PRIOR_PATH = ASSETS / "embedded_label_prior.npz"
NAMES_CACHE_PATH = ASSETS / "imagenet_names_minilm.npz"


def texts_key(model_id: str, texts: Sequence[str]) -> str:
    """sha256 of an encoder id and the texts in order (what a stored embedding table was made from)."""
    import hashlib

    h = hashlib.sha256(model_id.encode())
    for t in texts:
        h.update(b"\x00" + t.encode())
    return h.hexdigest()


def cached_text_embeddings(key: str, path: Path = NAMES_CACHE_PATH) -> np.ndarray | None:
    """The stored (N, D) embeddings if ``path`` holds the table for ``key`` (else None: compute them)."""
    if not path.exists():
        return None
    with np.load(path, allow_pickle=False) as z:
        if str(z["key"]) != key:
            return None
        return z["emb"].astype(np.float32)


def load_label_priors(path: Path = LABEL_PRIOR_PATH) -> dict[str, tuple[np.ndarray, str]]:
    """recipe -> (f (N, D) float32 of the stored training proposals, the command that made them); one entry per
    embedder recipe that ``bench/perception.py --fit-embedded`` was run for (arrays f_i, recipe_i, command_i)."""
    return {r: (e["f"].astype(np.float32), str(e["command"])) for r, e in read_entries(path, "recipe").items()}


def load_label_prior(recipe: str, path: Path = LABEL_PRIOR_PATH) -> tuple[np.ndarray, str] | None:
    """(f, recipe) of the stored training proposals for ``recipe``, or None when none is stored for it."""
    entry = load_label_priors(path).get(recipe)
    return None if entry is None else (entry[0], recipe)


def load_label_counts(path: Path = LABEL_PRIOR_PATH) -> dict[str, int]:
    """label -> matched training instances of that label (the target prior's frequencies), {} when not stored."""
    if not path.exists():
        return {}
    import json

    with np.load(path, allow_pickle=False) as z:
        return {str(k): int(v) for k, v in json.loads(str(z["label_counts"])).items()} if "label_counts" in z.files \
            else {}


def prior_target(labels: Sequence[str], counts: dict[str, int], power: float) -> np.ndarray | None:
    """Target prior pi_c ~ (share of label c among the matched training instances)^power (labels never seen in
    training: the smallest seen share); None (uniform) when ``power`` is 0 or no counts are stored."""
    if power <= 0 or not counts:
        return None
    total = float(sum(counts.values()))
    floor = min(counts.values()) / total
    share = np.array([counts.get(c, 0) / total or floor for c in labels], dtype=np.float64)
    pi = share ** power
    return pi / pi.sum()


def save_label_prior(f: np.ndarray, recipe: str, command: str, path: Path = LABEL_PRIOR_PATH, *,
                     label_counts: dict[str, int] | None = None) -> None:
    """Store (or replace) the training proposals' f of one recipe, keeping the other recipes' entries (and the
    label counts unless new ones are given)."""
    import json

    entries = read_entries(path, "recipe")
    counts = label_counts if label_counts is not None else load_label_counts(path)
    entries[recipe] = {"f": f.astype(np.float16), "command": np.array(command)}
    write_entries(path, "recipe", entries, extra={"label_counts": np.array(json.dumps(counts, sort_keys=True))})


def load_visual_prior(path: Path = PRIOR_PATH) -> dict[str, np.ndarray]:
    """The stored proposal statistics: ``idx_crop``/``p_crop``/``idx_masked``/``p_masked`` (N, T) top-T ImageNet
    classes and probabilities of N proposals' two crops (no pickle)."""
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in ("idx_crop", "p_crop", "idx_masked", "p_masked")}


def dense_probs(idx: np.ndarray, p: np.ndarray, n_classes: int = 1000) -> np.ndarray:
    """(N, n_classes) probabilities from top-T indices and values (the rest 0)."""
    out = np.zeros((len(idx), n_classes), dtype=np.float32)
    np.put_along_axis(out, idx.astype(np.int64), p.astype(np.float32), axis=1)
    return out
