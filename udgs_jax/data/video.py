"""Your own RGB data: a video file or a folder of images, behind the TUM reader's ``Frame``.

No depth and no ground truth (``Frame.depth`` and ``Frame.pose_c2w`` are None;
``gt_trajectory`` is None): a depth network supplies the depth. Intrinsics come from a
calibration file (:func:`read_calibration`: OpenCV ``cv::FileStorage`` YAML/XML/JSON, ROS
``camera_calibration`` YAML, a ROS ``CameraInfo`` dump), from a field-of-view guess
(:func:`fov_intrinsics`), or from a network that predicts them (experiments/video.py).
A calibration made at another resolution of the same camera is rescaled to the images;
nonzero distortion is undone with the TUM reader's :class:`~udgs_jax.data.tum.Undistorter`.

Readers are lazy and indexable like :class:`~udgs_jax.data.tum.TumSequence`: a frame is
decoded when it is asked for (host numpy; nothing here runs under jit).
"""
from __future__ import annotations

import dataclasses
import logging
import math
import os
import re
from pathlib import Path
from typing import Iterator, Optional, Sequence, Union

import cv2
import numpy as np
import yaml

from udgs_jax.data.tum import DataError, Frame, Undistorter, load_rgb, read_file_list
from udgs_jax.geometry import Camera

log = logging.getLogger(__name__)
PathLike = Union[str, os.PathLike]

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".ppm")
DEFAULT_FPS = 30.0  # timestamps of frames whose source states no rate


# ---------------------------------------------------------------------------------------
# Intrinsics


@dataclasses.dataclass(frozen=True, eq=False)
class Intrinsics:
    """A pinhole camera, its distortion and where they came from.

    Attributes:
        camera: intrinsics at the size they were made for (``camera.width x height``);
            the reader rescales them to its images when the aspect ratio agrees.
        distortion: float64 [k], OpenCV order ``k1 k2 p1 p2 [k3 [k4 k5 k6]]`` (zeros: none).
        source: for the log and metrics.json, e.g. ``"calibration cam.yaml"``.
        guess: True when nothing measured them (``--fov``): said so in the log and outputs.
        size_known: False when the calibration file states no image size (then it is taken
            to be the images' native size).
    """

    camera: Camera
    distortion: np.ndarray
    source: str
    guess: bool = False
    size_known: bool = True

    def describe(self) -> dict:
        c = self.camera
        return {"source": self.source, "guess": self.guess, "fx": c.fx, "fy": c.fy, "cx": c.cx, "cy": c.cy,
                "width": c.width, "height": c.height, "distortion": [float(v) for v in self.distortion]}


def fov_intrinsics(fov_deg: float, width: int, height: int) -> Intrinsics:
    """A stated guess: horizontal field of view ``fov_deg``, square pixels, centred
    principal point, no distortion."""
    if not 1.0 <= fov_deg <= 179.0:
        raise DataError(f"--fov must be a horizontal field of view in degrees in [1, 179], got {fov_deg}")
    f = 0.5 * width / math.tan(math.radians(fov_deg) / 2)
    cam = Camera(f, f, (width - 1) / 2, (height - 1) / 2, width, height)
    return Intrinsics(cam, np.zeros(5), f"guess: horizontal field of view {fov_deg:g} deg", guess=True)


class _CalibLoader(yaml.SafeLoader):
    """PyYAML's safe loader that also reads OpenCV's ``!!opencv-matrix`` tag (as a mapping)."""


_CalibLoader.add_constructor("tag:yaml.org,2002:opencv-matrix", lambda loader, node: loader.construct_mapping(node, deep=True))


def _load_calibration_dict(path: Path) -> dict:
    if path.suffix.lower() in (".xml", ".json"):
        return _load_filestorage(path)
    text = path.read_text(encoding="utf-8", errors="replace")
    # OpenCV writes the directive '%YAML:1.0' (a colon where YAML wants a space), which
    # PyYAML rejects; the document itself is plain YAML apart from the matrix tag.
    text = re.sub(r"^\s*%YAML[: ]?[0-9.]*[^\n]*\n", "", text, count=1)
    try:
        d = yaml.load(text, Loader=_CalibLoader)
    except yaml.YAMLError as e:
        raise DataError(f"{path}: not a readable YAML calibration file: {str(e).splitlines()[0]}") from None
    if not isinstance(d, dict):
        raise DataError(f"{path}: expected a mapping of calibration keys, found a {type(d).__name__}")
    return d


def _load_filestorage(path: Path) -> dict:
    """The top-level nodes of an OpenCV FileStorage XML/JSON file (matrices as arrays)."""
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    if not fs.isOpened():
        raise DataError(f"{path}: OpenCV FileStorage cannot read this file")
    out: dict = {}
    root = fs.root()
    for key in root.keys():
        n = root.getNode(key)
        if n.isMap() or n.isSeq():
            m = n.mat()
            if m is not None:
                out[key] = np.asarray(m, np.float64)
            elif n.isSeq():
                out[key] = [n.at(i).real() for i in range(n.size())]
        elif n.isString():
            out[key] = n.string()
        elif n.isReal() or n.isInt():
            out[key] = n.real()
    fs.release()
    return out


def _flat_numbers(value, path: Path, key: str) -> np.ndarray:
    """A matrix value as float64 numbers: ``{rows, cols, data}`` (OpenCV / ROS), a flat or
    nested list, or an array."""
    if isinstance(value, dict):
        if "data" not in value:
            raise DataError(f"{path}: '{key}' is a mapping without 'data' (keys: {', '.join(map(str, value))})")
        value = value["data"]
    try:
        a = np.asarray(value, np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise DataError(f"{path}: '{key}' is not a list of numbers: {str(value)[:80]!r}") from None
    if not np.all(np.isfinite(a)):
        raise DataError(f"{path}: '{key}' has non-finite values")
    return a


def _find(d: dict, keys: Sequence[str]):
    for k in keys:
        if k in d and d[k] is not None:
            return k, d[k]
    return None, None


# Key spellings per quantity: OpenCV FileStorage / ROS camera_calibration, ROS CameraInfo
# (ROS 1 upper case, ROS 2 lower case), ORB-SLAM-style flat 'Camera.fx' keys.
_K_KEYS = ("camera_matrix", "K", "k", "cameraMatrix", "intrinsic_matrix")
_D_KEYS = ("distortion_coefficients", "D", "d", "dist_coeffs", "distCoeffs", "distortion")
_W_KEYS = ("image_width", "width", "imageWidth", "Camera.width", "Camera1.width", "cols")
_H_KEYS = ("image_height", "height", "imageHeight", "Camera.height", "Camera1.height", "rows")
_RADTAN = ("plumb_bob", "rational_polynomial", "radtan", "radial-tangential", "pinhole", "none", "")


def read_calibration(path: PathLike) -> Intrinsics:
    """Intrinsics from a calibration file.

    Layouts: OpenCV ``cv::FileStorage`` (``camera_matrix`` / ``distortion_coefficients``
    as ``!!opencv-matrix``, ``image_width`` / ``image_height``; YAML, XML or JSON), ROS
    ``camera_calibration`` YAML (same keys, ``{rows, cols, data}``), a ROS ``CameraInfo``
    message (``K``/``k`` [9], ``D``/``d``, ``width``, ``height``, ``distortion_model``), or
    flat ``fx fy cx cy [k1 k2 p1 p2 k3]`` keys (optionally ``Camera.``-prefixed).

    Raises:
        DataError: the file is missing or unreadable, has no camera matrix, a matrix of the
            wrong size, non-positive focal lengths, or a distortion model other than
            OpenCV's radial-tangential; the message names the file and the key.
    """
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: calibration file not found")
    d = _load_calibration_dict(path)
    # A single nested camera (e.g. 'cam0:' or 'camera:') holds the keys.
    if not any(k in d for k in _K_KEYS + ("fx", "Camera.fx", "Camera1.fx")):
        nested = [v for v in d.values() if isinstance(v, dict)]
        if len(nested) == 1:
            d = nested[0]
    kkey, kval = _find(d, _K_KEYS)
    if kkey is not None:
        k = _flat_numbers(kval, path, kkey)
        if k.size != 9:
            raise DataError(f"{path}: '{kkey}' has {k.size} values, expected 9 (a 3x3 camera matrix)")
        fx, fy, cx, cy = k[0], k[4], k[2], k[5]
    else:
        flat = {}
        for q in ("fx", "fy", "cx", "cy"):
            qk, qv = _find(d, (q, f"Camera.{q}", f"Camera1.{q}"))
            flat[q] = qv
        if any(v is None for v in flat.values()):
            raise DataError(
                f"{path}: no camera matrix: expected 'camera_matrix' (OpenCV FileStorage, ROS camera_calibration), "
                f"'K' / 'k' (ROS CameraInfo) or 'fx', 'fy', 'cx', 'cy'; found keys: {', '.join(map(str, d)) or 'none'}"
            )
        try:
            fx, fy, cx, cy = (float(flat[q]) for q in ("fx", "fy", "cx", "cy"))
        except (TypeError, ValueError):
            raise DataError(f"{path}: fx, fy, cx, cy must be numbers, got {flat}") from None
    if not (fx > 0 and fy > 0):
        raise DataError(f"{path}: focal lengths must be positive, got fx={fx}, fy={fy}")

    dkey, dval = _find(d, _D_KEYS)
    if dkey is not None:
        dist = _flat_numbers(dval, path, dkey)
    else:
        coeffs = [_find(d, (c, f"Camera.{c}", f"Camera1.{c}"))[1] for c in ("k1", "k2", "p1", "p2", "k3")]
        dist = np.array([0.0 if c is None else float(c) for c in coeffs])
    model = str(d.get("distortion_model", "") or "").strip().lower()
    if model not in _RADTAN and np.any(dist != 0):
        raise DataError(
            f"{path}: distortion_model {model!r} is not supported (OpenCV radial-tangential only: plumb_bob, "
            "rational_polynomial); undistort the images first and give a pinhole calibration"
        )
    if dist.size not in (0, 4, 5, 8, 12, 14):
        raise DataError(f"{path}: '{dkey}' has {dist.size} coefficients; OpenCV takes 4, 5, 8, 12 or 14")
    if dist.size == 0:
        dist = np.zeros(5)

    wkey, w = _find(d, _W_KEYS)
    hkey, h = _find(d, _H_KEYS)
    size_known = w is not None and h is not None
    try:
        # Without a stated size, the principal point's position is the best clue; the
        # reader replaces it with the images' size (and says so).
        width = int(w) if size_known else max(1, int(round(2 * cx + 1)))
        height = int(h) if size_known else max(1, int(round(2 * cy + 1)))
    except (TypeError, ValueError):
        raise DataError(f"{path}: image size '{wkey}', '{hkey}' must be integers, got {w!r}, {h!r}") from None
    cam = Camera(fx, fy, cx, cy, width, height)
    return Intrinsics(cam, dist, f"calibration {path}", guess=False, size_known=size_known)


def fit_intrinsics(intr: Intrinsics, width: int, height: int, what: str) -> Camera:
    """``intr``'s camera at the native image size ``width x height``.

    A calibration for another resolution of the same aspect ratio (within 1 %) is
    rescaled (:meth:`Camera.resized`); a different aspect ratio is an error: another
    camera, or a cropped video.
    """
    c = intr.camera
    if not intr.size_known:
        log.warning("%s states no image size; taking it to be the images' %dx%d", intr.source, width, height)
        return Camera(c.fx, c.fy, c.cx, c.cy, width, height)
    if (c.width, c.height) == (width, height):
        return c
    if abs(c.width / c.height - width / height) > 0.01 * width / height:
        raise DataError(
            f"{intr.source}: made for {c.width}x{c.height} images but {what} has {width}x{height}, a different "
            "aspect ratio (another camera, or a cropped/rotated video?)"
        )
    log.info("%s: rescaling intrinsics from %dx%d to the images' %dx%d", intr.source, c.width, c.height, width, height)
    return c.resized(width, height)


def target_size(width: int, height: int, scale: Optional[float] = None,
                resize: Optional[Union[int, tuple[int, int]]] = None) -> tuple[int, int]:
    """The processing size of ``width x height`` images.

    ``resize`` ``(W, H)`` is taken as is; ``resize`` ``W`` (an int) keeps the aspect ratio
    with the height rounded to an even number (tracking at half resolution needs even
    sizes); ``scale`` multiplies both sides, rounded to even; neither: native size.
    """
    if resize is not None and scale is not None:
        raise DataError("give either resize or scale, not both")
    if resize is not None:
        if isinstance(resize, (tuple, list)):
            w, h = (int(v) for v in resize)
        else:
            w = int(resize)
            h = 2 * max(1, int(round(w * height / width / 2)))
    elif scale is not None:
        if not scale > 0:
            raise DataError(f"scale must be > 0, got {scale}")
        w = 2 * max(1, int(round(width * scale / 2)))
        h = 2 * max(1, int(round(height * scale / 2)))
    else:
        return width, height
    if w <= 0 or h <= 0:
        raise DataError(f"resize to {w}x{h}: sizes must be positive")
    return w, h


def parse_resize(text: str) -> Union[int, tuple[int, int]]:
    """``'320x240'`` -> (320, 240); ``'320'`` -> 320 (width, height by aspect ratio)."""
    m = re.fullmatch(r"\s*(\d+)\s*(?:[xX]\s*(\d+))?\s*", text)
    if not m:
        raise DataError(f"--resize takes WIDTHxHEIGHT or WIDTH (e.g. 320x240 or 320), got {text!r}")
    return (int(m.group(1)), int(m.group(2))) if m.group(2) else int(m.group(1))


# ---------------------------------------------------------------------------------------
# Readers


class _RgbSequence:
    """Shared pipeline of the RGB-only readers: decode (subclass) -> check size ->
    undistort (when the distortion is nonzero) -> resize -> ``Frame``.

    Subclasses set ``self.path``, ``self.name``, ``self._native`` (W, H) and implement
    ``_decode(j) -> uint8 RGB [H, W, 3]`` (``j`` an index before striding), ``_source(j)``.
    """

    gt_trajectory = None  # no ground truth: evaluation skips trajectory metrics

    def _setup(self, n_total: int, timestamps: np.ndarray, intrinsics: Union[Intrinsics, Camera],
               stride: int, max_frames: Optional[int], scale: Optional[float], resize) -> None:
        if stride < 1:
            raise DataError(f"stride must be >= 1, got {stride}")
        if max_frames is not None and max_frames < 1:
            raise DataError(f"max_frames must be >= 1, got {max_frames}")
        if isinstance(intrinsics, Camera):
            intrinsics = Intrinsics(intrinsics, np.zeros(5), "camera argument")
        self.intrinsics = intrinsics
        keep = np.arange(n_total)[::stride]
        if max_frames is not None:
            keep = keep[:max_frames]
        self._keep = keep
        self._ts = np.asarray(timestamps, np.float64)[keep]
        w, h = self._native
        self.native_camera = fit_intrinsics(intrinsics, w, h, str(self.path))
        self.distortion = np.asarray(intrinsics.distortion, np.float64)
        self._undistorter = Undistorter.create(self.native_camera, self.distortion) if np.any(self.distortion != 0) else None
        tw, th = target_size(w, h, scale, resize)
        self.camera = self.native_camera if (tw, th) == (w, h) else self.native_camera.resized(tw, th)
        mask = self._undistorter.valid if self._undistorter is not None else np.ones((h, w), bool)
        if (tw, th) != (w, h):
            # A low-res pixel is valid only if all the pixels it averages are.
            mask = cv2.resize(mask.astype(np.float32), (tw, th), interpolation=cv2.INTER_AREA) > 0.999
        self._valid_mask = mask

    def __len__(self) -> int:
        return len(self._keep)

    @property
    def timestamps(self) -> np.ndarray:
        """float64 [N] frame times in seconds."""
        return self._ts.copy()

    @property
    def valid_mask(self) -> np.ndarray:
        return self._valid_mask

    def gt_pose(self, i: int) -> None:
        return None

    def has_depth(self, i: int) -> bool:
        return False

    def source_index(self, i: int) -> int:
        """Index of frame ``i`` in the video / sorted image list (before stride)."""
        return int(self._keep[i])

    def __getitem__(self, i: int) -> Frame:
        n = len(self)
        if not -n <= i < n:
            raise IndexError(f"frame {i} out of range for {self.name} ({n} frames)")
        i = i % n
        j = int(self._keep[i])
        rgb = self._decode(j)
        w, h = self._native
        if rgb.shape[:2] != (h, w):
            raise DataError(
                f"{self._source(j)}: image size {rgb.shape[1]}x{rgb.shape[0]} differs from the first image's {w}x{h} "
                "(all frames must have one size)"
            )
        if self._undistorter is not None:
            rgb = self._undistorter.rgb(rgb)
        if (self.camera.width, self.camera.height) != (w, h):
            rgb = cv2.resize(rgb, (self.camera.width, self.camera.height), interpolation=cv2.INTER_AREA)
        return Frame(index=i, timestamp=float(self._ts[i]), rgb=np.ascontiguousarray(rgb), depth=None, pose_c2w=None,
                     valid_mask=self._valid_mask, camera=self.camera, rgb_path=self._source(j))

    def __iter__(self) -> Iterator[Frame]:
        for i in range(len(self)):
            yield self[i]

    def __repr__(self) -> str:
        return f"{type(self).__name__}({str(self.path)!r}, frames={len(self)}, camera={self.camera})"


class VideoSequence(_RgbSequence):
    """Lazy reader of a video file (anything this OpenCV build's FFmpeg reads).

    Frames are decoded forward only (grab, then retrieve): a request behind the current
    position reopens the file and grabs forward, because seeking by frame number is not
    exact for every codec. The SLAM loop reads in order; evaluation makes two more passes.

    Args:
        path: the video file.
        intrinsics: an :class:`Intrinsics` (or a ``Camera`` without distortion) for the
            video's native size (or another size of the same aspect ratio).
        stride, max_frames: keep every ``stride``-th frame, at most ``max_frames``.
        scale, resize: processing size (:func:`target_size`).
        fps: frame rate for the timestamps (``i / fps``); default the container's, else 30.

    Raises:
        DataError: the file is missing, OpenCV cannot open it, or no frame decodes.
    """

    def __init__(self, path: PathLike, intrinsics: Union[Intrinsics, Camera], *, stride: int = 1,
                 max_frames: Optional[int] = None, scale: Optional[float] = None, resize=None,
                 fps: Optional[float] = None) -> None:
        self.path = Path(path)
        self.name = self.path.stem
        if not self.path.is_file():
            raise DataError(f"{self.path}: video file not found")
        cap = self._open()
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        rate = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
        ok, first = cap.read()
        cap.release()
        if not ok or first is None:
            raise DataError(f"{self.path}: OpenCV opened the file but decoded no frame (empty or corrupt video)")
        if n <= 0:
            n = self._count()  # containers without a frame count: count by grabbing
        self.fps = float(fps) if fps else (rate if rate > 0 else DEFAULT_FPS)
        if not (fps or rate > 0):
            log.warning("%s: no frame rate in the container; timestamps assume %g fps", self.path, DEFAULT_FPS)
        self.header_frames = n
        self._native = (first.shape[1], first.shape[0])
        self._cap, self._pos = None, 0
        self._setup(n, np.arange(n) / self.fps, intrinsics, stride, max_frames, scale, resize)

    def _open(self):
        cap = cv2.VideoCapture(str(self.path), cv2.CAP_FFMPEG)
        if not cap.isOpened():
            cap.release()
            cap = cv2.VideoCapture(str(self.path))  # another backend (e.g. OpenCV's own MJPEG reader)
        if not cap.isOpened():
            raise DataError(f"{self.path}: OpenCV cannot open this as a video (not a video file, or a codec this "
                            "OpenCV build lacks)")
        return cap

    def _count(self) -> int:
        cap, n = self._open(), 0
        while cap.grab():
            n += 1
        cap.release()
        return n

    def _source(self, j: int) -> Path:
        return self.path

    def _decode(self, j: int) -> np.ndarray:
        if self._cap is None or j < self._pos:
            if self._cap is not None:
                self._cap.release()
            self._cap, self._pos = self._open(), 0
        while self._pos < j:
            if not self._cap.grab():
                break
            self._pos += 1
        ok, img = self._cap.read() if self._pos == j else (False, None)
        if not ok or img is None:
            self._cap.release()
            self._cap = None
            raise DataError(
                f"{self.path}: frame {j} does not decode although the container says {self.header_frames} frames "
                f"(truncated video?); pass a smaller --max-frames"
            )
        self._pos += 1
        if img.ndim == 2:
            return cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
        return cv2.cvtColor(img, cv2.COLOR_BGRA2RGB if img.shape[2] == 4 else cv2.COLOR_BGR2RGB)

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None


def _natural_key(p: Path):
    # 'img2' before 'img10': numbers compare as numbers.
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", p.name)]


def list_images(folder: PathLike) -> list[Path]:
    """Image files of ``folder`` (not recursive) in natural name order.

    Raises:
        DataError: not a folder, or no image file in it.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise DataError(f"{folder}: image folder not found")
    files = sorted((p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_EXTENSIONS), key=_natural_key)
    if not files:
        raise DataError(f"{folder}: no image files ({', '.join(IMAGE_EXTENSIONS)}) in this folder")
    return files


class ImageFolderSequence(_RgbSequence):
    """Lazy reader of a folder of images (one camera, one size).

    Order and times: with ``timestamps`` a file of ``timestamp filename`` lines (TUM's
    ``rgb.txt`` layout; names relative to the list's folder, else to ``folder``) gives both;
    a file of one number per line gives the times of the images in name order. Without
    it the images are in natural name order (``img2`` before ``img10``) and timestamped by
    their names when every name is a number (TUM's ``1305031102.175304.png``), else
    ``i / fps``.

    Raises:
        DataError: an empty or missing folder, a timestamps file that does not match the
            images, an undecodable image, or (when a frame is read) an image whose size
            differs from the first's; each message names the file.
    """

    def __init__(self, folder: PathLike, intrinsics: Union[Intrinsics, Camera], *, timestamps: Optional[PathLike] = None,
                 stride: int = 1, max_frames: Optional[int] = None, scale: Optional[float] = None, resize=None,
                 fps: Optional[float] = None) -> None:
        self.path = Path(folder)
        self.name = self.path.name
        if timestamps is not None and _is_file_list(Path(timestamps)):
            files, ts = self._from_list(Path(timestamps))
        else:
            files = list_images(self.path)
            ts = self._times(files, Path(timestamps) if timestamps is not None else None, fps)
        self._files = files
        first = load_rgb(files[0])
        self._native = (first.shape[1], first.shape[0])
        self._setup(len(files), ts, intrinsics, stride, max_frames, scale, resize)

    def _from_list(self, lst: Path) -> tuple[list[Path], np.ndarray]:
        files, ts = [], []
        for t, fields in read_file_list(lst):
            cands = [lst.parent / fields[0], self.path / fields[0], self.path / Path(fields[0]).name]
            p = next((c for c in cands if c.is_file()), None)
            if p is None:
                raise DataError(f"{lst}: names {fields[0]!r} (t={t:.6f}), which is not in {lst.parent} nor {self.path}")
            files.append(p)
            ts.append(t)
        if not files:
            raise DataError(f"{lst}: lists no images")
        return files, np.asarray(ts, np.float64)

    @staticmethod
    def _times(files: list[Path], ts_file: Optional[Path], fps: Optional[float]) -> np.ndarray:
        if ts_file is not None:
            if not ts_file.is_file():
                raise DataError(f"{ts_file}: timestamps file not found")
            vals = []
            for lineno, line in enumerate(ts_file.read_text(errors="replace").splitlines(), 1):
                s = line.strip()
                if not s or s.startswith("#"):
                    continue
                try:
                    vals.append(float(s.split()[0].rstrip(",")))
                except ValueError:
                    raise DataError(f"{ts_file}:{lineno}: not a number: {s[:80]!r}") from None
            if len(vals) != len(files):
                raise DataError(f"{ts_file}: {len(vals)} timestamps for {len(files)} images in {files[0].parent}")
            return np.asarray(vals, np.float64)
        try:
            return np.array([float(p.stem) for p in files])
        except ValueError:
            return np.arange(len(files)) / float(fps or DEFAULT_FPS)

    def _source(self, j: int) -> Path:
        return self._files[j]

    def _decode(self, j: int) -> np.ndarray:
        return load_rgb(self._files[j])


def _is_file_list(p: Path) -> bool:
    """True when ``p`` has ``timestamp filename`` lines (not just one number per line)."""
    if not p.is_file():
        raise DataError(f"{p}: timestamps file not found")
    for line in p.read_text(errors="replace").splitlines():
        s = line.strip()
        if s and not s.startswith("#"):
            return len(s.replace(",", " ").split()) >= 2
    return False


def is_video_file(path: PathLike) -> bool:
    p = Path(path)
    return p.is_file() and p.suffix.lower() not in IMAGE_EXTENSIONS + (".txt", ".yaml", ".yml", ".json", ".xml")


def open_rgb(path: PathLike, intrinsics: Union[Intrinsics, Camera], **kwargs) -> Union[VideoSequence, ImageFolderSequence]:
    """A :class:`VideoSequence` for a file, an :class:`ImageFolderSequence` for a folder.

    Raises:
        DataError: ``path`` does not exist (or is an image / text file, not a video).
    """
    p = Path(path)
    if p.is_dir():
        return ImageFolderSequence(p, intrinsics, **kwargs)
    if not p.exists():
        raise DataError(f"{p}: no such video file or image folder")
    if not is_video_file(p):
        raise DataError(f"{p}: expected a video file or a folder of images, got a {p.suffix} file")
    kwargs.pop("timestamps", None)
    return VideoSequence(p, intrinsics, **kwargs)


def native_size(path: PathLike) -> tuple[int, int]:
    """``(width, height)`` of a video's first frame or of a folder's first image (to make
    a ``--fov`` guess before opening the reader)."""
    p = Path(path)
    if p.is_dir():
        img = load_rgb(list_images(p)[0])
        return img.shape[1], img.shape[0]
    cap = cv2.VideoCapture(str(p), cv2.CAP_FFMPEG)
    if not cap.isOpened():
        cap = cv2.VideoCapture(str(p))
    ok, img = cap.read() if cap.isOpened() else (False, None)
    cap.release()
    if not ok or img is None:
        raise DataError(f"{p}: OpenCV cannot open this as a video or decodes no frame (not a video file, or a codec "
                        "this OpenCV build lacks)")
    return img.shape[1], img.shape[0]
