"""TUM RGB-D sequences: file lists, timestamp association, calibration, undistortion.

A sequence folder in TUM's layout holds ``rgb.txt``, ``depth.txt`` (``timestamp path``
lines) and ``groundtruth.txt`` (``timestamp tx ty tz qx qy qz qw``, camera to world).
Frames are indexed by the RGB list; depth and ground truth are attached by nearest
timestamp within a tolerance (``None`` when nothing is close enough). Images are decoded
lazily, one frame at a time, on the host (numpy); nothing here runs under jit.
"""
from __future__ import annotations

import dataclasses
import os
import re
from pathlib import Path
from typing import Iterator, Optional, Sequence, Union

import cv2
import numpy as np

from udgs_jax.data.trajectory import Trajectory, TrajectoryError, data_lines, read_tum_trajectory
from udgs_jax.geometry import Camera

PathLike = Union[str, os.PathLike]

DEPTH_SCALE = 5000.0  # TUM depth PNG value per metre
TUM_BASE_URL = "https://cvg.cit.tum.de/rgbd/dataset"


class DataError(ValueError):
    """Bad or missing input data; the message names the file and the problem."""


# ---------------------------------------------------------------------------------------
# Calibration

# Pinhole + OpenCV radial-tangential (k1, k2, p1, p2, k3) of the RGB camera at 640x480,
# from TUM's calibration page (see shared/design/REFERENCE.md).
CALIBRATIONS: dict[str, tuple[Camera, np.ndarray]] = {
    "freiburg1": (
        Camera(517.306408, 516.469215, 318.643040, 255.313989, 640, 480),
        np.array([0.262383, -0.953104, -0.005358, 0.002628, 1.163314]),
    ),
    "freiburg2": (
        Camera(520.908620, 521.007327, 325.141442, 249.701764, 640, 480),
        np.array([0.231222, -0.784899, -0.003257, -0.000105, 0.917205]),
    ),
    # freiburg3 images were undistorted by TUM before publication.
    "freiburg3": (Camera(535.4, 539.2, 320.1, 247.6, 640, 480), np.zeros(5)),
}


# Rolling-shutter readout of the RGB cameras as a fraction of the frame interval, top row
# first: the value tracking and mapping model (SlamConfig.track_rolling_shutter,
# map_rolling_shutter) unless the run sets it. An effective value, chosen by the SLAM's
# accuracy, not a datasheet readout: with the map modelling the shutter too, 0.6 was the best
# of 0.3 / 0.6 / 0.9 / 1.2 on fr1_xyz and 0.3 of 0.3 / 0.6 / 0.9 on fr3_teddy by ATE
# (experiments/results/tracking_gn.md section 7). freiburg2's Kinect is freiburg1's model;
# not measured. A sequence folder may hold ROLLING_SHUTTER_FILE (one number) to say
# otherwise: experiments.synthetic_room writes its own (0 = global shutter).
ROLLING_SHUTTER = {"freiburg1": 0.6, "freiburg2": 0.6, "freiburg3": 0.3}
ROLLING_SHUTTER_FILE = "rolling_shutter.txt"


def sequence_family(name: str) -> str:
    """``'freiburg1' | 'freiburg2' | 'freiburg3'`` from a folder or short name.

    Raises:
        DataError: the name says neither ``freiburgN`` nor ``frN``.
    """
    base = Path(str(name)).name.lower()
    m = re.search(r"freiburg([123])", base) or re.match(r"fr([123])(_|$)", base)
    if not m:
        raise DataError(
            f"cannot tell the camera of sequence {name!r}: its name contains no "
            "'freiburg1/2/3' (or 'fr1/2/3_'); pass camera= and distortion= explicitly"
        )
    return f"freiburg{m.group(1)}"


def calibration(family_or_name: str) -> tuple[Camera, np.ndarray]:
    """``(Camera at 640x480, distortion float64 [5])`` for a family or sequence name."""
    fam = family_or_name if family_or_name in CALIBRATIONS else sequence_family(family_or_name)
    cam, dist = CALIBRATIONS[fam]
    return cam, dist.copy()


def resized_camera(camera: Camera, width: int, height: int) -> Camera:
    """Intrinsics after ``cv2.resize`` of the image to ``width x height``
    (:meth:`Camera.resized`: OpenCV aligns pixel centres, which moves the principal point
    by ``0.5 (s - 1)`` beyond plain scaling)."""
    return camera.resized(width, height)


# ---------------------------------------------------------------------------------------
# Undistortion


@dataclasses.dataclass(frozen=True)
class Undistorter:
    """Precomputed OpenCV remap to the same pinhole K (as MonoGS does) and its border mask.

    Attributes:
        map_x, map_y: float32 [H, W] source coordinates for each output pixel.
        valid: bool [H, W], True where the source point lies inside the distorted image
            (False on the black border that undistortion leaves).
    """

    map_x: np.ndarray
    map_y: np.ndarray
    valid: np.ndarray

    @staticmethod
    def create(camera: Camera, distortion: np.ndarray) -> "Undistorter":
        K = camera.K
        size = (camera.width, camera.height)
        mx, my = cv2.initUndistortRectifyMap(
            K, np.asarray(distortion, np.float64), None, K, size, cv2.CV_32FC1
        )
        # Bilinear sampling needs both neighbours inside the image.
        valid = (mx >= 0) & (my >= 0) & (mx <= camera.width - 1) & (my <= camera.height - 1)
        return Undistorter(mx, my, valid)

    def rgb(self, img: np.ndarray) -> np.ndarray:
        return cv2.remap(img, self.map_x, self.map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)

    def depth(self, depth: np.ndarray) -> np.ndarray:
        # Nearest keeps measured values: bilinear would invent depths across edges and
        # blend valid readings with the zeros of missing ones.
        return cv2.remap(depth, self.map_x, self.map_y, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT)


# ---------------------------------------------------------------------------------------
# File lists and association


def read_file_list(path: PathLike) -> list[tuple[float, list[str]]]:
    """Parse a TUM list (``rgb.txt``, ``depth.txt``, ...): ``[(timestamp, [fields...])]``.

    Lines beginning with ``#`` are comments whatever their text; commas count as spaces.

    Raises:
        DataError: missing file or a line whose first field is not a number.
    """
    path = Path(path)
    out = []
    for lineno, s, parts in data_lines(path, DataError, "file list"):
        try:
            ts = float(parts[0])
        except ValueError:
            raise DataError(f"{path}:{lineno}: timestamp is not a number: {s[:80]!r}") from None
        if len(parts) < 2:
            raise DataError(f"{path}:{lineno}: expected 'timestamp filename', got {s[:80]!r}")
        out.append((ts, parts[1:]))
    return out


def associate_nearest(query: np.ndarray, reference: np.ndarray, tolerance: float) -> np.ndarray:
    """For each query time the index of the nearest reference time, or -1 beyond tolerance.

    Args:
        query: float64 [N] timestamps (any order).
        reference: float64 [M] timestamps (any order).
        tolerance: maximal |dt| in seconds (inclusive).
    Returns:
        int64 [N] indices into ``reference`` (-1 where no reference is within tolerance).
    """
    query = np.asarray(query, np.float64).reshape(-1)
    reference = np.asarray(reference, np.float64).reshape(-1)
    if reference.size == 0:
        return np.full(query.shape, -1, np.int64)
    order = np.argsort(reference, kind="stable")
    ref = reference[order]
    hi = np.clip(np.searchsorted(ref, query), 0, ref.size - 1)
    lo = np.clip(hi - 1, 0, ref.size - 1)
    pick = np.where(np.abs(ref[lo] - query) <= np.abs(ref[hi] - query), lo, hi)
    ok = np.abs(ref[pick] - query) <= tolerance
    return np.where(ok, order[pick], -1).astype(np.int64)


# ---------------------------------------------------------------------------------------
# Image decoding


def load_rgb(path: PathLike, expect_hw: Optional[tuple[int, int]] = None) -> np.ndarray:
    """Decode an 8-bit colour PNG as uint8 RGB ``[H, W, 3]``.

    Raises:
        DataError: missing, undecodable, not 8-bit 3-channel, or not ``expect_hw``.
    """
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: RGB image not found")
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DataError(f"{path}: cannot decode image (corrupt or not a PNG/JPEG)")
    if img.dtype != np.uint8:
        raise DataError(f"{path}: expected an 8-bit RGB image, got dtype {img.dtype}")
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
    elif img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    elif img.shape[2] == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    else:
        raise DataError(f"{path}: expected 3 colour channels, got shape {img.shape}")
    if expect_hw is not None and img.shape[:2] != tuple(expect_hw):
        raise DataError(
            f"{path}: wrong image size {img.shape[1]}x{img.shape[0]}, "
            f"expected {expect_hw[1]}x{expect_hw[0]} (the camera's)"
        )
    return np.ascontiguousarray(img)


def load_depth(path: PathLike, expect_hw: Optional[tuple[int, int]] = None, scale: float = DEPTH_SCALE) -> np.ndarray:
    """Decode a 16-bit TUM depth PNG as float32 metres ``[H, W]`` (0 = no reading).

    Raises:
        DataError: missing, undecodable, not single-channel 16-bit, or not ``expect_hw``.
    """
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: depth image not found")
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DataError(f"{path}: cannot decode depth image (corrupt or not a PNG)")
    if img.dtype != np.uint16 or img.ndim != 2:
        raise DataError(
            f"{path}: expected a single-channel 16-bit depth PNG, got dtype {img.dtype} shape {img.shape}"
        )
    if expect_hw is not None and img.shape != tuple(expect_hw):
        raise DataError(
            f"{path}: wrong depth size {img.shape[1]}x{img.shape[0]}, "
            f"expected {expect_hw[1]}x{expect_hw[0]} (the camera's)"
        )
    return img.astype(np.float32) / np.float32(scale)


# ---------------------------------------------------------------------------------------
# Frames and sequences


@dataclasses.dataclass(frozen=True, eq=False)
class Frame:
    """One RGB frame with what is associated to it.

    Attributes:
        index: position in the (strided) sequence, 0-based.
        timestamp: float, seconds (the RGB image's).
        rgb: uint8 [H, W, 3].
        depth: float32 [H, W] metres, 0 = invalid; None when no depth image is within
            tolerance (or the sequence has none).
        pose_c2w: float64 [4, 4] ground-truth camera to world, None when no ground-truth
            sample is within tolerance.
        valid_mask: bool [H, W], False on the undistortion border.
        camera: intrinsics of ``rgb`` (after undistortion and scaling).
        rgb_path: the source PNG (a cache key for depth networks).
    """

    index: int
    timestamp: float
    rgb: np.ndarray
    depth: Optional[np.ndarray]
    pose_c2w: Optional[np.ndarray]
    valid_mask: np.ndarray
    camera: Camera
    rgb_path: Optional[Path] = None


class TumSequence:
    """Lazy reader of one TUM RGB-D sequence folder.

    Args:
        path: the sequence folder (``rgb.txt`` inside).
        stride: keep every ``stride``-th RGB frame.
        max_frames: keep at most this many frames (after striding).
        scale: resize factor for images and intrinsics (e.g. 0.5 -> 320x240).
        undistort: remap to the pinhole model; default True when the distortion is nonzero
            (freiburg1/2), False for freiburg3.
        tolerance: max |dt| (s) between an RGB frame and its depth image.
        gt_tolerance: max |dt| (s) between an RGB frame and its ground-truth pose.
        camera, distortion: override the family calibration (at the images' native size).
        depth_scale: depth PNG units per metre.
        rolling_shutter: the RGB readout as a fraction of the frame interval (attribute
            ``rolling_shutter``); default: the folder's ``rolling_shutter.txt``, else the
            family's (:data:`ROLLING_SHUTTER`), else 0.

    Raises:
        DataError: missing ``rgb.txt``, a list naming a file that does not exist, an empty
            list, or a depth / ground-truth list of which no entry is within tolerance.
    """

    def __init__(
        self,
        path: PathLike,
        *,
        stride: int = 1,
        max_frames: Optional[int] = None,
        scale: float = 1.0,
        undistort: Optional[bool] = None,
        tolerance: float = 0.02,
        gt_tolerance: float = 0.02,
        camera: Optional[Camera] = None,
        distortion: Optional[Sequence[float]] = None,
        depth_scale: float = DEPTH_SCALE,
        rolling_shutter: Optional[float] = None,
    ) -> None:
        self.path = Path(path)
        if not self.path.is_dir():
            raise DataError(f"{self.path}: sequence folder not found")
        if stride < 1:
            raise DataError(f"stride must be >= 1, got {stride}")
        if not scale > 0:
            raise DataError(f"scale must be > 0, got {scale}")
        self.name = self.path.name
        self.stride, self.max_frames, self.scale = int(stride), max_frames, float(scale)
        self.tolerance, self.gt_tolerance, self.depth_scale = float(tolerance), float(gt_tolerance), depth_scale

        if camera is None:
            camera, fam_dist = calibration(self.name)
            distortion = fam_dist if distortion is None else distortion
        self.native_camera = camera
        self.distortion = np.zeros(5) if distortion is None else np.asarray(distortion, np.float64)
        self.undistort = bool(np.any(self.distortion != 0)) if undistort is None else bool(undistort)

        rgb_all = self._checked_list("rgb.txt")
        if not rgb_all:
            raise DataError(f"{self.path / 'rgb.txt'}: lists no images")
        all_ts = np.array([t for t, _ in rgb_all], np.float64)
        # Frames are played in list order: an unsorted or repeated timestamp would feed the
        # tracker frames out of order (or twice) without anything looking wrong.
        back = np.flatnonzero(np.diff(all_ts) <= 0)
        if back.size:
            j = int(back[0])
            what = "duplicated" if all_ts[j + 1] == all_ts[j] else "unsorted"
            raise DataError(
                f"{self.path / 'rgb.txt'}: timestamps must increase; entry {j + 2} ({rgb_all[j + 1][1].name}, "
                f"t={all_ts[j + 1]:.6f}) follows t={all_ts[j]:.6f} ({what}; {back.size} such entries)"
            )
        # Striding and truncation select from the whole list; association is checked on the
        # whole list too, so that a short prefix without ground truth is not an error.
        keep = np.arange(len(rgb_all))[:: self.stride]
        if max_frames is not None:
            keep = keep[: int(max_frames)]
        self._rgb_ts = all_ts[keep]
        self._rgb_paths = [rgb_all[i][1] for i in keep]

        self._depth_paths: list[Optional[Path]] = [None] * len(keep)
        if (self.path / "depth.txt").is_file():
            depth_list = self._checked_list("depth.txt")
            idx = associate_nearest(all_ts, np.array([t for t, _ in depth_list]), self.tolerance)
            if depth_list and np.all(idx < 0):
                raise DataError(
                    f"{self.path / 'depth.txt'}: no depth image within {self.tolerance} s of any "
                    f"of the {len(rgb_all)} RGB frames (empty association)"
                )
            self._depth_paths = [depth_list[i][1] if i >= 0 else None for i in idx[keep]]

        self.gt_trajectory: Optional[Trajectory] = None
        self._gt_index = np.full(len(keep), -1, np.int64)
        gt_path = self.path / "groundtruth.txt"
        if gt_path.is_file():
            try:
                self.gt_trajectory = read_tum_trajectory(gt_path)
            except TrajectoryError as e:
                raise DataError(str(e)) from None
            gidx = associate_nearest(all_ts, self.gt_trajectory.timestamps, self.gt_tolerance)
            if len(self.gt_trajectory) and np.all(gidx < 0):
                raise DataError(
                    f"{gt_path}: no ground-truth pose within {self.gt_tolerance} s of any of the "
                    f"{len(rgb_all)} RGB frames (empty association; timestamps of another sequence?)"
                )
            self._gt_index = gidx[keep]

        self.rolling_shutter = self._rolling_shutter() if rolling_shutter is None else float(rolling_shutter)

        self._undistorter = Undistorter.create(camera, self.distortion) if self.undistort else None
        w = int(round(camera.width * self.scale))
        h = int(round(camera.height * self.scale))
        self.camera = camera if (w, h) == (camera.width, camera.height) else resized_camera(camera, w, h)
        full_mask = self._undistorter.valid if self._undistorter else np.ones((camera.height, camera.width), bool)
        self._valid_mask = self._resize_mask(full_mask)

    # -- construction helpers ----------------------------------------------------------

    def _rolling_shutter(self) -> float:
        f = self.path / ROLLING_SHUTTER_FILE
        if f.is_file():
            try:
                v = float(f.read_text().split()[0])
            except (ValueError, IndexError):
                raise DataError(f"{f}: expected one number (the RGB readout as a fraction of the frame "
                                "interval)") from None
            if not -1.0 <= v <= 1.0:
                raise DataError(f"{f}: readout {v} outside [-1, 1] frame intervals")
            return v
        try:
            return ROLLING_SHUTTER[sequence_family(self.name)]
        except DataError:
            return 0.0

    def _checked_list(self, fname: str) -> list[tuple[float, Path]]:
        """The list with absolute paths; every named file must exist (checked up front so that
        a broken list fails at open, not hundreds of frames into a run)."""
        lst = read_file_list(self.path / fname)
        out = []
        for ts, fields in lst:
            p = self.path / fields[0]
            if not p.is_file():
                raise DataError(f"{self.path / fname}: names {fields[0]!r} (t={ts:.6f}), which is not there ({p})")
            out.append((ts, p))
        return out

    def _resize_mask(self, mask: np.ndarray) -> np.ndarray:
        if mask.shape == (self.camera.height, self.camera.width):
            return mask
        # A low-res pixel is valid only if all the pixels it averages are.
        area = cv2.resize(mask.astype(np.float32), (self.camera.width, self.camera.height), interpolation=cv2.INTER_AREA)
        return area > 0.999

    # -- access ------------------------------------------------------------------------

    def __len__(self) -> int:
        return len(self._rgb_paths)

    @property
    def timestamps(self) -> np.ndarray:
        """float64 [N] RGB timestamps of the frames."""
        return self._rgb_ts.copy()

    @property
    def valid_mask(self) -> np.ndarray:
        """bool [H, W] undistortion-border mask shared by all frames."""
        return self._valid_mask

    def gt_pose(self, i: int) -> Optional[np.ndarray]:
        j = self._gt_index[i]
        return None if j < 0 else self.gt_trajectory.poses_c2w[j].copy()

    def has_depth(self, i: int) -> bool:
        return self._depth_paths[i] is not None

    def rgb_path(self, i: int) -> Path:
        return self._rgb_paths[i]

    def __getitem__(self, i: int) -> Frame:
        n = len(self)
        if not -n <= i < n:
            raise IndexError(f"frame {i} out of range for {self.name} ({n} frames)")
        i = i % n
        hw = (self.native_camera.height, self.native_camera.width)
        rgb = load_rgb(self._rgb_paths[i], hw)
        depth = None
        if self._depth_paths[i] is not None:
            depth = load_depth(self._depth_paths[i], hw, self.depth_scale)
        if self._undistorter is not None:
            rgb = self._undistorter.rgb(rgb)
            depth = None if depth is None else self._undistorter.depth(depth)
        size = (self.camera.width, self.camera.height)
        if size != (self.native_camera.width, self.native_camera.height):
            rgb = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
            if depth is not None:
                # Centre-aligned nearest: no averaging across depth edges or with holes.
                depth = cv2.resize(depth, size, interpolation=cv2.INTER_NEAREST_EXACT)
        if depth is not None:
            depth = np.where(self._valid_mask, depth, 0.0).astype(np.float32)
        return Frame(
            index=i,
            timestamp=float(self._rgb_ts[i]),
            rgb=rgb,
            depth=depth,
            pose_c2w=self.gt_pose(i),
            valid_mask=self._valid_mask,
            camera=self.camera,
            rgb_path=self._rgb_paths[i],
        )

    def __iter__(self) -> Iterator[Frame]:
        for i in range(len(self)):
            yield self[i]

    def __repr__(self) -> str:
        return f"TumSequence({self.name!r}, frames={len(self)}, camera={self.camera}, undistort={self.undistort})"


# ---------------------------------------------------------------------------------------
# Names and locations


def _seq(fam: int, rest: str) -> tuple[str, str]:
    folder = f"rgbd_dataset_freiburg{fam}_{rest}"
    return folder, f"{TUM_BASE_URL}/freiburg{fam}/{folder}.tgz"


# Short name -> (folder, archive URL on TUM's server).
SEQUENCES: dict[str, tuple[str, str]] = {
    "fr1_xyz": _seq(1, "xyz"),
    "fr1_rpy": _seq(1, "rpy"),
    "fr1_360": _seq(1, "360"),
    "fr1_desk": _seq(1, "desk"),
    "fr1_desk2": _seq(1, "desk2"),
    "fr1_room": _seq(1, "room"),
    "fr1_floor": _seq(1, "floor"),
    "fr1_plant": _seq(1, "plant"),
    "fr1_teddy": _seq(1, "teddy"),
    "fr2_xyz": _seq(2, "xyz"),
    "fr2_rpy": _seq(2, "rpy"),
    "fr2_desk": _seq(2, "desk"),
    "fr2_360_hemisphere": _seq(2, "360_hemisphere"),
    "fr2_large_with_loop": _seq(2, "large_with_loop"),
    "fr2_pioneer_360": _seq(2, "pioneer_360"),
    "fr3_office": _seq(3, "long_office_household"),
    "fr3_long_office_household": _seq(3, "long_office_household"),
    "fr3_teddy": _seq(3, "teddy"),
    "fr3_nstr_tex_near": _seq(3, "nostructure_texture_near_withloop"),
    "fr3_str_tex_far": _seq(3, "structure_texture_far"),
    "fr3_str_tex_near": _seq(3, "structure_texture_near"),
    "fr3_sitting_xyz": _seq(3, "sitting_xyz"),
    "fr3_walking_xyz": _seq(3, "walking_xyz"),
}

REPO_ROOT = Path(__file__).resolve().parents[2]


def shared_dir() -> Path:
    """The shared folder: ``$UDGS_SHARED`` or ``<repo>/../shared``."""
    return Path(os.environ.get("UDGS_SHARED", REPO_ROOT / ".." / "shared"))


def data_search_path(data_dir: Optional[PathLike] = None) -> list[Path]:
    """Where sequences are looked for, in order: ``data_dir`` (``--data``), ``$UDGS_DATA``,
    the repo's ``data/``, then ``<shared>/data/tum``."""
    dirs = []
    if data_dir is not None:
        dirs.append(Path(data_dir))
    if os.environ.get("UDGS_DATA"):
        dirs.append(Path(os.environ["UDGS_DATA"]))
    dirs += [REPO_ROOT / "data", shared_dir() / "data" / "tum"]
    return dirs


def default_download_dir(data_dir: Optional[PathLike] = None) -> Path:
    """Where the downloader puts archives: ``--data``, else ``$UDGS_DATA``, else ``<repo>/data``."""
    if data_dir is not None:
        return Path(data_dir)
    if os.environ.get("UDGS_DATA"):
        return Path(os.environ["UDGS_DATA"])
    return REPO_ROOT / "data"


def folder_name(name: str) -> str:
    """TUM folder name of a short name (``fr1_desk``) or a folder name (returned as is)."""
    return SEQUENCES[name][0] if name in SEQUENCES else Path(name).name


def resolve_sequence(name: PathLike, data_dir: Optional[PathLike] = None) -> Path:
    """The folder of sequence ``name`` (short name, TUM folder name, or a path).

    Raises:
        DataError: not found anywhere on the search path; the message lists where it
            looked and the download command.
    """
    p = Path(name)
    if (p / "rgb.txt").is_file():
        return p
    folder = folder_name(str(name))
    searched = data_search_path(data_dir)
    for d in searched:
        if (d / folder / "rgb.txt").is_file():
            return d / folder
    short = next((k for k, (f, _) in SEQUENCES.items() if f == folder), None)
    hint = (
        f"download it with: python -m experiments.download --seq {short} [--data DIR]"
        if short
        else f"unknown short name; known: {', '.join(sorted(SEQUENCES))}"
    )
    raise DataError(
        f"sequence {str(name)!r} (folder {folder}) not found in: "
        + ", ".join(str(d) for d in searched)
        + f"; {hint}"
    )


def open_sequence(name: PathLike, data_dir: Optional[PathLike] = None, **kwargs) -> TumSequence:
    """``TumSequence(resolve_sequence(name, data_dir), **kwargs)``."""
    return TumSequence(resolve_sequence(name, data_dir), **kwargs)
