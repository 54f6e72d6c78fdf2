"""Bone carry: each carried joint's distance from its parent drawn toward the bone's length.

MoGlow's pose is joint positions, and nothing in a flow over positions keeps a bone's length: the samples' hands
and feet wander a few centimetres off their bones (the capture's stay within millimetres). As the foot carry
(:mod:`.foot_carry`) does for planted feet, the bone carry puts a fixed bijection between the flow and the pose, so
that the flow's usual uncertainty becomes a small one where the data's is small. For a carried joint ``j`` with
parent ``p`` (positions in metres, the root's local frame), the flow-side position ``f_j`` and the parent's pose
position ``x_p``::

    d = f_j - x_p,    rho = |d|,    x_j = x_p + L_j (rho / L_j)^r  d / rho            (generative direction)

a radial power map about the parent: the direction is kept, a joint at the bone's length ``L_j`` (the training
clips' median) stays where it is, and its log-distance from ``L_j`` is scaled by ``r`` (``0 < r <= 1``): the flow's
``(rho / L)`` of ``1.2`` becomes ``1.2^r``. Parents are mapped before their children (a carried joint's parent may be
carried too). Normalising direction, from the pose ``x``: ``rho' = |x_j - x_p|``, ``rho = L (rho' / L)^(1/r)``,
``f_j = x_p + rho (x_j - x_p) / rho'``. Every other feature passes unchanged. The map is triangular (``f_j`` reads
``x_j`` and ``x_p``), and a radial map scaling ``rho`` to ``phi(rho)`` has the Jacobian determinant
``phi'(rho) (phi(rho) / rho)^2``, so the normalising direction adds, per carried joint and frame,

    log|det| = -log r + 3 (log rho - log rho')

(the features' normalisation scales each coordinate of ``f_j`` and ``x_j`` alike, which leaves the determinant as
it is). The likelihood stays exact.

With the foot carry, ``order`` says which comes first in the generative direction. ``"before_foot_carry"`` (flow,
bone carry, foot carry): a swinging heel or toe (the foot carry's identity) is placed on its bone, a planted one is
then drawn toward where it stood, off its bone. ``"after_foot_carry"`` (flow, foot carry, bone carry): a planted
heel or toe is drawn toward where it stood, then onto its bone, so every carried bone keeps its length in the
output (the flow then models a planted foot's departures from its bone, scaled up by both maps). A joint the foot
carry does not hold is not changed by it, so for those the order does not matter. By default the elbows, the
hands and the knees are carried (:data:`DEFAULT_JOINTS`); ``bone_carry_joints`` may add the heels (``Foot_S``) and
toes (``Toes_S``) (``experiments/naturalness/README.md``, the study: before the foot carry they train badly).
"""

from __future__ import annotations

from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

from .foot_carry import freeze_fields

#: The joints the bone carry holds by default: the elbows, the hands and the knees (the bones that stretch most
#: in samples and that the foot carry does not hold).
DEFAULT_JOINTS = ("LowerArm_L", "Hand_L", "LowerArm_R", "Hand_R", "LowerLeg_L", "LowerLeg_R")
#: Where the bone carry sits in the generative direction relative to the foot carry.
ORDERS = ("before_foot_carry", "after_foot_carry")


def check_order(order: str) -> None:
    """An error naming ``bone_carry_order`` unless ``order`` is one of :data:`ORDERS`."""
    if order not in ORDERS:
        raise ValueError(f"bone_carry_order must be one of {', '.join(ORDERS)}, got {order!r}")


@dataclass(frozen=True)
class BoneCarry:
    """Per carried joint, parents first: ``index`` its model features ``(x, y, z)``, ``parent_index`` its parent's,
    ``mean`` / ``std`` and ``parent_mean`` / ``parent_std`` the normaliser's statistics of those coordinates,
    ``length`` the bone's length (metres); ``ratio`` is ``r``; ``order`` one of :data:`ORDERS` (runs saved
    before the setting: ``"before_foot_carry"``)."""

    index: tuple[tuple[int, int, int], ...]
    parent_index: tuple[tuple[int, int, int], ...]
    mean: tuple[tuple[float, float, float], ...]
    std: tuple[tuple[float, float, float], ...]
    parent_mean: tuple[tuple[float, float, float], ...]
    parent_std: tuple[tuple[float, float, float], ...]
    length: tuple[float, ...]
    ratio: float = 0.1
    order: str = "before_foot_carry"

    def __post_init__(self):
        check_order(self.order)
        freeze_fields(self, skip=("ratio", "order"))
        n = len(self.length)
        per_joint = ("index", "parent_index", "mean", "std", "parent_mean", "parent_std")
        if n == 0 or any(np.shape(getattr(self, k)) != (n, 3) for k in per_joint):
            raise ValueError(f"BoneCarry: every carried joint needs 3 features, its parent's, and their statistics; got "
                             f"shapes { {k: np.shape(getattr(self, k)) for k in per_joint + ('length',)} }")
        if not 0 < float(self.ratio) <= 1:
            raise ValueError(f"bone_carry_ratio must be in (0, 1], got {self.ratio}")
        if min(self.length) <= 0 or min(min(r) for r in self.std + self.parent_std) <= 0:
            raise ValueError("BoneCarry: the bones' lengths and the features' spreads must be positive")

    @classmethod
    def fit(cls, features, normaliser, pose_joints, parents, ratio: float = 0.1,
            joints=DEFAULT_JOINTS, order: str = "before_foot_carry") -> BoneCarry:
        """The carry for a model of ``normaliser``'s features whose joints are ``pose_joints`` with ``parents``;
        each bone's length is its median over ``features`` (the training clips' local poses)."""
        names = list(pose_joints)
        missing = [j for j in joints if j not in names]
        if missing or not joints or len(set(joints)) != len(joints):
            raise ValueError(f"bone_carry_joints: {list(joints)} must be distinct pose joints; not in the pose: "
                             f"{missing or 'none'} (the pose joints: {', '.join(names)})")
        carried = sorted(names.index(j) for j in joints)  # the capture's order: parents before children
        if any(parents[j] < 0 for j in carried):
            raise ValueError("bone_carry: the root joint has no bone to carry")
        full = lambda j: np.array([3 * j + a for a in range(3)])
        cols = np.concatenate([full(j) for j in carried] + [full(parents[j]) for j in carried])
        if not normaliser.modelled[cols].all():
            raise ValueError("bone_carry: a carried joint's features are constant in the training data and dropped "
                             "(constant_features=drop); use constant_features=jitter")
        model_index = np.cumsum(normaliser.modelled) - 1
        poses = np.concatenate([f.poses for f in features])
        length = [float(np.median(np.linalg.norm(poses[:, j] - poses[:, parents[j]], axis=-1))) for j in carried]
        stats = lambda j: (normaliser.pose_mean[full(j)], normaliser.pose_std[full(j)])
        return cls(tuple(model_index[full(j)] for j in carried), tuple(model_index[full(parents[j])] for j in carried),
                   tuple(stats(j)[0] for j in carried), tuple(stats(j)[1] for j in carried),
                   tuple(stats(parents[j])[0] for j in carried), tuple(stats(parents[j])[1] for j in carried),
                   tuple(length), float(ratio), order)

    def _metres(self, x, k: int, parent: bool):
        idx, mean, std = ((self.parent_index, self.parent_mean, self.parent_std) if parent
                          else (self.index, self.mean, self.std))
        return x[..., list(idx[k])] * jnp.asarray(std[k], x.dtype) + jnp.asarray(mean[k], x.dtype)

    def _set(self, x, k: int, metres):
        value = (metres - jnp.asarray(self.mean[k], x.dtype)) / jnp.asarray(self.std[k], x.dtype)
        return x.at[..., list(self.index[k])].set(value)

    def generate(self, y):
        """The pose ``(..., D)`` (normalised features) from the flow side ``y`` (the generative direction)."""
        x, r = y, float(self.ratio)
        for k, length in enumerate(self.length):
            parent = self._metres(x, k, parent=True)  # the parent as posed (mapped already where it is carried)
            d = self._metres(y, k, parent=False) - parent
            rho = jnp.maximum(jnp.linalg.norm(d, axis=-1, keepdims=True), 1e-9)
            x = self._set(x, k, parent + d * (length * (rho / length) ** r / rho))
        return x

    def normalise(self, x):
        """``(f, log_det)``: the flow side ``(..., D)`` of the pose ``x`` and the map's log-determinant ``(...)``."""
        f, r = x, float(self.ratio)
        log_det = jnp.zeros(x.shape[:-1], x.dtype)
        for k, length in enumerate(self.length):
            parent = self._metres(x, k, parent=True)
            d = self._metres(x, k, parent=False) - parent
            rho_pose = jnp.maximum(jnp.linalg.norm(d, axis=-1), 1e-9)
            log_rho = jnp.log(length) + (jnp.log(rho_pose) - jnp.log(length)) / r
            f = self._set(f, k, parent + d * jnp.exp(log_rho - jnp.log(rho_pose))[..., None])
            log_det = log_det - jnp.log(r) + 3.0 * (log_rho - jnp.log(rho_pose))
        return f, log_det
