"""Depth sources: an RGB frame in, metric depth at the frame's resolution out.

Every source implements ``predict(rgb, camera) -> DepthPrediction`` (networks) and
``predict_frame(frame) -> DepthPrediction`` (what the SLAM system and evaluation call;
sensor depth needs the frame, not just its RGB). Networks run through onnxruntime on the
host; sessions are created once per model file and thread count.

Sources by name (``make_depth_source``): ``sensor``, ``fastdepth[:PATH]``,
``unidepth:PATH``, ``sim:KEY=VALUE,...`` (the simulated prior, ``udgs_jax.depth.simulate``).
"""
from __future__ import annotations

import abc
import dataclasses
import functools
import hashlib
import os
import warnings
from pathlib import Path
from typing import Optional

import cv2
import numpy as np

from udgs_jax.data.tum import DataError, Frame, resized_camera, shared_dir
from udgs_jax.geometry import Camera

IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], np.float32)


@dataclasses.dataclass(frozen=True, eq=False)
class DepthPrediction:
    """Attributes:
    depth: float32 [H, W] metres; 0 where the source gives no value.
    confidence: float32 [H, W] or None. For UniDepth, larger means LESS reliable (it is
        trained toward the absolute error).
    """

    depth: np.ndarray
    confidence: Optional[np.ndarray] = None


def check_prediction(pred: DepthPrediction, shape: tuple[int, int], what: str) -> DepthPrediction:
    """Raise DataError (naming ``what``) on a wrong shape, NaN/inf, or negative depth."""
    for name, a in (("depth", pred.depth), ("confidence", pred.confidence)):
        if a is None:
            continue
        if a.shape != tuple(shape):
            raise DataError(f"{what}: {name} has shape {a.shape}, expected {tuple(shape)}")
        bad = ~np.isfinite(a)
        if bad.any():
            raise DataError(f"{what}: {name} has {int(bad.sum())} non-finite values (NaN/inf) of {a.size}")
    if (pred.depth < 0).any():
        raise DataError(f"{what}: depth has {int((pred.depth < 0).sum())} negative values")
    return pred


class DepthSource(abc.ABC):
    """A depth source. ``key`` identifies its output for the on-disk cache (model hash and
    options), ``name`` is for humans."""

    name: str = "depth"
    key: str = "depth"

    @abc.abstractmethod
    def predict(self, rgb: np.ndarray, camera: Camera) -> DepthPrediction:
        """``rgb`` uint8 [H, W, 3] -> depth float32 [H, W] metres (+ confidence)."""

    def predict_frame(self, frame: Frame) -> DepthPrediction:
        """Prediction for a ``Frame``; pixels outside ``frame.valid_mask`` get depth 0."""
        pred = self.predict(frame.rgb, frame.camera)
        what = f"{self.name} on {frame.rgb_path or f'frame {frame.index}'}"
        check_prediction(pred, frame.rgb.shape[:2], what)
        depth = np.where(frame.valid_mask, pred.depth, 0.0).astype(np.float32)
        return DepthPrediction(depth, pred.confidence)


class SensorDepth(DepthSource):
    """The TUM depth PNGs (RGB-D mode, and the reference for depth evaluation)."""

    name = key = "sensor"

    def predict(self, rgb, camera):
        raise TypeError("SensorDepth has no RGB-only prediction; call predict_frame(frame)")

    def predict_frame(self, frame: Frame) -> DepthPrediction:
        if frame.depth is None:
            raise DataError(
                f"{frame.rgb_path or f'frame {frame.index}'}: no sensor depth image within the "
                "association tolerance of this RGB frame"
            )
        return DepthPrediction(frame.depth.astype(np.float32), None)


# ---------------------------------------------------------------------------------------
# onnxruntime plumbing


def default_threads() -> int:
    # Leave cores to JAX on small machines; onnxruntime's default grabs them all.
    return max(1, min(4, (os.cpu_count() or 1)))


@functools.lru_cache(maxsize=None)
def _file_sha256(path: str, mtime_ns: int, size: int) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def file_sha256(path: os.PathLike) -> str:
    """sha256 hex digest of a file (memoised per path, mtime and size)."""
    st = os.stat(path)
    return _file_sha256(str(Path(path).resolve()), st.st_mtime_ns, st.st_size)


@functools.lru_cache(maxsize=None)
def _session(path: str, sha: str, threads: int, providers: tuple[str, ...]):
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    opts.log_severity_level = 3
    try:
        return ort.InferenceSession(path, sess_options=opts, providers=list(providers))
    except Exception as e:  # onnxruntime raises its own exception types
        raise DataError(f"{path}: onnxruntime cannot load the model: {e}") from None


def onnx_session(path: os.PathLike, threads: Optional[int] = None, providers=("CPUExecutionProvider",)):
    """An onnxruntime session, created once per (file content, threads, providers)."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: ONNX model not found")
    return _session(str(path.resolve()), file_sha256(path), threads or default_threads(), tuple(providers))


def _io_signature(sess) -> str:
    ins = ", ".join(f"{i.name}{list(i.shape)}:{i.type}" for i in sess.get_inputs())
    outs = ", ".join(f"{o.name}{list(o.shape)}" for o in sess.get_outputs())
    return f"inputs [{ins}], outputs [{outs}]"


def _resize(a: np.ndarray, w: int, h: int) -> np.ndarray:
    return cv2.resize(a, (w, h), interpolation=cv2.INTER_LINEAR)


# ---------------------------------------------------------------------------------------
# FastDepth


def default_fastdepth_path() -> Path:
    return Path(os.environ.get("UDGS_FASTDEPTH", shared_dir() / "models" / "fastdepth_nyu_224.onnx"))


# NYU training framing: 640x480 resized by 250/480 then centre crop 304x228, i.e. the
# central (304, 228) * 480/250 = 583.7 x 437.8 pixels of a 640x480 frame.
NYU_CROP_FRACTION = (304 * 480 / 250 / 640, 228 * 480 / 250 / 480)

#: Chosen by measurement against TUM sensor depth (experiments/results/depth_eval_fastdepth.md).
DEFAULT_FASTDEPTH_FRAMING = "nyu"


class FastDepth(DepthSource):
    """FastDepth (MobileNet + NNConv5, NYU Depth v2) from ``shared/models``.

    Input ``image`` uint8 NHWC [1, 224, 224, 3]; output ``depth`` float32 [1, 224, 224, 1]
    metres.

    Args:
        path: the ONNX file.
        framing: ``"nyu"`` feeds the NYU training crop (central 91% of the frame, the rest
            gets depth 0 = no prediction); ``"full"`` squashes the whole frame to 224x224.
    """

    def __init__(self, path: Optional[os.PathLike] = None, framing: str = DEFAULT_FASTDEPTH_FRAMING, threads: Optional[int] = None):
        if framing not in ("nyu", "full"):
            raise ValueError(f"FastDepth framing must be 'nyu' or 'full', got {framing!r}")
        self.path = Path(path) if path is not None else default_fastdepth_path()
        self.framing = framing
        self.session = onnx_session(self.path, threads)
        ins, outs = self.session.get_inputs(), self.session.get_outputs()
        if len(ins) != 1 or list(ins[0].shape)[1:] != [224, 224, 3] or "uint8" not in ins[0].type or len(outs) != 1:
            raise DataError(
                f"{self.path}: not a FastDepth model: expected one uint8 input [1, 224, 224, 3] and "
                f"one output [1, 224, 224, 1]; found {_io_signature(self.session)}"
            )
        self._in, self._out = ins[0].name, outs[0].name
        self.name = f"fastdepth[{framing}]"
        self.key = f"fastdepth-{file_sha256(self.path)[:16]}-{framing}"

    def crop_box(self, width: int, height: int) -> tuple[int, int, int, int]:
        """``(x0, y0, x1, y1)`` of the region fed to the network."""
        if self.framing == "full":
            return 0, 0, width, height
        cw, ch = round(width * NYU_CROP_FRACTION[0]), round(height * NYU_CROP_FRACTION[1])
        x0, y0 = (width - cw) // 2, (height - ch) // 2
        return x0, y0, x0 + cw, y0 + ch

    def predict(self, rgb: np.ndarray, camera: Camera) -> DepthPrediction:
        h, w = rgb.shape[:2]
        x0, y0, x1, y1 = self.crop_box(w, h)
        inp = cv2.resize(np.ascontiguousarray(rgb[y0:y1, x0:x1]), (224, 224), interpolation=cv2.INTER_AREA)
        out = self.session.run([self._out], {self._in: inp[None].astype(np.uint8)})[0]
        d = np.asarray(out, np.float32).reshape(224, 224)
        depth = np.zeros((h, w), np.float32)
        depth[y0:y1, x0:x1] = np.maximum(_resize(d, x1 - x0, y1 - y0), 0.0)
        return DepthPrediction(depth, None)


# ---------------------------------------------------------------------------------------
# UniDepth


@dataclasses.dataclass(frozen=True)
class Letterbox:
    """Aspect-preserving resize of an ``src_w x src_h`` image into ``dst_w x dst_h`` with
    centred zero padding: ``x_dst = s x_src + (pad_x + 0.5 s - 0.5)`` (OpenCV's
    centre-aligned resize, then the shift)."""

    src_w: int
    src_h: int
    dst_w: int
    dst_h: int

    @property
    def inner(self) -> tuple[int, int]:
        s = min(self.dst_w / self.src_w, self.dst_h / self.src_h)
        return min(self.dst_w, round(self.src_w * s)), min(self.dst_h, round(self.src_h * s))

    @property
    def pad(self) -> tuple[int, int]:
        iw, ih = self.inner
        return (self.dst_w - iw) // 2, (self.dst_h - ih) // 2

    def camera(self, cam: Camera) -> Camera:
        iw, ih = self.inner
        px, py = self.pad
        c = resized_camera(cam, iw, ih)
        return Camera(c.fx, c.fy, c.cx + px, c.cy + py, self.dst_w, self.dst_h)

    def forward(self, img: np.ndarray, pad_value: float = 0.0) -> np.ndarray:
        iw, ih = self.inner
        px, py = self.pad
        r = _resize(img, iw, ih)
        out = np.full((self.dst_h, self.dst_w) + img.shape[2:], pad_value, r.dtype)
        out[py : py + ih, px : px + iw] = r
        return out

    def backward(self, img: np.ndarray) -> np.ndarray:
        iw, ih = self.inner
        px, py = self.pad
        return _resize(np.ascontiguousarray(img[py : py + ih, px : px + iw]), self.src_w, self.src_h)


def unidepth_rays(camera: Camera) -> np.ndarray:
    """float32 [3, H, W] unit rays ``K^-1 [u + 0.5, v + 0.5, 1]`` normalised (the V2
    exporter's ``rays`` input, at network resolution)."""
    u, v = np.meshgrid(np.arange(camera.width, dtype=np.float64) + 0.5, np.arange(camera.height, dtype=np.float64) + 0.5)
    d = np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, np.ones_like(u)])
    return (d / np.linalg.norm(d, axis=0, keepdims=True)).astype(np.float32)


def imagenet_normalise(rgb: np.ndarray) -> np.ndarray:
    """uint8 [H, W, 3] -> float32 [3, H, W], ImageNet mean/std of RGB in [0, 1]."""
    x = rgb.astype(np.float32) / 255.0
    return ((x - IMAGENET_MEAN) / IMAGENET_STD).transpose(2, 0, 1)


class UniDepthONNX(DepthSource):
    """UniDepth exported to ONNX (see shared/design/REFERENCE.md).

    V2 layout: input ``rgbs`` float32 [B, 3, H, W] (ImageNet-normalised), optional ``rays``
    [B, 3, H, W]; outputs ``pts_3d`` [B, 3, H, W] (depth = channel 2), ``confidence``
    [B, 1, H, W], ``intrinsics`` [B, 3, 3]. 2024 layout: ``image`` (+ ``K`` [B, 3, 3]) ->
    ``depth`` [B, 1, H, W], ``confidence``, ``out_K``. The model has a fixed H, W; the
    frame is letterboxed into it, intrinsics rescaled, and depth / confidence resized back.

    Args:
        path: the ONNX file.
        use_camera: feed the camera (``rays`` / ``K``) when the model accepts it.
        input_shape: ``(H, W)`` if the export left them dynamic.
    """

    V2_OUT = ("pts_3d", "confidence", "intrinsics")
    OLD_OUT = ("depth", "confidence", "out_K")

    def __init__(self, path: os.PathLike, use_camera: bool = True, input_shape: Optional[tuple[int, int]] = None, threads: Optional[int] = None):
        self.path = Path(path)
        self.session = onnx_session(self.path, threads)
        ins = {i.name: i for i in self.session.get_inputs()}
        outs = [o.name for o in self.session.get_outputs()]
        expected = (
            "V2: inputs rgbs[B,3,H,W] (+ rays[B,3,H,W]) -> outputs pts_3d[B,3,H,W], confidence[B,1,H,W], "
            "intrinsics[B,3,3]; or 2024: inputs image[B,3,H,W] (+ K[B,3,3]) -> outputs depth[B,1,H,W], "
            "confidence, out_K"
        )
        if "rgbs" in ins and set(ins) <= {"rgbs", "rays"} and "pts_3d" in outs:
            self.layout, self._img, self._cam = "v2", "rgbs", ("rays" if "rays" in ins else None)
        elif "image" in ins and set(ins) <= {"image", "K"} and "depth" in outs:
            self.layout, self._img, self._cam = "2024", "image", ("K" if "K" in ins else None)
        else:
            raise DataError(
                f"{self.path}: ONNX model does not match the UniDepth contract; expected {expected}; "
                f"found {_io_signature(self.session)}"
            )
        shape = list(ins[self._img].shape)
        if len(shape) != 4 or shape[1] != 3:
            raise DataError(f"{self.path}: input {self._img} must be [B, 3, H, W], found {shape}")
        if input_shape is not None:
            self.net_hw = tuple(int(v) for v in input_shape)
        elif isinstance(shape[2], int) and isinstance(shape[3], int):
            self.net_hw = (shape[2], shape[3])
        else:
            raise DataError(f"{self.path}: input {self._img} has dynamic H, W {shape[2:]}; pass input_shape=(H, W)")
        if self._cam == "rays" and list(ins["rays"].shape)[1:2] != [3]:
            raise DataError(f"{self.path}: input rays must be [B, 3, H, W], found {list(ins['rays'].shape)}")
        self.use_camera = use_camera and self._cam is not None
        self._conf = "confidence" if "confidence" in outs else None
        self._depth_out = "pts_3d" if self.layout == "v2" else "depth"
        self.name = f"unidepth[{self.path.name}]"
        self.key = f"unidepth-{file_sha256(self.path)[:16]}-{'cam' if self.use_camera else 'nocam'}"

    def inputs(self, rgb: np.ndarray, camera: Camera) -> tuple[dict, Letterbox]:
        """The feed dict for ``rgb`` uint8 [H, W, 3] and the letterbox to undo."""
        h, w = rgb.shape[:2]
        if (camera.width, camera.height) != (w, h):
            raise DataError(f"{self.name}: camera is {camera.width}x{camera.height} but the image is {w}x{h}")
        lb = Letterbox(w, h, self.net_hw[1], self.net_hw[0])
        # Padding with 0 after normalisation = the ImageNet mean colour.
        x = lb.forward(imagenet_normalise(rgb).transpose(1, 2, 0), 0.0).transpose(2, 0, 1)
        feed = {self._img: np.ascontiguousarray(x[None], np.float32)}
        if self.use_camera:
            net_cam = lb.camera(camera)
            if self._cam == "rays":
                feed["rays"] = unidepth_rays(net_cam)[None]
            else:
                feed["K"] = net_cam.K.astype(np.float32)[None]
        return feed, lb

    def predict(self, rgb: np.ndarray, camera: Camera) -> DepthPrediction:
        feed, lb = self.inputs(rgb, camera)
        names = [self._depth_out] + ([self._conf] if self._conf else [])
        res = self.session.run(names, feed)
        out = np.asarray(res[0], np.float32)
        hn, wn = self.net_hw
        want = (1, 3, hn, wn) if self.layout == "v2" else (1, 1, hn, wn)
        if out.shape != want:
            raise DataError(f"{self.path}: output {self._depth_out} has shape {list(out.shape)}, expected {list(want)}")
        d = out[0, 2] if self.layout == "v2" else out[0, 0]
        if not np.all(np.isfinite(d)):
            raise DataError(f"{self.path}: output {self._depth_out} has {int((~np.isfinite(d)).sum())} NaN/inf values")
        depth = np.maximum(lb.backward(d), 0.0).astype(np.float32)
        conf = None
        if self._conf:
            c = np.asarray(res[1], np.float32)
            if c.shape != (1, 1, hn, wn):
                raise DataError(f"{self.path}: output confidence has shape {list(c.shape)}, expected {[1, 1, hn, wn]}")
            conf = lb.backward(c[0, 0]).astype(np.float32)
        return DepthPrediction(depth, conf)


# ---------------------------------------------------------------------------------------
# Cache and factory


class CachedDepth(DepthSource):
    """On-disk cache of another source's predictions, one ``.npz`` per frame under
    ``cache_dir/sequence_key/source.key/``. The file name holds the timestamp, resolution
    and a hash of the RGB content (so undistortion or scaling changes miss the cache).
    """

    def __init__(self, source: DepthSource, cache_dir: os.PathLike, sequence_key: str):
        self.source = source
        self.dir = Path(cache_dir) / sequence_key / source.key
        self.name, self.key = source.name, source.key
        self.hits = self.misses = 0

    def _file(self, frame: Frame) -> Path:
        h, w = frame.rgb.shape[:2]
        digest = hashlib.sha1(np.ascontiguousarray(frame.rgb).tobytes()).hexdigest()[:12]
        return self.dir / f"{frame.timestamp:.6f}_{w}x{h}_{digest}.npz"

    def predict(self, rgb, camera):
        return self.source.predict(rgb, camera)

    def predict_frame(self, frame: Frame) -> DepthPrediction:
        f = self._file(frame)
        if f.is_file():
            try:
                with np.load(f) as z:
                    conf = z["confidence"] if "confidence" in z.files else None
                    pred = DepthPrediction(z["depth"], conf)
                self.hits += 1
                return check_prediction(pred, frame.rgb.shape[:2], f"cache file {f}")
            except (OSError, ValueError, KeyError) as e:
                warnings.warn(f"{f}: unreadable depth cache entry ({e}); recomputing")
        self.misses += 1
        pred = self.source.predict_frame(frame)
        self.dir.mkdir(parents=True, exist_ok=True)
        arrays = {"depth": pred.depth}
        if pred.confidence is not None:
            arrays["confidence"] = pred.confidence
        tmp = f.with_suffix(".tmp.npz")
        np.savez_compressed(tmp, **arrays)
        os.replace(tmp, f)  # atomic: a killed run leaves no half-written entry
        return pred


SOURCE_NAMES = "sensor, fastdepth, fastdepth:PATH, fastdepth-full, unidepth:PATH, sim:absrel=X,seed=N"


def make_depth_source(
    name: str,
    *,
    threads: Optional[int] = None,
    cache_dir: Optional[os.PathLike] = None,
    sequence_key: Optional[str] = None,
    fastdepth_framing: Optional[str] = None,
) -> DepthSource:
    """A depth source from its config / CLI name.

    ``sensor``; ``fastdepth`` (shared model, default framing), ``fastdepth-full`` /
    ``fastdepth-nyu`` (framing), ``fastdepth:PATH``; ``unidepth:PATH``;
    ``sim:absrel=0.08,seed=0`` (simulated prior, sensor depth degraded; see
    ``udgs_jax.depth.simulate``). With ``cache_dir`` and ``sequence_key`` a network source
    is wrapped in ``CachedDepth``.
    """
    kind, _, arg = name.partition(":")
    kind = kind.strip().lower()
    if kind == "sensor":
        return SensorDepth()
    if kind == "sim":
        from udgs_jax.depth.simulate import SimulatedDepth  # imports this module

        # Never cached: deterministic and a few milliseconds per frame, like reading it.
        return SimulatedDepth(arg)
    if kind.startswith("fastdepth"):
        framing = fastdepth_framing or DEFAULT_FASTDEPTH_FRAMING
        if kind in ("fastdepth-full", "fastdepth-nyu"):
            framing = kind.split("-")[1]
        elif kind != "fastdepth":
            raise ValueError(f"unknown depth source {name!r}; known: {SOURCE_NAMES}")
        src: DepthSource = FastDepth(arg or None, framing=framing, threads=threads)
    elif kind == "unidepth":
        if not arg:
            raise ValueError("unidepth needs the ONNX file: --depth unidepth:/path/to/unidepth.onnx")
        src = UniDepthONNX(arg, threads=threads)
    else:
        raise ValueError(f"unknown depth source {name!r}; known: {SOURCE_NAMES}")
    if cache_dir is not None and sequence_key is not None:
        src = CachedDepth(src, cache_dir, sequence_key)
    return src
