"""Style requests: one of the capture's seven styles, or a mixture of them, as a style-conditioned model's input.

A style-conditioned run was trained with a one-hot vector of the clip's style (``data.dataset.STYLES`` order) as
its global conditioning. A request is a style name (``elderly``: its one-hot vector) or a mixture
``elderly=0.5,youthful=0.5``: non-negative weights, scaled to sum to 1, so the vector is a convex combination of
the one-hot vectors (a point the model has not seen in training, between the styles it has).
"""

from __future__ import annotations

import numpy as np

from ..data.dataset import STYLES


def style_vector(request: str | None, default: str = "normal") -> np.ndarray:
    """``(7,)`` float32 weights summing to 1 for ``request`` (None: ``default``)."""
    request = (request or default).strip()
    weights = np.zeros(len(STYLES), np.float32)
    for part in request.split(","):
        name, eq, value = part.partition("=")
        name = name.strip()
        if name not in STYLES:
            raise ValueError(f"style: unknown style {name!r} in {request!r}; choose from {list(STYLES)} "
                             f"(a mixture: elderly=0.5,youthful=0.5)")
        try:
            w = float(value) if eq else 1.0
        except ValueError:
            raise ValueError(f"style: the weight of {name!r} in {request!r} must be a number, got {value!r}") from None
        if not (np.isfinite(w) and w >= 0):
            raise ValueError(f"style: the weight of {name!r} in {request!r} must be a finite number >= 0, got {w}")
        weights[STYLES.index(name)] += w
    if weights.sum() <= 0:
        raise ValueError(f"style: the weights of {request!r} sum to 0; give at least one positive weight")
    return weights / weights.sum()


def blend(a: str, b: str, steps: int) -> list[tuple[float, np.ndarray]]:
    """``steps`` mixtures from style ``a`` to style ``b``: ``[(share of b, vector), ...]``, ``a`` first, ``b`` last."""
    va, vb = style_vector(a), style_vector(b)
    return [(float(t), (1 - t) * va + t * vb) for t in np.linspace(0.0, 1.0, steps)]
