"""Joint rotations from joint positions on a BVH rig (inverse kinematics), in JAX.

Given world positions of the rig's pose joints ``p_j(t)`` (metres, Y up, ``(F, J, 3)`` in ``rig.pose_joints``
order), find per frame the translation of the trajectory joint and the local rotation ``R_j`` of every joint
that has pose-joint children, so that the rig's forward kinematics::

    x_j = x_parent + W_parent @ o_j,        W_j = W_parent @ R_j        (o_j: the joint's offset)

reproduces the positions. Two stages:

1. Closed form, frame by frame. A joint with one pose child takes the smallest rotation (no twist about the
   bone) that turns its child's offset, from the capture's first-frame rotation, onto the target bone
   direction. A joint with several (the hips, the chest) takes the rotation that best aligns all of its
   children's offsets with their target directions (Kabsch, by SVD): the children fix its twist. Leaves
   (head, hands, toes) keep the capture's first-frame local rotation, which positions do not determine.
2. Refinement: all frames at once, ``R_j = R_j^0 exp([d_j]_x)`` by L-BFGS (optax), the translation kept from
   stage 1 (so the root trajectory is exact), on
   ``sum_t sum_j |x_j(t) - p_j(t)|^2 + smoothness * sum_t sum_j |R_j(t) - R_j(t-1)|_F^2 + anchor * |d|^2``.
   Where the generated bone lengths equal the rig's, stage 1 is already exact and stage 2 keeps it; where
   they differ, stage 2 spreads the error along each chain instead of piling it up at the extremities.

The generated bone lengths are reported beside the fit (:func:`bone_length_report`).
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
import optax

from ..data.bvh import BVH, local_transforms
from ..data.rig import Rig, RigError


@dataclass(frozen=True)
class FitSettings:
    iterations: int = 60
    smoothness: float = 1e-4  # per (frame, joint), against position errors in m^2
    anchor: float = 1e-4  # pulls the refinement toward the closed-form rotations (keeps the twist)


# ------------------------------------------------------------------------------------------- rig layout


@dataclass(frozen=True)
class _Layout:
    parents: tuple[int, ...]  # per hierarchy joint (End Sites dropped)
    trans: np.ndarray  # (N, 3) static local translations, metres
    rots: np.ndarray  # (N, 3, 3) static (first frame) local rotations
    pose_index: tuple[int, ...]  # hierarchy index of each pose joint
    fitted: tuple[int, ...]  # hierarchy joints whose rotation is fitted
    children: dict  # fitted joint -> its pose children (hierarchy indices)
    trajectory: int
    keep: tuple[int, ...]  # indices into rig.joints of the non-End-Site joints


def _layout(rig: Rig) -> _Layout:
    keep = tuple(i for i, j in enumerate(rig.joints) if not j.end_site)
    remap = {old: new for new, old in enumerate(keep)}
    first = rig.empty_bvh(1, rig.fps)
    trans, rots = local_transforms(first)
    trans, rots = trans[0, list(keep)] / rig.units_per_metre, rots[0, list(keep)]
    parents = tuple(remap.get(rig.joints[i].parent, -1) for i in keep)
    names = [rig.joints[i].name for i in keep]
    pose_index = tuple(names.index(n) for n in rig.pose_joints)
    pose_set = set(pose_index)
    for j in range(len(keep)):
        if j not in pose_set and any(parents[c] == j for c in pose_set) and parents[j] >= 0:
            raise RigError(f"rig: joint {names[j]!r} lies between pose joints but is not one of them; "
                           "inverse kinematics needs every joint between the trajectory joint and the pose joints")
    children = {j: tuple(c for c in pose_index if parents[c] == j) for j in pose_index}
    fitted = tuple(j for j in pose_index if children[j])
    return _Layout(parents, trans, rots, pose_index, fitted, {j: children[j] for j in fitted},
                   names.index(rig.trajectory_joint), keep)


# ------------------------------------------------------------------------------------------ rotations


def _exp(v):
    """Rotation matrices from rotation vectors ``(..., 3)`` (Rodrigues; exact at 0)."""
    theta2 = jnp.sum(v * v, axis=-1)[..., None, None]
    small = theta2 < 1e-8
    safe2 = jnp.where(small, 1.0, theta2)  # keeps the unused branch (and its derivative) finite near 0
    theta = jnp.sqrt(safe2)
    a = jnp.where(small, 1.0 - theta2 / 6.0, jnp.sin(theta) / theta)
    b = jnp.where(small, 0.5 - theta2 / 24.0, (1.0 - jnp.cos(theta)) / safe2)
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    o = jnp.zeros_like(x)
    k = jnp.stack([jnp.stack([o, -z, y], -1), jnp.stack([z, o, -x], -1), jnp.stack([-y, x, o], -1)], -2)
    return jnp.eye(3, dtype=v.dtype) + a * k + b * (k @ k)


def _align(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation taking unit vectors ``a`` to ``b`` ``(F, 3)``; a half turn for opposite ones."""
    v = np.cross(a, b)
    c = np.sum(a * b, axis=-1)
    k = np.zeros(a.shape[:-1] + (3, 3))
    k[..., 0, 1], k[..., 0, 2], k[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    k = k - np.swapaxes(k, -1, -2)
    opposite = c < -1.0 + 1e-9
    out = np.eye(3) + k + (k @ k) / np.maximum(1.0 + c, 1e-9)[..., None, None]
    if opposite.any():  # a half turn about any axis perpendicular to a
        perp = np.cross(a[opposite], np.where(np.abs(a[opposite, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]]))
        perp /= np.linalg.norm(perp, axis=-1, keepdims=True)
        out[opposite] = 2 * perp[:, :, None] * perp[:, None, :] - np.eye(3)
    return out


def _kabsch(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """``R`` minimising ``sum_c |R src_c - dst_c|^2`` per frame: ``src`` ``(C, 3)``, ``dst`` ``(F, C, 3)``."""
    h = np.einsum("ca,fcb->fab", src, dst)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.swapaxes(vt, -1, -2) @ np.swapaxes(u, -1, -2)))
    fix = np.ones(h.shape[:-1])
    fix[:, -1] = d
    return np.swapaxes(vt, -1, -2) @ (fix[..., None] * np.swapaxes(u, -1, -2))


def closed_form(rig: Rig, world: np.ndarray, layout: _Layout | None = None):
    """Stage 1: local rotations of the fitted joints ``(F, len(fitted), 3, 3)`` and the trajectory joint's local
    translation ``(F, 3)`` (metres)."""
    lay = layout or _layout(rig)
    f = world.shape[0]
    target = {j: world[:, k] for k, j in enumerate(lay.pose_index)}
    w_rot, w_pos = {}, {}
    local, translation = {}, None
    for j, p in enumerate(lay.parents):
        parent_rot = w_rot[p] if p >= 0 else np.broadcast_to(np.eye(3), (f, 3, 3))
        parent_pos = w_pos[p] if p >= 0 else np.zeros((f, 3))
        if j == lay.trajectory:
            translation = np.einsum("fba,fb->fa", parent_rot, target[j] - parent_pos)
        w_pos[j] = target[j] if j in target else parent_pos + parent_rot @ lay.trans[j]
        base = parent_rot @ lay.rots[j]
        if j in lay.children:
            kids = lay.children[j]
            dirs = np.stack([target[c] - target[j] for c in kids], axis=1)  # (F, C, 3)
            if len(kids) == 1:
                a = base @ lay.trans[kids[0]]
                a /= np.maximum(np.linalg.norm(a, axis=-1, keepdims=True), 1e-12)
                b = dirs[:, 0] / np.maximum(np.linalg.norm(dirs[:, 0], axis=-1, keepdims=True), 1e-12)
                world_rot = _align(a, b) @ base
            else:
                world_rot = _kabsch(lay.trans[list(kids)], dirs)
            local[j] = np.swapaxes(parent_rot, -1, -2) @ world_rot
            w_rot[j] = world_rot
        else:
            w_rot[j] = base
    return np.stack([local[j] for j in lay.fitted], axis=1), translation


# ------------------------------------------------------------------------------------------ refinement


def _forward(lay: _Layout, local_fitted, translation):
    """World positions of the pose joints ``(F, J, 3)`` from fitted local rotations and the translation."""
    f = translation.shape[0]
    slot = {j: i for i, j in enumerate(lay.fitted)}
    w_rot, w_pos = {}, {}
    for j, p in enumerate(lay.parents):
        rot = local_fitted[:, slot[j]] if j in slot else jnp.broadcast_to(jnp.asarray(lay.rots[j]), (f, 3, 3))
        tr = translation if j == lay.trajectory else jnp.broadcast_to(jnp.asarray(lay.trans[j]), (f, 3))
        if p < 0:
            w_rot[j], w_pos[j] = rot, tr
        else:
            w_pos[j] = w_pos[p] + jnp.einsum("fab,fb->fa", w_rot[p], tr)
            w_rot[j] = w_rot[p] @ rot
    return jnp.stack([w_pos[j] for j in lay.pose_index], axis=1)


def _refine(lay: _Layout, settings: FitSettings, target, rot0, trans0):
    def loss(params):
        local = rot0 @ _exp(params["d"])
        err = jnp.sum((_forward(lay, local, trans0) - target) ** 2)
        smooth = jnp.sum((local[1:] - local[:-1]) ** 2)
        return err + settings.smoothness * smooth + settings.anchor * jnp.sum(params["d"] ** 2)

    opt = optax.lbfgs()
    value_and_grad = optax.value_and_grad_from_state(loss)
    params = {"d": jnp.zeros(rot0.shape[:-1], rot0.dtype)}

    def body(carry, _):
        params, state = carry
        value, grad = value_and_grad(params, state=state)
        updates, state = opt.update(grad, state, params, value=value, grad=grad, value_fn=loss)
        return (optax.apply_updates(params, updates), state), value

    (params, _), _ = jax.lax.scan(body, (params, opt.init(params)), None, length=settings.iterations)
    return rot0 @ _exp(params["d"])


_compiled: dict = {}


def _refine_compiled(rig: Rig, lay: _Layout, settings: FitSettings):
    """One compiled refinement per rig and settings (recompiled only for a new number of frames)."""
    import json

    key = (json.dumps(rig.to_dict()), settings)
    if key not in _compiled:
        _compiled[key] = jax.jit(lambda *a: _refine(lay, settings, *a))
    return _compiled[key]


# --------------------------------------------------------------------------------------------- public


def check_positions(rig: Rig, world) -> np.ndarray:
    """``world`` as float64 ``(F, J, 3)``; a clear error for a wrong shape or non-finite values."""
    world = np.asarray(world, dtype=np.float64)
    j = len(rig.pose_joints)
    if world.ndim != 3 or world.shape[1:] != (j, 3):
        raise ValueError(f"inverse kinematics: positions must have shape (frames, {j}, 3) for the rig's {j} pose "
                         f"joints ({', '.join(rig.pose_joints[:3])}, ...), got {world.shape}")
    if world.shape[0] < 1:
        raise ValueError("inverse kinematics: positions hold no frames")
    bad = ~np.isfinite(world).all(axis=(1, 2))
    if bad.any():
        raise ValueError(f"inverse kinematics: {int(bad.sum())} frames hold non-finite positions "
                         f"(first: frame {int(np.argmax(bad))}); nothing was written")
    return world


def fit(rig: Rig, world, settings: FitSettings = FitSettings(), fps: float | None = None) -> BVH:
    """A BVH of ``rig`` whose forward kinematics reproduces ``world`` (metres, ``(F, J, 3)``) at ``fps``
    (default the rig's). Rotation channels are Euler angles in each joint's own channel order, unwrapped over
    time; the trajectory joint's position channels carry the fitted translation; every other channel keeps
    the capture's first-frame value."""
    from scipy.spatial.transform import Rotation

    world = check_positions(rig, world)
    lay = _layout(rig)
    rot0, trans0 = closed_form(rig, world, lay)
    if settings.iterations > 0 and len(world) > 1:
        rot = _refine_compiled(rig, lay, settings)(jnp.asarray(world, jnp.float32), jnp.asarray(rot0, jnp.float32),
                                                   jnp.asarray(trans0, jnp.float32))
        # Re-orthonormalise the float32 result before converting to Euler angles.
        u, _, vt = np.linalg.svd(np.asarray(rot, np.float64))
        rot, trans = u @ vt, trans0
    else:
        rot, trans = rot0, trans0
    bvh = rig.empty_bvh(len(world), fps or rig.fps)
    cols = bvh.channel_offsets()
    for slot, j in enumerate(lay.fitted):
        joint = rig.joints[lay.keep[j]]
        names = [c for c in joint.channels if c.endswith("rotation")]
        if len(names) != 3:
            raise RigError(f"rig: joint {joint.name!r} needs three rotation channels to be posed, has {joint.channels}")
        angles = Rotation.from_matrix(rot[:, slot]).as_euler("".join(c[0] for c in names), degrees=True)
        angles = np.rad2deg(np.unwrap(np.deg2rad(angles), axis=0))
        for k, name in enumerate(names):
            bvh.motion[:, cols[lay.keep[j]] + joint.channels.index(name)] = angles[:, k]
    traj = rig.joints[lay.keep[lay.trajectory]]
    for axis, name in enumerate(("Xposition", "Yposition", "Zposition")):
        if name not in traj.channels:
            raise RigError(f"rig: the trajectory joint {traj.name!r} has no {name} channel")
        bvh.motion[:, cols[lay.keep[lay.trajectory]] + traj.channels.index(name)] = trans[:, axis] * rig.units_per_metre
    return bvh


def pose_positions(rig: Rig, bvh: BVH) -> np.ndarray:
    """World positions (metres) of the rig's pose joints in a BVH of that rig, by the reader's own forward
    kinematics: what a tool that opens the file shows."""
    from ..data.bvh import forward_kinematics

    names = bvh.names
    return forward_kinematics(bvh)[:, [names.index(n) for n in rig.pose_joints]] / rig.units_per_metre


def bone_length_report(rig: Rig, world) -> dict:
    """Each bone's generated length against the rig's (metres): mean and largest absolute difference per bone."""
    lay = _layout(rig)
    world = np.asarray(world, np.float64)
    out = {}
    for k, j in enumerate(lay.pose_index):
        p = lay.parents[j]
        if p < 0 or p not in lay.pose_index:
            continue
        rest = float(np.linalg.norm(lay.trans[j]))
        length = np.linalg.norm(world[:, k] - world[:, lay.pose_index.index(p)], axis=-1)
        out[rig.pose_joints[k]] = {"rig_m": rest, "mean_abs_diff_m": float(np.mean(np.abs(length - rest))),
                                   "max_abs_diff_m": float(np.max(np.abs(length - rest)))}
    return out
