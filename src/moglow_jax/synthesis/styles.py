"""Style requests: one of the capture's seven styles, or a mixture of them, as a style-conditioned model's input.

A style-conditioned run was trained with a one-hot vector of the clip's style (``data.dataset.STYLES`` order) as
its global conditioning. A request is a style name (``elderly``: its one-hot vector) or a mixture
``elderly=0.5,youthful=0.5``: non-negative weights, scaled to sum to 1, so the vector is a convex combination of
the one-hot vectors (a point the model has not seen in training, between the styles it has).

A strength ``k`` (:func:`strengthen`) moves a request's vector away from the even mixture of the seven styles,
``u + k (v - u)`` with ``u = 1/7``: ``k = 1`` is the request itself, ``k > 1`` exaggerates it past the one-hot vector
(weights above 1 and below 0, still summing to 1: outside what the model was trained on), ``k < 1`` tones it down.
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


def check_strength(strength) -> float:
    """``strength`` as a float; anything but a finite number > 0 is an error naming it."""
    try:
        k = float(strength)
    except (TypeError, ValueError):
        raise ValueError(f"style strength must be a number, got {strength!r}") from None
    if not (np.isfinite(k) and k > 0):
        raise ValueError(f"style strength must be a finite number > 0, got {strength!r}")
    return k


def strengthen(vector: np.ndarray, strength: float) -> np.ndarray:
    """``u + strength * (vector - u)``, ``u`` the even mixture (the module's docstring); ``vector`` ``(..., 7)``. Strength
    1 returns ``vector`` itself (as float32), so a plain request is bit for bit what it was without a strength."""
    k = check_strength(strength)
    vector = np.asarray(vector, np.float32)
    if k == 1:
        return vector
    even = np.float32(1.0 / len(STYLES))
    return (even + np.float32(k) * (vector - even)).astype(np.float32)


def style_strengths(spec: str | float | dict | None) -> dict[str, float]:
    """Each style's strength from ``spec``: one number for all (``2``), or per style (``elderly=6,active=1``: the
    styles not named keep 1), or such a dict; None: 1 for every style."""
    if spec is None:
        return dict.fromkeys(STYLES, 1.0)
    if isinstance(spec, dict):
        items = spec.items()
    elif isinstance(spec, str) and "=" in spec:
        items = [part.partition("=")[::2] for part in spec.split(",")]
    else:
        return dict.fromkeys(STYLES, check_strength(spec))
    out = dict.fromkeys(STYLES, 1.0)
    for name, value in items:
        name = name.strip()
        if name not in STYLES:
            raise ValueError(f"style strength: unknown style {name!r} in {spec!r}; choose from {list(STYLES)}")
        out[name] = check_strength(value)
    return out


def blend(a: str, b: str, steps: int) -> list[tuple[float, np.ndarray]]:
    """``steps`` mixtures from style ``a`` to style ``b``: ``[(share of b, vector), ...]``, ``a`` first, ``b`` last."""
    va, vb = style_vector(a), style_vector(b)
    return [(float(t), (1 - t) * va + t * vb) for t in np.linspace(0.0, 1.0, steps)]
