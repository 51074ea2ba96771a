"""Named arrays of learned state, as checkpoints and model files hold them (docs/models.md; no pickle).

Every stage of the pipeline saves its own arrays under its own prefix (``state/``, ``skc/``, ``gvf/``,
``policy/<member>/``) and checks what it restores before it assigns anything: :func:`take` is that
check for one key.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from numpy.typing import NDArray

Arrays = dict[str, NDArray[np.generic]]


def take(
    arrays: Mapping[str, NDArray[np.generic]], key: str, like: NDArray[np.generic]
) -> NDArray[np.generic]:
    """``arrays[key]`` as an array of ``like``'s shape; ValueError naming the key if absent or mis-shaped."""
    if key not in arrays:
        raise ValueError(f"checkpoint lacks {key!r}")
    a = np.asarray(arrays[key])
    if a.shape != like.shape:
        raise ValueError(f"checkpoint {key!r} has shape {a.shape}, expected {like.shape}")
    return a
