"""A simulated depth prior: sensor depth degraded the way monocular depth networks err.

For studies of how the SLAM degrades with the prior's quality (``--depth
sim:absrel=0.08,seed=0``). Its outputs are *simulated* and are never to be reported as a
network's result: the source's name says "simulated prior (sensor depth degraded)".

The error model, applied to a frame's sensor depth ``D`` (in log depth, in this order):

1. **fill**: sensor holes get a value interpolated from their surroundings (push-pull, in
   log depth), because a network predicts everywhere; those values carry the error of an
   interpolation across what the sensor could not see.
2. **outliers**: a fraction of the pixels, in elliptical patches, gets a gross error: a
   factor ``exp(+-m)``, ``m ~ U(0.5, 1.5) * outlier_error`` (wrong depth for an object).
3. **blur**: a Gaussian blur of log depth (sigma ``blur`` pixels at 640 px width, scaled
   with the image): the prediction is smooth where the truth jumps, so silhouettes bleed
   into the background (the flying pixels the IQR filter is for).
4. **warp**: a smooth multiplicative field ``exp(w(u, v))``, ``w`` a random mix of the 2D
   cosine modes ``cos(pi kx u) cos(pi ky v)``, ``1 <= kx + ky <= warp_order``, made exactly
   zero-mean with RMS ``warp`` over the image (shape error: a tilted floor, a bent wall).
   Its coefficients vary slowly in time (period ``drift_period``), a ``warp_jitter``
   fraction of their energy redrawn every frame (a network's frame-to-frame flicker).
5. **global scale**: the prediction is multiplied by ``bias * (1 +- scale) *
   exp(scale_drift g(t) + scale_jitter n_t)``: ``bias`` a fixed factor, ``1 +- scale`` the
   per-sequence metric-scale error (sign from the seed), ``g(t)`` a slowly varying
   unit-variance process (a sum of random sinusoids of period about ``drift_period``
   seconds) and ``n_t ~ N(0, 1)`` a per-frame jitter: log-normal around the sequence's
   factor. The per-sequence part is ``1 +- scale`` with a fixed magnitude rather than a
   log-normal draw so that the AbsRel it adds is the same for every seed (``|(1 +- a) - 1| =
   a``): a study's error level does not hang on the luck of one draw.

Everything random is drawn from ``numpy`` generators seeded by ``(seed, kind, frame
timestamp in microseconds)`` (per-frame parts) or ``(seed, kind)`` (per-sequence parts,
evaluated at the frame's timestamp), so a frame's prediction is the same whenever it is
asked for, whatever the stride or the order of the requests.

Spelling (``make_depth_source("sim:...")``): comma-separated ``key=value``; ``absrel=X``
sets every kind at once to the calibrated mix whose AbsRel (as ``experiments.depth_eval``
measures it) is about X (:data:`ABSREL_CALIBRATION`, measured by
``experiments/calibrate_depth_sim.py``); ``preset=NAME`` a named setting
(:data:`PRESETS`: ``fastdepth`` reproduces FastDepth's measured error per development
sequence; ``unidepth-lo``/``unidepth``/``unidepth-hi`` are the mix at AbsRel 0.05 / 0.08 /
0.10); each kind's own key then overrides. With neither ``absrel`` nor ``preset`` every
kind is off except those given (``sim`` alone = filled sensor depth).
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Mapping, Optional

import cv2
import numpy as np

from udgs_jax.data.tum import Frame
from udgs_jax.depth.networks import DepthPrediction, DepthSource

SIM_DESCRIPTION = "simulated prior (sensor depth degraded)"

#: Reference image width for pixel-sized parameters (``blur``): TUM's native 640.
REF_WIDTH = 640.0

# Tags that separate the random streams of the error kinds (any distinct constants).
_TAG_SIGN, _TAG_DRIFT, _TAG_JITTER, _TAG_WARP_SLOW, _TAG_WARP_FRAME, _TAG_OUTLIERS = 11, 12, 13, 14, 15, 16
_N_SINES = 4  # sinusoids per slowly varying process


@dataclasses.dataclass(frozen=True)
class SimParams:
    """Parameters of the error model (module docstring). All errors are off by default.

    Attributes:
        seed: int >= 0, the random stream (with the frame's timestamp).
        bias: fixed factor on the prediction (``experiments.depth_eval``'s median scale
            sensor / prediction is then about ``1 / bias``).
        scale: per-sequence scale error: factor ``1 + scale`` or ``1 - scale`` (sign from
            the seed), ``0 <= scale < 1``.
        scale_drift: std of the slowly varying log scale.
        drift_period: seconds; time scale of the drift and of the warp's variation.
        scale_jitter: std of the per-frame log scale.
        warp: RMS over the image of the zero-mean log warp (0.05 = about 5 % shape error).
        warp_order: highest total cosine order ``kx + ky`` of the warp (2 = very smooth).
        warp_jitter: fraction in [0, 1] of the warp coefficients' energy redrawn per frame.
        blur: Gaussian sigma of the log-depth blur, pixels at 640 px image width.
        outliers: fraction of the predicted pixels inside gross-outlier patches.
        outlier_size: mean patch radius as a fraction of the image width.
        outlier_error: mean ``|log factor|`` of an outlier patch.
        fill: interpolate sensor holes (True, as a network predicts everywhere) or leave
            them without a value (depth 0).
    """

    seed: int = 0
    bias: float = 1.0
    scale: float = 0.0
    scale_drift: float = 0.0
    drift_period: float = 5.0
    scale_jitter: float = 0.0
    warp: float = 0.0
    warp_order: int = 3
    warp_jitter: float = 0.25
    blur: float = 0.0
    outliers: float = 0.0
    outlier_size: float = 0.04
    outlier_error: float = 0.5
    fill: bool = True

    def __post_init__(self):
        for key, lo, hi, lo_open in _RANGES:
            v = getattr(self, key)
            if not (isinstance(v, (int, float)) and math.isfinite(v)) or v < lo or v > hi or (lo_open and v == lo):
                raise ValueError(f"sim: {key}={v!r} out of range: {'(' if lo_open else '['}{lo:g}, {hi:g}]")
        if self.scale >= 1.0:
            raise ValueError(f"sim: scale={self.scale!r} out of range: [0, 1) (the factor 1 - scale must stay > 0)")
        if int(self.seed) != self.seed or int(self.warp_order) != self.warp_order:
            raise ValueError(f"sim: seed and warp_order must be integers, got seed={self.seed!r}, warp_order={self.warp_order!r}")

    def spec(self) -> str:
        """The ``key=value,...`` text of the fields that differ from the defaults."""
        default = SimParams()
        parts = []
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if v != getattr(default, f.name) or f.name == "seed":
                parts.append(f"{f.name}={_fmt(v)}")
        return ",".join(parts)


# (key, low, high, low bound open) for the float/int fields.
_RANGES = (
    ("seed", 0, 2**63 - 1, False),
    ("bias", 0.0, 100.0, True),
    ("scale", 0.0, 1.0, False),
    ("scale_drift", 0.0, 3.0, False),
    ("drift_period", 0.0, 1e6, True),
    ("scale_jitter", 0.0, 3.0, False),
    ("warp", 0.0, 3.0, False),
    ("warp_order", 1, 8, False),
    ("warp_jitter", 0.0, 1.0, False),
    ("blur", 0.0, 200.0, False),
    ("outliers", 0.0, 0.5, False),
    ("outlier_size", 0.0, 0.5, True),
    ("outlier_error", 0.0, 3.0, False),
)


def _fmt(v) -> str:
    if isinstance(v, bool):
        return "1" if v else "0"
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


# ---------------------------------------------------------------------------------------
# The calibrated mix


def level_params(level: float, seed: int = 0) -> SimParams:
    """The mix of error kinds at internal level ``level`` (about 1.3 x the AbsRel it gives
    at small levels; :func:`absrel_to_level` inverts the measured relation). Half of the
    error is in the scale (per-sequence, drift, jitter), half in the shape (warp), with
    edge blur and a few gross outliers growing with it."""
    L = float(level)
    return SimParams(
        seed=seed,
        scale=min(0.5 * L, 0.9),
        scale_drift=0.05 * L,
        scale_jitter=0.2 * L,
        warp=0.5 * L,
        warp_order=3,
        warp_jitter=0.25,
        blur=min(16.0 * L, 12.0),
        outliers=min(0.1 * L, 0.1),
        outlier_error=0.5,
    )


#: Per sign of the per-sequence scale error (``scale_sign(seed)``): (level, AbsRel measured
#: by experiments.depth_eval, mean over fr1_xyz, fr1_desk, fr3_office, fr3_teddy at 320x240
#: and five seeds of that sign), from ``experiments/calibrate_depth_sim.py fit``; see
#: experiments/results/depth_prior_sim.md. Two tables because the error is not symmetric
#: in the sign: ``E|(1 + a) e^x - 1| > E|(1 - a) e^x - 1|`` once the log-normal parts are
#: there, so one table would leave seeds of one sign above the asked AbsRel and the others
#: below.
ABSREL_CALIBRATION: dict[int, tuple[tuple[float, float], ...]] = {
    +1: ((0, 0.0000), (0.02, 0.0127), (0.04, 0.0255), (0.07, 0.0454), (0.1, 0.0654), (0.14, 0.0920), (0.2, 0.1325),
         (0.28, 0.1878), (0.4, 0.2741), (0.55, 0.3903), (0.75, 0.5633), (1, 0.8170), (1.2, 1.0537), (1.4, 1.3318)),
    -1: ((0, 0.0000), (0.02, 0.0127), (0.04, 0.0252), (0.07, 0.0441), (0.1, 0.0625), (0.14, 0.0859), (0.2, 0.1196),
         (0.28, 0.1623), (0.4, 0.2221), (0.55, 0.2919), (0.75, 0.3792), (1, 0.4825), (1.2, 0.5629), (1.4, 0.6455)),
}


def absrel_to_level(absrel: float, sign: float = 1.0) -> float:
    """The internal level whose measured AbsRel is ``absrel`` for seeds of scale sign
    ``sign`` (piecewise-linear inverse of :data:`ABSREL_CALIBRATION`)."""
    table = ABSREL_CALIBRATION[1 if sign > 0 else -1]
    levels = np.array([c[0] for c in table])
    measured = np.array([c[1] for c in table])
    top = min(t[-1][1] for t in ABSREL_CALIBRATION.values())
    if not (math.isfinite(absrel) and 0.0 <= absrel <= top):
        raise ValueError(f"sim: absrel={absrel!r} out of the calibrated range [0, {top:.3g}]")
    return float(np.interp(absrel, measured, levels))


@dataclasses.dataclass(frozen=True)
class Preset:
    """A named setting: the calibrated mix at ``absrel``, or ``params`` everywhere with
    ``by_sequence`` (TUM folder name without ``rgbd_dataset_`` -> field overrides) on the
    sequences it was calibrated on."""

    note: str
    absrel: Optional[float] = None
    params: SimParams = SimParams()
    by_sequence: tuple[tuple[str, tuple[tuple[str, float], ...]], ...] = ()


#: FastDepth (NYU framing) against TUM sensor depth at 320x240
#: (experiments/results/depth_prior_sim.md): per development sequence the measured median
#: scale (bias = 1 / scale), its variation over the frames split into a slow drift (period
#: 2 s) and a per-frame jitter (from frame-to-frame differences), and the warp fitted by
#: ``calibrate_depth_sim fastdepth`` (mean over seeds 0-2) so that AbsRel matches; on other
#: sequences the means of those, with the mean |scale error| (0.34) as a +- factor.
FASTDEPTH_PRESET = Preset(
    "FastDepth's measured error on the development sequences (per sequence there, their mean elsewhere)",
    params=SimParams(
        scale=0.34, scale_drift=0.14, scale_jitter=0.05, drift_period=2.0,
        warp=0.42, warp_order=4, warp_jitter=0.25, blur=8.0, outliers=0.02,
    ),
    by_sequence=(
        ("freiburg1_xyz", (("bias", 1.5994), ("scale", 0.0), ("scale_drift", 0.2595), ("scale_jitter", 0.0448), ("warp", 0.424))),
        ("freiburg1_desk", (("bias", 1.107), ("scale", 0.0), ("scale_drift", 0.0108), ("scale_jitter", 0.0255), ("warp", 0.259))),
        ("freiburg3_long_office_household", (("bias", 0.7455), ("scale", 0.0), ("scale_drift", 0.016), ("scale_jitter", 0.0131), ("warp", 0.277))),
        ("freiburg3_teddy", (("bias", 0.5999), ("scale", 0.0), ("scale_drift", 0.2774), ("scale_jitter", 0.1057), ("warp", 0.738))),
    ),
)


def _presets() -> dict[str, Preset]:
    return {
        "fastdepth": FASTDEPTH_PRESET,
        "unidepth-lo": Preset("the calibrated mix at AbsRel 0.05 (UniDepth class; not fitted to a UniDepth run)", absrel=0.05),
        "unidepth": Preset("the calibrated mix at AbsRel 0.08 (UniDepth class; not fitted to a UniDepth run)", absrel=0.08),
        "unidepth-hi": Preset("the calibrated mix at AbsRel 0.10 (UniDepth class; not fitted to a UniDepth run)", absrel=0.10),
    }


def presets() -> dict[str, Preset]:
    """The named presets."""
    return _presets()


# ---------------------------------------------------------------------------------------
# Spec parsing

_FLOAT_KEYS = [f.name for f in dataclasses.fields(SimParams) if f.name not in ("seed", "warp_order", "fill")]
KNOWN_KEYS = ("absrel", "preset", "seed", "warp_order", "fill", *_FLOAT_KEYS)


@dataclasses.dataclass(frozen=True)
class SimSpec:
    """A parsed ``sim:...`` text: the base (``preset`` or ``absrel`` or neither) and the
    explicitly given kinds, which override it."""

    preset: Optional[str] = None
    absrel: Optional[float] = None
    overrides: tuple[tuple[str, object], ...] = ()

    def text(self) -> str:
        parts = []
        if self.preset is not None:
            parts.append(f"preset={self.preset}")
        if self.absrel is not None:
            parts.append(f"absrel={_fmt(self.absrel)}")
        parts += [f"{k}={_fmt(v)}" for k, v in self.overrides]
        return ",".join(parts)


def _parse_value(key: str, text: str):
    try:
        if key in ("seed", "warp_order"):
            return int(text)
        if key == "fill":
            t = text.lower()
            if t in ("1", "true", "yes", "on"):
                return True
            if t in ("0", "false", "no", "off"):
                return False
            raise ValueError
        return float(text)
    except ValueError:
        kind = "an integer" if key in ("seed", "warp_order") else ("0/1" if key == "fill" else "a number")
        raise ValueError(f"sim: {key}={text!r} is not {kind}") from None


def parse_sim_spec(text: str) -> SimSpec:
    """``"absrel=0.08,seed=0"`` -> SimSpec. Raises ValueError naming the offending key
    (and listing the known keys / presets) on unknown keys, repeats or bad values."""
    preset, absrel, overrides, seen = None, None, [], set()
    for item in (s.strip() for s in text.split(",")):
        if not item:
            continue
        key, eq, value = item.partition("=")
        key, value = key.strip().lower(), value.strip()
        if key not in KNOWN_KEYS:
            raise ValueError(f"sim: unknown key {key!r}; known keys: {', '.join(KNOWN_KEYS)}")
        if not eq or not value:
            raise ValueError(f"sim: key {key!r} needs a value ({key}=...)")
        if key in seen:
            raise ValueError(f"sim: key {key!r} given twice")
        seen.add(key)
        if key == "preset":
            if value.lower() not in _presets():
                raise ValueError(f"sim: unknown preset {value!r}; known presets: {', '.join(_presets())}")
            preset = value.lower()
        elif key == "absrel":
            absrel = _parse_value(key, value)
            absrel_to_level(absrel)  # range check now, not at the first frame
        else:
            overrides.append((key, _parse_value(key, value)))
    if preset is not None and absrel is not None:
        raise ValueError("sim: preset and absrel both set the error level; give one of them")
    spec = SimSpec(preset, absrel, tuple(overrides))
    resolve(spec)  # every value's range is checked here, naming the key
    return spec


def sequence_of(frame: Frame) -> str:
    """The sequence folder's name of a frame (``rgbd_dataset_freiburg1_xyz``), or ''."""
    p = getattr(frame, "rgb_path", None)
    return Path(p).parent.parent.name if p is not None else ""


def resolve(spec: SimSpec, sequence: str = "") -> SimParams:
    """The parameters for a frame of ``sequence`` (TUM folder name; presets may carry
    per-sequence values): base, then the preset's per-sequence values, then the explicit
    keys."""
    overrides = dict(spec.overrides)
    seed = overrides.get("seed", 0)
    if not (isinstance(seed, int) and seed >= 0):
        raise ValueError(f"sim: seed={seed!r} must be an integer >= 0")
    absrel = spec.absrel
    base = SimParams()
    if spec.preset is not None:
        preset = _presets()[spec.preset]
        absrel, base = preset.absrel, preset.params
        for name, fields in preset.by_sequence:
            if sequence in (name, "rgbd_dataset_" + name):
                base = dataclasses.replace(base, **dict(fields))
    if absrel is not None:
        base = level_params(absrel_to_level(absrel, scale_sign(seed)))
    return dataclasses.replace(base, **overrides)


# ---------------------------------------------------------------------------------------
# The error kinds (each a pure function, for tests and studies)


def _rng(seed: int, tag: int, *more: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed), tag, *more]))


def timestamp_key(timestamp: float) -> int:
    """The frame's timestamp in whole microseconds, as a non-negative int (a seed word)."""
    return int(round(float(timestamp) * 1e6)) % (1 << 63)


def slow_process(seed: int, tag: int, t: float, period: float, n: int = 1) -> np.ndarray:
    """``n`` independent slowly varying processes at time ``t`` (s): float64 [n], each
    ``sqrt(2/J) sum_j sin(2 pi f_j t + phi_j)``, ``J`` sinusoids of period ``period *
    U(0.5, 2)`` and random phase: unit variance over time, correlated over ~``period``."""
    r = _rng(seed, tag)
    freq = 1.0 / (period * r.uniform(0.5, 2.0, size=(n, _N_SINES)))
    phase = r.uniform(0.0, 2 * np.pi, size=(n, _N_SINES))
    # t is absolute (TUM: ~1.3e9 s); float64 keeps ~1e-6 s of it, far below any period.
    return np.sqrt(2.0 / _N_SINES) * np.sin(2 * np.pi * freq * t + phase).sum(axis=1)


def scale_sign(seed: int) -> float:
    """+1 or -1: the direction of the per-sequence scale error for this seed."""
    return 1.0 if _rng(seed, _TAG_SIGN).integers(2) else -1.0


def global_log_scale(p: SimParams, timestamp: float) -> float:
    """log of the frame's global scale factor (step 5 of the module docstring)."""
    s = math.log(p.bias) + math.log1p(scale_sign(p.seed) * p.scale)
    if p.scale_drift:
        s += p.scale_drift * float(slow_process(p.seed, _TAG_DRIFT, timestamp, p.drift_period)[0])
    if p.scale_jitter:
        s += p.scale_jitter * float(_rng(p.seed, _TAG_JITTER, timestamp_key(timestamp)).standard_normal())
    return s


def warp_modes(order: int) -> list[tuple[int, int]]:
    """The cosine modes ``(ky, kx)`` with ``1 <= kx + ky <= order``."""
    return [(ky, kx) for ky in range(order + 1) for kx in range(order + 1) if 1 <= kx + ky <= order]


def warp_field(p: SimParams, timestamp: float, height: int, width: int) -> np.ndarray:
    """float32 [H, W] log warp: zero mean, RMS exactly ``p.warp`` (0 if ``p.warp == 0``).

    The mode coefficients are ``(sqrt(1 - j) g_k(t) + sqrt(j) n_k) / (kx + ky)`` (slow
    processes ``g_k``, per-frame normals ``n_k``, ``j = warp_jitter``): the low orders
    dominate, so the field is smooth; normalising the realised field (not just its
    expectation) keeps the shape error of every frame at the asked level."""
    if p.warp == 0:
        return np.zeros((height, width), np.float32)
    modes = warp_modes(int(p.warp_order))
    slow = slow_process(p.seed, _TAG_WARP_SLOW, timestamp, p.drift_period, len(modes))
    fast = _rng(p.seed, _TAG_WARP_FRAME, timestamp_key(timestamp)).standard_normal(len(modes))
    coef = np.sqrt(1 - p.warp_jitter) * slow + np.sqrt(p.warp_jitter) * fast
    order = int(p.warp_order)
    C = np.zeros((order + 1, order + 1))
    for (ky, kx), c in zip(modes, coef):
        C[ky, kx] = c / (kx + ky)
    # Normalised coordinates of pixel centres: the same field at every resolution.
    u = (np.arange(width) + 0.5) / width
    v = (np.arange(height) + 0.5) / height
    cu = np.cos(np.pi * np.outer(np.arange(order + 1), u))  # [order+1, W]
    cv = np.cos(np.pi * np.outer(np.arange(order + 1), v))  # [order+1, H]
    w = cv.T @ C @ cu  # [H, W]
    w -= w.mean()
    rms = np.sqrt(np.mean(w * w))
    if rms == 0:
        return np.zeros((height, width), np.float32)
    return (w * (p.warp / rms)).astype(np.float32)


def outlier_patches(p: SimParams, timestamp: float, where: np.ndarray) -> np.ndarray:
    """float32 [H, W] log error of the gross outliers: ``+-m`` inside elliptical patches
    covering ``p.outliers`` of the pixels of ``where`` (bool [H, W]), 0 elsewhere.

    Patches are drawn (centre uniform in the image, radii ``outlier_size * W * U(0.5,
    1.5)``, aspect up to 2:1) until they cover the asked fraction; the last one is shrunk
    so that the coverage lands on it rather than overshooting by a whole patch."""
    h, w = where.shape
    out = np.zeros((h, w), np.float32)
    target = p.outliers * float(where.sum())
    if target < 1:
        return out
    r = _rng(p.seed, _TAG_OUTLIERS, timestamp_key(timestamp))
    covered = np.zeros((h, w), bool)
    n_cov = 0
    for _ in range(100000):
        cx, cy = r.uniform(0, w), r.uniform(0, h)
        rad = p.outlier_size * w * r.uniform(0.5, 1.5)
        aspect = np.sqrt(np.exp(r.uniform(-np.log(2), np.log(2))))
        m = p.outlier_error * r.uniform(0.5, 1.5) * (1.0 if r.integers(2) else -1.0)
        box, inside = _ellipse(cx, cy, rad * aspect, rad / aspect, h, w)
        new = inside & ~covered[box] & where[box]
        n_new = int(new.sum())
        if n_new == 0:
            continue
        if n_cov + n_new > 1.02 * target:
            # Overshoot: shrink this last patch to the area still needed.
            f = np.sqrt((target - n_cov) / n_new)
            box, inside = _ellipse(cx, cy, rad * aspect * f, rad / aspect * f, h, w)
            new = inside & ~covered[box] & where[box]
        out[box][new] = m
        covered[box] |= new
        n_cov += int(new.sum())
        if n_cov >= 0.98 * target:
            break
    return out


def _ellipse(cx: float, cy: float, rx: float, ry: float, h: int, w: int):
    """(box slices, bool mask within the box) of the axis-aligned ellipse's pixel centres."""
    x0, x1 = max(0, int(cx - rx)), min(w, int(cx + rx) + 2)
    y0, y1 = max(0, int(cy - ry)), min(h, int(cy + ry) + 2)
    box = (slice(y0, max(y0, y1)), slice(x0, max(x0, x1)))
    yy, xx = np.mgrid[box]
    inside = ((xx + 0.5 - cx) / max(rx, 1e-6)) ** 2 + ((yy + 0.5 - cy) / max(ry, 1e-6)) ** 2 <= 1.0
    return box, inside


def fill_holes(values: np.ndarray, known: np.ndarray) -> Optional[np.ndarray]:
    """float32 [H, W] ``values`` with the pixels where ``known`` (bool [H, W]) is False
    interpolated by push-pull: averages of the known pixels on a pyramid down to 1x1,
    then back up, each level's gaps taken from the coarser one (a hole of any size gets a
    smooth value in O(H W)). None when nothing is known."""
    if not known.any():
        return None
    d = np.where(known, values, 0).astype(np.float32)
    wt = known.astype(np.float32)
    pyr = [(d, wt)]
    while pyr[-1][0].shape != (1, 1):
        d, wt = pyr[-1]
        size = (max(1, (d.shape[1] + 1) // 2), max(1, (d.shape[0] + 1) // 2))
        # INTER_AREA averages: d / wt is the mean of the known values under each cell.
        pyr.append((cv2.resize(d, size, interpolation=cv2.INTER_AREA), cv2.resize(wt, size, interpolation=cv2.INTER_AREA)))
    d, wt = pyr[-1]
    est = d / np.maximum(wt, 1e-12)
    for d, wt in reversed(pyr[:-1]):
        up = cv2.resize(est, (d.shape[1], d.shape[0]), interpolation=cv2.INTER_LINEAR)
        # wt * (mean of known) + (1 - wt) * (coarser estimate): exact where all is known.
        est = d + (1.0 - wt) * up
    return np.where(known, values, est).astype(np.float32)


def blur_log_depth(logd: np.ndarray, sigma_px: float, valid: Optional[np.ndarray] = None) -> np.ndarray:
    """Gaussian blur (sigma in pixels of this image) of float32 [H, W] log depth; with
    ``valid`` (bool [H, W]) a normalised blur of the valid pixels only (holes not filled)."""
    if sigma_px <= 0:
        return logd
    k = dict(ksize=(0, 0), sigmaX=float(sigma_px), sigmaY=float(sigma_px), borderType=cv2.BORDER_REFLECT)
    if valid is None:
        return cv2.GaussianBlur(logd, **k)
    m = valid.astype(np.float32)
    num = cv2.GaussianBlur(np.where(valid, logd, 0).astype(np.float32), **k)
    den = cv2.GaussianBlur(m, **k)
    return np.where(valid, num / np.maximum(den, 1e-6), 0).astype(np.float32)


def simulate_depth(depth: np.ndarray, timestamp: float, p: SimParams, valid_mask: Optional[np.ndarray] = None) -> np.ndarray:
    """The simulated prediction: float32 [H, W] metres from sensor ``depth`` (float32
    [H, W], 0 = hole) at ``timestamp`` (s). Pixels outside ``valid_mask`` (bool [H, W])
    carry no sensor information (they are filled like holes when ``p.fill``). 0 where
    there is no value (holes with ``fill`` off; everything when the frame has no depth)."""
    h, w = depth.shape
    known = (depth > 0) & np.isfinite(depth)
    if valid_mask is not None:
        known &= valid_mask
    logd = np.log(np.where(known, depth, 1.0)).astype(np.float32)
    if p.fill:
        filled = fill_holes(logd, known)
        if filled is None:
            return np.zeros((h, w), np.float32)
        logd, has = filled, np.ones((h, w), bool)
    else:
        has = known
    where = has if valid_mask is None else has & valid_mask
    if p.outliers > 0:
        logd = logd + outlier_patches(p, timestamp, where)
    sigma = p.blur * w / REF_WIDTH
    logd = blur_log_depth(logd, sigma, None if p.fill else has)
    logd = logd + warp_field(p, timestamp, h, w) + np.float32(global_log_scale(p, timestamp))
    return np.where(has, np.exp(logd), 0.0).astype(np.float32)


# ---------------------------------------------------------------------------------------
# The depth source


class SimulatedDepth(DepthSource):
    """The simulated prior as a depth source (``make_depth_source("sim:...")``).

    Needs the frame's sensor depth: ``predict_frame(frame)`` gives
    ``DepthPrediction(depth=None)`` for a frame without one (what the SLAM driver gets
    from ``frame.depth`` in sensor mode: the frame is tracked without depth); ``predict``
    (RGB only) raises TypeError. No confidence output.

    Args:
        spec: the text after ``sim:`` (``"absrel=0.08,seed=0"``) or a parsed SimSpec.
    """

    simulated = True

    def __init__(self, spec="absrel=0.08,seed=0"):
        self.spec = spec if isinstance(spec, SimSpec) else parse_sim_spec(spec)
        text = self.spec.text()
        self.name = f"{SIM_DESCRIPTION} [{text or 'no error'}]"
        self.key = "sim-" + (text.replace("=", "").replace(",", "-") or "none")
        self._by_seq: dict[str, SimParams] = {}

    def params(self, sequence: str = "") -> SimParams:
        """The resolved parameters for a frame of ``sequence`` (TUM folder name)."""
        if sequence not in self._by_seq:
            self._by_seq[sequence] = resolve(self.spec, sequence)
        return self._by_seq[sequence]

    def predict(self, rgb, camera):
        raise TypeError("SimulatedDepth degrades sensor depth and has no RGB-only prediction; call predict_frame(frame)")

    def predict_frame(self, frame: Frame) -> DepthPrediction:
        if frame.depth is None:
            return DepthPrediction(None, None)  # type: ignore[arg-type]
        p = self.params(sequence_of(frame))
        depth = simulate_depth(frame.depth, frame.timestamp, p, frame.valid_mask)
        return DepthPrediction(np.where(frame.valid_mask, depth, 0.0).astype(np.float32), None)


def describe_presets() -> Mapping[str, str]:
    """Preset name -> its note and parameters (for help texts and the results file)."""
    return {name: p.note + ("" if p.absrel is not None else f": {p.params.spec()}") for name, p in _presets().items()}
