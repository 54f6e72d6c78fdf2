"""Foot carry: each foot joint in contact is drawn toward where it stood in the world in the previous frame.

In the root's local frame a planted foot moves backwards by exactly the root's motion. For a joint ``p`` (local
``(x, y, z)`` in metres, :mod:`moglow_jax.data.features`) of frame ``t - 1`` and the control ``c_t = (lateral,
forward, dtheta)``, the same world point seen from root ``t`` is

    q = R(dtheta)^T (p - (lateral, 0, forward)),     R(a)^T (x, z) = (cos a x - sin a z,  sin a x + cos a z),  q_y = p_y

MoGlow with a carry puts a conditional affine map after its flow ``f`` (per carried feature, in normalised units),
weighted by the joint's own contact ``w`` (of the previous frame, ``weight="previous"``; of the frame itself,
``"current"``; the larger of the two, ``"either"``; or the smaller, ``"both"``), read as a number, ``w = clip(contact, 0, 1)``
(``contact="clipped"``), or as set or not, ``w = 1[contact > 0.5]`` (``contact="level"``: the level every other
reader of the sampled contacts uses, :data:`moglow_jax.data.dataset.CONTACT_LEVEL`)::

    x_t = q + r_t * (f(z_t | cond_t) - q) = (1 - r_t) q + r_t f,      r_t = r ** w,      r = s_planted / s_swing

For a swinging joint (``w = 0``) the flow's output is the pose, as without a carry. For a planted one (``w = 1``) the
flow's output, still a position, is drawn toward ``q`` by the factor ``r``: the spread of a planted joint's motion
(``x_t - q``) over the spread of a swinging one's (``x_t - x_{t-1}``) in the training data (statistics saved with the
model), about 0.1. So the flow's usual uncertainty about where a foot is becomes a planted foot's millimetres, and a
foot lifts only where the flow puts it far from ``q``. The flow always outputs positions, in both cases, so a
rollout cannot drift away the way a model of the feet's frame-to-frame motion can. Every other feature passes
unchanged. The contacts the model is trained on are dequantised (0 or 1 plus noise of standard deviation 0.1), so
the two readings differ little there; they differ where a sample's contact falls between the two (``"clipped"``
half pulls such a joint, which then creeps; ``"level"`` holds it or lets it swing). With the previous contact the
map depends only on ``cond_t`` (the previous pose and the current
control); with the current one it also reads the frame's own contact features, which it passes unchanged, so it is
triangular (the inverse reads them first). Either way the likelihood stays exact: the normalising direction adds
``-sum(log r_t)`` to the flow's log-determinant. The contacts are measured with central differences
(:func:`moglow_jax.data.features.foot_contacts`), so the frame a foot lifts is already out of contact: with the
current contact that frame swings freely, with the previous one it is drawn toward ``q`` and the flow must undo it.
(With data dropout a dropped previous pose reads as zeros, the mean pose: the map stays a bijection, but carries
nothing useful there.)
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import jax.numpy as jnp
import numpy as np

from ..data.dataset import CONTACT_LEVEL
from ..data.features import CONTACT_JOINTS

#: The joints carried: those with a contact feature, each paired with its own.
CARRIED_JOINTS = CONTACT_JOINTS
#: Whose contact weights the carry: the previous frame's (a function of the conditioning alone), the frame's own, the
#: larger of the two, or the smaller (held in both frames: a landing and a lift swing freely).
WEIGHTS = ("previous", "current", "either", "both")
#: How the swinging spread is measured (:meth:`FootCarry.fit`).
SWINGS = ("step", "acceleration")
#: How a contact feature becomes the weight ``w``: clipped to [0, 1], or 1 above the contact level and 0 below.
CONTACT_READS = ("clipped", "level")
#: Whose contact a joint is weighted by: its own, or its foot's (the larger of its heel's and its toe's), so that the
#: heel and the toe of a foot are drawn toward where they stood together and the foot's bone keeps its length.
JOINT_READS = ("own", "foot")
#: The carried joints of each foot, as index pairs into ``CARRIED_JOINTS`` (heel, toe).
FEET = tuple((CARRIED_JOINTS.index(f"Foot_{s}"), CARRIED_JOINTS.index(f"Toes_{s}")) for s in ("L", "R"))


def foot_weights(xp, w):
    """Weights ``(..., J)`` of the carried joints with each foot's heel and toe given the larger of their two."""
    out = [None] * len(CARRIED_JOINTS)
    for heel, toe in FEET:
        both = xp.maximum(w[..., heel], w[..., toe])
        out[heel] = out[toe] = both
    return xp.stack(out, axis=-1)


def _check_choice(setting: str, value: str, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise ValueError(f"{setting} must be one of {', '.join(allowed)}, got {value!r}")


def check_settings(swing: str, weight: str, planted_factor: float, contact: str = "clipped", joint: str = "own") -> None:
    """Names the first of the carry's settings (``foot_carry_swing``, ``foot_carry_weight``,
    ``foot_carry_planted_factor``, ``foot_carry_contact``, ``foot_carry_joint``) that is not one the carry accepts."""
    _check_choice("foot_carry_swing", swing, SWINGS)
    _check_choice("foot_carry_weight", weight, WEIGHTS)
    if not (np.isfinite(planted_factor) and planted_factor > 0):
        raise ValueError(f"foot_carry_planted_factor must be a positive number, got {planted_factor!r}")
    _check_choice("foot_carry_contact", contact, CONTACT_READS)
    _check_choice("foot_carry_joint", joint, JOINT_READS)


def carried_position(xp, p, control):
    """``q`` ``(..., J, 3)`` from the previous local positions ``p`` ``(..., J, 3)`` and the controls ``(..., 3)``
    (metres, radians; ``xp``: numpy or jax.numpy)."""
    lateral, forward, dtheta = control[..., None, 0], control[..., None, 1], control[..., None, 2]
    c, s = xp.cos(dtheta), xp.sin(dtheta)
    qx, qz = p[..., 0] - lateral, p[..., 2] - forward
    return xp.stack([c * qx - s * qz, p[..., 1], s * qx + c * qz], axis=-1)


def freeze_fields(obj, skip=()) -> None:
    """Every field of the frozen dataclass ``obj`` but ``skip`` as a tuple (of tuples, for a table): from JSON lists,
    so the configuration stays hashable; fields named ``*index`` hold ints, the others floats."""
    for f in fields(obj):
        if f.name in skip:
            continue
        cast = int if f.name.endswith("index") else float
        value = np.asarray(getattr(obj, f.name), dtype=np.float64)
        tup = tuple(tuple(cast(v) for v in row) for row in value) if value.ndim == 2 else tuple(cast(v) for v in value)
        object.__setattr__(obj, f.name, tup)


@dataclass(frozen=True)
class FootCarry:
    """Where the carried joints' features are in the model's pose vector, their normalisation and spreads.

    Per carried joint: ``index`` its model features ``(x, y, z)``, ``contact_index`` its contact feature, ``mean``
    and ``std`` the normaliser's statistics of its coordinates, ``contact_mean`` and ``contact_std`` those of its
    contact, ``planted_scale`` and ``swing_scale`` (``s_planted``, ``s_swing``: normalised units, per coordinate);
    ``control_mean``, ``control_std``: of ``(lateral, forward, dtheta)``; ``weight``: whose contact weights the
    map (:data:`WEIGHTS`); ``contact``: how a contact becomes the weight (:data:`CONTACT_READS`; runs saved before
    the setting were trained with ``"clipped"``); ``joint``: whose contact weights each joint (:data:`JOINT_READS`;
    runs saved before the setting: ``"own"``).
    """

    index: tuple[tuple[int, int, int], ...]
    contact_index: tuple[int, ...]
    mean: tuple[tuple[float, float, float], ...]
    std: tuple[tuple[float, float, float], ...]
    contact_mean: tuple[float, ...]
    contact_std: tuple[float, ...]
    planted_scale: tuple[tuple[float, float, float], ...]
    swing_scale: tuple[tuple[float, float, float], ...]
    control_mean: tuple[float, float, float]
    control_std: tuple[float, float, float]
    weight: str = "previous"
    contact: str = "clipped"
    joint: str = "own"

    def __post_init__(self):
        _check_choice("foot_carry_weight", self.weight, WEIGHTS)
        _check_choice("foot_carry_contact", self.contact, CONTACT_READS)
        _check_choice("foot_carry_joint", self.joint, JOINT_READS)
        freeze_fields(self, skip=("weight", "contact", "joint"))
        n = len(self.index)
        per_joint = ("index", "mean", "std", "planted_scale", "swing_scale")
        if n == 0 or any(np.shape(getattr(self, k)) != (n, 3) for k in per_joint) or any(
                len(getattr(self, k)) != n for k in ("contact_index", "contact_mean", "contact_std")):
            raise ValueError(f"FootCarry: every carried joint needs 3 coordinate features and a contact, with their "
                             f"statistics; got shapes { {f.name: np.shape(getattr(self, f.name)) for f in fields(self)} }")
        if len(self.control_mean) != 3 or len(self.control_std) != 3:
            raise ValueError("FootCarry: the control has 3 features (lateral, forward, dtheta)")
        if min(min(row) for row in self.planted_scale + self.swing_scale) <= 0:
            raise ValueError(f"FootCarry: the scales must be positive, got {self.planted_scale}, {self.swing_scale}")

    @classmethod
    def fit(cls, features, normaliser, pose_joints, swing: str = "step", weight: str = "previous",
            planted_factor: float = 1.0, contact: str = "clipped", joint: str = "own") -> FootCarry:
        """The carry for a model of ``normaliser``'s features (:class:`moglow_jax.data.dataset.Normaliser`) whose
        joints are ``pose_joints``, with ``planted_scale`` and ``swing_scale`` measured on ``features`` (the training
        clips' :class:`~moglow_jax.data.features.Features`). ``swing``: the swinging spread is that of ``x_t - x_{t-1}``
        ("step") or of ``x_t - 2 x_{t-1} + x_{t-2}`` ("acceleration": what the flow cannot tell from the past, so
        ``r`` balances the flow's uncertainty in the two cases). ``weight``: a joint counts as planted where its
        contact in the previous frame (``"previous"``), in the frame itself (``"current"``), in either
        (``"either"``) or in both (``"both"``) is set. ``planted_factor``: ``planted_scale`` is this factor times the
        measured spread (below 1: a harder pull; the likelihood is exact for any positive factor). ``contact``: how
        the map reads a contact (:data:`CONTACT_READS`); ``joint``: whose contact (:data:`JOINT_READS`). A skeleton
        without the carried joints or contacts, or with
        their features dropped as constant, is an error naming what is missing."""
        check_settings(swing, weight, planted_factor, contact, joint)
        joints = list(pose_joints)
        missing = [n for n in CARRIED_JOINTS if n not in joints]
        if missing or normaliser.num_contacts != len(CARRIED_JOINTS):
            raise ValueError(f"foot_carry needs the joints {', '.join(CARRIED_JOINTS)} and their foot contacts in the "
                             f"pose; missing joints: {missing or 'none'}, contacts: {normaliser.num_contacts} "
                             f"(set foot_contacts=true, or foot_carry=false)")
        full = np.array([[3 * joints.index(n) + a for a in range(3)] for n in CARRIED_JOINTS])
        contact_cols = np.flatnonzero(normaliser.contact)  # in CONTACT_JOINTS order
        if not normaliser.modelled[np.concatenate([full.ravel(), contact_cols])].all():
            raise ValueError("foot_carry: the carried joints' features are constant in the training data and dropped "
                             "(constant_features=drop); use constant_features=jitter")
        model_index = np.cumsum(normaliser.modelled) - 1  # full feature index -> the model's index
        joint_index = [joints.index(n) for n in CARRIED_JOINTS]
        planted, swung = [], []  # departures from the prediction, metres, NaN where the other case holds
        first = 1 if swing == "step" else 2  # the first frame with a prediction
        for f in features:
            x, p = f.poses[first:, joint_index], f.poses[first - 1 : -1, joint_index]
            before, now = f.contacts[first - 1 : -1] > 0.5, f.contacts[first:] > 0.5
            down = {"previous": before, "current": now, "either": before | now, "both": before & now}[weight]
            down = (foot_weights(np, down.astype(float)) > 0.5 if joint == "foot" else down)[..., None]
            planted.append(np.where(down, x - carried_position(np, p, f.controls[first:]), np.nan))
            moved = x - p if swing == "step" else x - 2 * p + f.poses[:-2, joint_index]
            swung.append(np.where(down, np.nan, moved))
        spreads = []
        for name, d in (("planted", planted), ("swinging", swung)):
            d = np.concatenate(d)
            if (~np.isnan(d[..., 0])).sum(0).min() < 2:
                raise ValueError(f"foot_carry: the training clips have fewer than 2 {name} frames of some carried joint")
            spreads.append(np.sqrt(np.nanmean(d**2, axis=0)))  # (J, 3), about zero
        std = normaliser.pose_std[full]
        planted_scale = np.maximum(planted_factor * spreads[0] / std, 1e-3)
        return cls(model_index[full], model_index[contact_cols], normaliser.pose_mean[full], std,
                   normaliser.pose_mean[contact_cols], normaliser.pose_std[contact_cols], planted_scale,
                   np.maximum(spreads[1] / std, 1e-3), normaliser.control_mean, normaliser.control_std, weight, contact,
                   joint)

    def affine(self, cond, pose_dim: int, tau: int, control_dim: int, pose=None):
        """``(mu, log_sigma)``, each ``(..., pose_dim)`` in normalised units, such that ``x_t = mu + exp(log_sigma) * f``
        (``mu = (1 - r_t) q``, ``log_sigma = log r_t``), from ``cond_t`` ``(..., cond_dim)``
        (the layout of :func:`moglow_jax.models.windows.conditioning`: the previous pose is its ``tau``-th pose
        slot, the current control its ``tau + 1``-th control slot); 0 outside the carried features. ``pose``
        ``(..., pose_dim)``: ``x_t`` or ``f``, which agree on the contact features the map passes unchanged; read
        (and required) unless ``weight="previous"``."""
        dtype = cond.dtype
        const = lambda v: jnp.asarray(v, dtype)
        prev = cond[..., (tau - 1) * pose_dim : tau * pose_dim]
        offset = tau * pose_dim + tau * control_dim
        control = cond[..., offset : offset + 3] * const(self.control_std) + const(self.control_mean)
        index = np.asarray(self.index)
        p = prev[..., index] * const(self.std) + const(self.mean)  # (..., J, 3) metres
        if self.weight != "previous" and pose is None:
            raise ValueError(f"FootCarry.affine: weight={self.weight!r} reads the frame's own contacts; pass pose")
        def contact(v):
            c = v[..., list(self.contact_index)] * const(self.contact_std) + const(self.contact_mean)
            return jnp.clip(c, 0.0, 1.0) if self.contact == "clipped" else (c > CONTACT_LEVEL).astype(dtype)

        if self.weight == "previous":
            w = contact(prev)
        elif self.weight == "current":
            w = contact(pose)
        elif self.weight == "either":
            w = jnp.maximum(contact(prev), contact(pose))
        else:
            w = jnp.minimum(contact(prev), contact(pose))
        if self.joint == "foot":
            w = foot_weights(jnp, w)
        q = (carried_position(jnp, p, control) - const(self.mean)) / const(self.std)
        log_sigma = w[..., None] * jnp.log(const(self.planted_scale) / const(self.swing_scale))
        mu = (1 - jnp.exp(log_sigma)) * q
        flat = index.ravel().tolist()
        zeros = jnp.zeros(cond.shape[:-1] + (pose_dim,), dtype)
        shape = cond.shape[:-1] + (index.size,)
        return zeros.at[..., flat].set(mu.reshape(shape)), zeros.at[..., flat].set(log_sigma.reshape(shape))
