"""The Gaussian map: a fixed-capacity pytree with an ``active`` mask.

Parameters are stored unconstrained (``log_scales``, ``opacity_logits``; quaternions are
normalised by the renderer; colours are clipped to [0, 1] at activation). Inactive slots
are culled by the renderer through a NaN opacity: culled Gaussians contribute nothing and
get zero gradients, and ``jnp.where`` keeps NaN out of the parameters' gradients.

Host-side editing (insertion, pruning, growth) happens at keyframes on numpy copies; the
jitted steps only see fixed shapes. Growth multiplies the capacity (one re-jit) and is logged.
"""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Optional, Union

import jax
import jax.numpy as jnp
import numpy as np

from udgs_jax._pytree import pytree_dataclass
from udgs_jax.geometry import Camera

log = logging.getLogger(__name__)

SH_C0 = 0.28209479177387814

#: parameter leaves optimised by mapping (the rest is bookkeeping)
PARAM_FIELDS = ("means", "log_scales", "quats", "colors", "opacity_logits")


@pytree_dataclass
class GaussianMap:
    """Attributes (C = capacity):
    means: [C, 3] world-frame centres.
    log_scales: [C, 3] log standard deviations.
    quats: [C, 4] wxyz (unnormalised).
    colors: [C, 3] RGB (clipped to [0, 1] when rendered).
    opacity_logits: [C] logit of the opacity.
    active: [C] bool slot in use.
    kf_id: [C] int32 keyframe (its index in the keyframe buffer) that created the Gaussian, -1 free.
    birth_frame: [C] int32 frame index at which it was created.
    n_obs: [C] int32 number of later tracked frames in which it was visible.
    grad2d_sum: [C] float32 sum over mapping renders of the view-space positional gradient
        norm (3DGS's densification statistic, in its NDC units); grad2d_count: [C] float32
        number of those renders in which the Gaussian was visible. Reset by densification.
    n_fused: [C] int32 number of keyframe depth targets its distance from the cameras
        averages: 1 when seeded, one more each time ``map_depth_fuse`` moves it
        (udgs_jax.slam.new_keyframe.fuse_map_depth).
    """

    means: jnp.ndarray
    log_scales: jnp.ndarray
    quats: jnp.ndarray
    colors: jnp.ndarray
    opacity_logits: jnp.ndarray
    active: jnp.ndarray
    kf_id: jnp.ndarray
    birth_frame: jnp.ndarray
    n_obs: jnp.ndarray
    grad2d_sum: jnp.ndarray
    grad2d_count: jnp.ndarray
    n_fused: jnp.ndarray

    @property
    def capacity(self) -> int:
        return int(self.means.shape[0])

    def params(self) -> dict:
        return {k: getattr(self, k) for k in PARAM_FIELDS}

    def with_params(self, p: dict) -> "GaussianMap":
        return self.replace(**{k: p[k] for k in PARAM_FIELDS})


def empty_map(capacity: int) -> GaussianMap:
    c = int(capacity)
    return GaussianMap(
        means=jnp.zeros((c, 3), jnp.float32),
        log_scales=jnp.full((c, 3), -5.0, jnp.float32),
        quats=jnp.tile(jnp.array([1.0, 0.0, 0.0, 0.0], jnp.float32), (c, 1)),
        colors=jnp.zeros((c, 3), jnp.float32),
        opacity_logits=jnp.zeros((c,), jnp.float32),
        active=jnp.zeros((c,), bool),
        kf_id=jnp.full((c,), -1, jnp.int32),
        birth_frame=jnp.zeros((c,), jnp.int32),
        n_obs=jnp.zeros((c,), jnp.int32),
        grad2d_sum=jnp.zeros((c,), jnp.float32),
        grad2d_count=jnp.zeros((c,), jnp.float32),
        n_fused=jnp.zeros((c,), jnp.int32),
    )


def activate(g: GaussianMap) -> tuple[jnp.ndarray, ...]:
    """``(means, scales, quats, colors, opacities)`` as ``render`` takes them; inactive
    slots get a NaN opacity (culled)."""
    opac = jnp.where(g.active, jax.nn.sigmoid(g.opacity_logits), jnp.nan)
    return g.means, jnp.exp(g.log_scales), g.quats, jnp.clip(g.colors, 0.0, 1.0), opac


def num_active(g: GaussianMap) -> int:
    return int(np.asarray(g.active).sum())


def to_numpy(g: GaussianMap) -> dict:
    return {k: np.array(v) for k, v in vars(g).items()}


def from_numpy(d: dict) -> GaussianMap:
    return GaussianMap(**{k: jnp.asarray(v) for k, v in d.items()})


def grow(g: GaussianMap, new_capacity: int) -> GaussianMap:
    """Pad every leaf to ``new_capacity`` slots (free slots are inactive)."""
    c = g.capacity
    if new_capacity <= c:
        return g
    pad = empty_map(new_capacity - c)
    return jax.tree.map(lambda a, b: jnp.concatenate([a, b], 0), g, pad)


def grow_tree(tree, old: int, new: int):
    """Pad the leaves of ``tree`` (e.g. an optax state) whose leading dim is ``old`` with zeros."""

    def f(x):
        if hasattr(x, "shape") and x.ndim >= 1 and x.shape[0] == old:
            return jnp.concatenate([x, jnp.zeros((new - old,) + x.shape[1:], x.dtype)], 0)
        return x

    return jax.tree.map(f, tree)


def reset_rows(tree, capacity: int, rows: np.ndarray):
    """Zero the given rows of the leaves of ``tree`` whose leading dim is ``capacity``."""
    rows = jnp.asarray(rows, jnp.int32)

    def f(x):
        if hasattr(x, "shape") and x.ndim >= 1 and x.shape[0] == capacity:
            return x.at[rows].set(0)
        return x

    return jax.tree.map(f, tree)


#: ``insert``'s growth factor applies up to this capacity; beyond it the map doubles. Every
#: render pays for every slot, active or not (about 0.15 us per slot for a forward+backward on
#: the CPU), so a large map's empty slots soon cost more than the compilation (about 7 s for
#: the SLAM's jitted steps) that a larger step saves: a FastDepth run of 69k Gaussians went
#: from 65536 to 262144 slots by a factor of 4.
FAST_GROWTH_LIMIT = 65536


def insert(g: GaussianMap, new: dict, kf_id: int, frame: int, growth: int = 2) -> tuple[GaussianMap, np.ndarray, bool]:
    """Put ``new`` Gaussians into free slots, multiplying the capacity by ``growth`` (by 2
    beyond :data:`FAST_GROWTH_LIMIT`) as often as needed (each new capacity is one more
    compilation of every jitted step).

    Returns ``(map, slots, grown)``; nothing is ever dropped.
    """
    if int(growth) < 2:
        raise ValueError(f"capacity growth factor must be an integer >= 2, got {growth!r}")
    m = len(new["means"])
    active = np.asarray(g.active)
    free = np.flatnonzero(~active)
    grown = False
    while len(free) < m:
        old = g.capacity
        g = grow(g, min(int(growth) * old, max(FAST_GROWTH_LIMIT, 2 * old)))
        log.info("Gaussian map full (%d active + %d new): capacity %d -> %d", int(active.sum()), m, old, g.capacity)
        grown = True
        active = np.asarray(g.active)
        free = np.flatnonzero(~active)
    slots = free[:m]
    if m == 0:
        return g, slots, grown
    d = to_numpy(g)
    for k in PARAM_FIELDS:
        d[k][slots] = new[k]
    d["active"][slots] = True
    d["kf_id"][slots] = kf_id
    d["birth_frame"][slots] = frame
    d["n_obs"][slots] = 0
    d["grad2d_sum"][slots] = 0
    d["grad2d_count"][slots] = 0
    d["n_fused"][slots] = 1
    return from_numpy(d), slots, grown


def prune_mask(
    g: GaussianMap, frame: int, *, min_obs: int = 3, age: int = 6, min_opacity: float = 0.05,
    max_scale: float = np.inf,
) -> np.ndarray:
    """bool [C]: active Gaussians to remove (paper Sec. 4.3.2 plus transparent / huge ones).

    * geometrically unstable: created ``age`` or more frames ago and seen in fewer than
      ``min_obs`` later frames;
    * transparent: opacity below ``min_opacity``;
    * huge: largest scale above ``max_scale`` (metres).
    """
    d = {k: np.asarray(getattr(g, k)) for k in ("active", "birth_frame", "n_obs", "opacity_logits", "log_scales")}
    act = d["active"]
    unstable = ((frame - d["birth_frame"]) >= age) & (d["n_obs"] < min_obs)
    opac = 1.0 / (1.0 + np.exp(-d["opacity_logits"]))
    transparent = opac < min_opacity
    huge = np.exp(d["log_scales"].max(-1)) > max_scale
    return act & (unstable | transparent | huge)


def remove(g: GaussianMap, mask: np.ndarray) -> GaussianMap:
    """Free the slots in ``mask``."""
    if not np.any(mask):
        return g
    d = to_numpy(g)
    d["active"][mask] = False
    d["kf_id"][mask] = -1
    d["n_obs"][mask] = 0
    d["grad2d_sum"][mask] = 0
    d["grad2d_count"][mask] = 0
    return from_numpy(d)


# ---------------------------------------------------------------------------------------
# PLY export (the 3DGS layout: opens in standard Gaussian-splat viewers)


def save_ply(path: Union[str, Path], g: GaussianMap) -> int:
    """Write the active Gaussians as a binary little-endian PLY in the 3DGS layout
    (x y z nx ny nz f_dc_0..2 f_rest_0..44 opacity scale_0..2 rot_0..3; colours as degree-0
    SH, opacity as logit, scales as log). Returns the number written."""
    d = to_numpy(g)
    a = d["active"]
    n = int(a.sum())
    names = ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
    names += [f"f_rest_{i}" for i in range(45)]
    names += ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
    q = d["quats"][a]
    q = q / np.maximum(np.linalg.norm(q, axis=-1, keepdims=True), 1e-12)
    cols = [
        d["means"][a], np.zeros((n, 3)), (np.clip(d["colors"][a], 0, 1) - 0.5) / SH_C0, np.zeros((n, 45)),
        d["opacity_logits"][a][:, None], d["log_scales"][a], q,
    ]
    data = np.concatenate([np.asarray(c, np.float32).reshape(n, -1) for c in cols], 1).astype("<f4")
    header = "ply\nformat binary_little_endian 1.0\n" + f"element vertex {n}\n"
    header += "".join(f"property float {nm}\n" for nm in names) + "end_header\n"
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:
        f.write(header.encode("ascii"))
        f.write(data.tobytes())
    return n


def load_ply(path: Union[str, Path]) -> dict:
    """Read back a PLY written by :func:`save_ply` (for tests): dict of named float arrays."""
    with open(path, "rb") as f:
        names, n = [], 0
        while True:
            line = f.readline().decode("ascii").strip()
            if line.startswith("element vertex"):
                n = int(line.split()[-1])
            elif line.startswith("property"):
                names.append(line.split()[-1])
            elif line == "end_header":
                break
        data = np.frombuffer(f.read(), dtype="<f4").reshape(n, len(names))
    return {nm: data[:, i] for i, nm in enumerate(names)}
