"""Rendering metrics: PSNR over valid pixels, SSIM, LPIPS (optional, needs real weights).

PSNR and SSIM are written in jax.numpy (they accept numpy or jax arrays and jit); images
are float [H, W, C] in ``[0, data_range]``.
"""
from __future__ import annotations

import functools
import os
from pathlib import Path
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np


def psnr(img, ref, mask=None, data_range: float = 1.0) -> jnp.ndarray:
    """Peak signal-to-noise ratio (dB) over the pixels where ``mask`` is True.

    Args:
        img, ref: float [H, W, C] (or [H, W]).
        mask: bool [H, W] (broadcast over channels) or None for all pixels.
    Returns:
        float32 scalar; +inf when the images are equal on the mask.
    """
    img, ref = jnp.asarray(img, jnp.float32), jnp.asarray(ref, jnp.float32)
    if img.shape != ref.shape:
        raise ValueError(f"psnr: shapes differ, {img.shape} vs {ref.shape}")
    se = (img - ref) ** 2
    if mask is None:
        mse = jnp.mean(se)
    else:
        m = jnp.asarray(mask, jnp.float32)
        if se.ndim == 3:
            m = jnp.broadcast_to(m[..., None], se.shape)
        mse = jnp.sum(se * m) / jnp.maximum(jnp.sum(m), 1.0)
    return 10.0 * jnp.log10(data_range**2 / mse)


def _gaussian_kernel(size: int, sigma: float) -> np.ndarray:
    x = np.arange(size, dtype=np.float64) - (size - 1) / 2
    g = np.exp(-0.5 * (x / sigma) ** 2)
    return (g / g.sum()).astype(np.float32)


def _blur(x: jnp.ndarray, g: jnp.ndarray) -> jnp.ndarray:
    """Separable 'valid' filter of [H, W, C] by the 1-D kernel g."""
    k = g.shape[0]
    H, W = x.shape[0], x.shape[1]
    rows = sum(g[i] * x[i : H - k + 1 + i] for i in range(k))
    return sum(g[i] * rows[:, i : W - k + 1 + i] for i in range(k))


@functools.partial(jax.jit, static_argnames=("data_range", "win_size", "sigma", "return_map"))
def _ssim(img, ref, mask, data_range, win_size, sigma, return_map):
    g = jnp.asarray(_gaussian_kernel(win_size, sigma))
    c1, c2 = (0.01 * data_range) ** 2, (0.03 * data_range) ** 2
    mu_x, mu_y = _blur(img, g), _blur(ref, g)
    sxx = _blur(img * img, g) - mu_x**2
    syy = _blur(ref * ref, g) - mu_y**2
    sxy = _blur(img * ref, g) - mu_x * mu_y
    s = ((2 * mu_x * mu_y + c1) * (2 * sxy + c2)) / ((mu_x**2 + mu_y**2 + c1) * (sxx + syy + c2))
    if return_map:
        return s
    if mask is None:
        return jnp.mean(s)
    m = mask.astype(jnp.float32)[..., None]
    return jnp.sum(s * m) / jnp.maximum(jnp.sum(m) * s.shape[-1], 1.0)


def ssim(img, ref, mask=None, data_range: float = 1.0, win_size: int = 11, sigma: float = 1.5, return_map: bool = False):
    """Structural similarity with an 11x11 Gaussian window (sigma 1.5), K1 0.01, K2 0.03.

    Statistics use population (not sample) covariance and are averaged over channels
    and over the pixels whose whole window lies inside the image, which is what
    ``skimage.metrics.structural_similarity(..., gaussian_weights=True, sigma=1.5,
    use_sample_covariance=False)`` computes.

    Args:
        img, ref: float [H, W, C] or [H, W].
        mask: optional bool [H, W]; the mean is taken over window centres where it is True.
        return_map: return the float32 [H - 10, W - 10, C] SSIM map instead of its mean.
    """
    img, ref = jnp.asarray(img, jnp.float32), jnp.asarray(ref, jnp.float32)
    if img.shape != ref.shape:
        raise ValueError(f"ssim: shapes differ, {img.shape} vs {ref.shape}")
    if img.ndim == 2:
        img, ref = img[..., None], ref[..., None]
    if min(img.shape[:2]) < win_size:
        raise ValueError(f"ssim: image {img.shape[:2]} smaller than the {win_size}x{win_size} window")
    r = (win_size - 1) // 2
    m = None
    if mask is not None:
        m = jnp.asarray(mask, bool)[r : img.shape[0] - r, r : img.shape[1] - r]
    return _ssim(img, ref, m, float(data_range), int(win_size), float(sigma), bool(return_map))


# ---------------------------------------------------------------------------------------
# LPIPS
#
# LPIPS v0.1 with AlexNet (Zhang et al. 2018), written against torch alone: the ``lpips``
# package imports torchvision, whose PyPI build does not load with a CPU-only torch. The
# network follows torchvision's ``alexnet().features`` layer for layer, so its ImageNet
# checkpoint loads as is; the linear heads come from the ``lpips`` package's
# ``weights/v0.1/alex.pth`` (found on disk, never imported).

ALEXNET_CHECKPOINT = "alexnet-owt-7be5be79.pth"  # torchvision's ImageNet AlexNet
_LPIPS_SHIFT = (-0.030, -0.088, -0.188)
_LPIPS_SCALE = (0.458, 0.448, 0.450)
_ALEX_CHANNELS = (64, 192, 384, 256, 256)


def alexnet_weights_path() -> Optional[Path]:
    """torchvision's AlexNet checkpoint in the torch hub cache, if present."""
    try:
        import torch
    except ImportError:
        return None
    p = Path(os.environ.get("UDGS_ALEXNET_WEIGHTS", Path(torch.hub.get_dir()) / "checkpoints" / ALEXNET_CHECKPOINT))
    return p if p.is_file() else None


def lpips_linear_weights_path() -> Optional[Path]:
    """``lpips/weights/v0.1/alex.pth`` of an installed ``lpips`` package, if any."""
    import importlib.util

    spec = importlib.util.find_spec("lpips")
    if spec is None or not spec.origin:
        return None
    p = Path(spec.origin).parent / "weights" / "v0.1" / "alex.pth"
    return p if p.is_file() else None


def _build_lpips_alex(torch, features_sd, lin_sd):
    nn = torch.nn
    features = nn.Sequential(
        nn.Conv2d(3, 64, 11, 4, 2), nn.ReLU(), nn.MaxPool2d(3, 2),
        nn.Conv2d(64, 192, 5, padding=2), nn.ReLU(), nn.MaxPool2d(3, 2),
        nn.Conv2d(192, 384, 3, padding=1), nn.ReLU(),
        nn.Conv2d(384, 256, 3, padding=1), nn.ReLU(),
        nn.Conv2d(256, 256, 3, padding=1), nn.ReLU(),
    )  # fmt: skip
    if features_sd is not None:
        features.load_state_dict({k[len("features."):]: v for k, v in features_sd.items() if k.startswith("features.")})
    lins = [lin_sd[f"lin{i}.model.1.weight"] for i in range(5)]
    taps = (1, 4, 7, 9, 11)  # outputs of relu1..relu5
    shift = torch.tensor(_LPIPS_SHIFT).view(1, 3, 1, 1)
    scale = torch.tensor(_LPIPS_SCALE).view(1, 3, 1, 1)

    def feats(x):
        out, h = [], (x - shift) / scale
        for i, layer in enumerate(features):
            h = layer(h)
            if i in taps:
                out.append(h / (torch.sqrt(torch.sum(h * h, 1, keepdim=True)) + 1e-10))
        return out

    def distance(a, b):
        fa, fb = feats(a), feats(b)
        return sum(torch.nn.functional.conv2d((x - y) ** 2, w).mean((2, 3)) for x, y, w in zip(fa, fb, lins))

    features.eval()
    return distance


class Lpips:
    """LPIPS (AlexNet, v0.1), or an honest "unavailable".

    Needs torch, torchvision's ImageNet AlexNet checkpoint (``alexnet-owt-7be5be79.pth`` in
    ``torch.hub.get_dir()/checkpoints`` or ``$UDGS_ALEXNET_WEIGHTS``; torchvision downloads
    it on a machine with internet) and the ``lpips`` package's linear weights. Without
    them ``available`` is False, ``reason`` says why and ``__call__`` returns None: a value
    from random features would be meaningless.

    Args:
        allow_random_weights: use random AlexNet features (and random linear heads if the
            ``lpips`` package is absent) to test the plumbing; ``random_weights`` is then
            True and the values mean nothing.
    """

    def __init__(self, allow_random_weights: bool = False, seed: int = 0):
        self._dist = None
        self.random_weights = False
        try:
            import torch
        except ImportError:
            self.reason = "LPIPS unavailable: torch is not installed (pip install torch lpips)"
            return
        alex, lin = alexnet_weights_path(), lpips_linear_weights_path()
        if (alex is None or lin is None) and not allow_random_weights:
            missing = []
            if alex is None:
                missing.append(f"AlexNet weights {ALEXNET_CHECKPOINT} (not in {Path(torch.hub.get_dir()) / 'checkpoints'})")
            if lin is None:
                missing.append("the lpips package's weights/v0.1/alex.pth (pip install lpips)")
            self.reason = "LPIPS unavailable: missing " + " and ".join(missing)
            return
        torch.manual_seed(seed)
        features_sd = torch.load(alex, map_location="cpu") if alex is not None else None
        if lin is not None:
            lin_sd = torch.load(lin, map_location="cpu")
        else:
            lin_sd = {f"lin{i}.model.1.weight": torch.rand(1, c, 1, 1) for i, c in enumerate(_ALEX_CHANNELS)}
        self._dist = _build_lpips_alex(torch, features_sd, lin_sd)
        self.random_weights = alex is None or lin is None
        self.reason = "random weights (plumbing test only)" if self.random_weights else "ok"

    @property
    def available(self) -> bool:
        return self._dist is not None

    def __call__(self, img, ref) -> Optional[float]:
        """LPIPS distance of float [H, W, 3] images in [0, 1]; None when unavailable."""
        if self._dist is None:
            return None
        import torch

        a, b = np.asarray(img, np.float32), np.asarray(ref, np.float32)
        if a.shape != b.shape or a.ndim != 3 or a.shape[2] != 3:
            raise ValueError(f"lpips: expected two [H, W, 3] images, got {a.shape} and {b.shape}")
        to_t = lambda x: torch.from_numpy(np.ascontiguousarray(x.transpose(2, 0, 1)[None] * 2.0 - 1.0))
        with torch.no_grad():
            return float(self._dist(to_t(a), to_t(b)).item())


@functools.lru_cache(maxsize=1)
def default_lpips() -> Lpips:
    """A shared LPIPS instance (real weights only)."""
    return Lpips()
