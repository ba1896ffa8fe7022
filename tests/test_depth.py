"""Depth sources: UniDepth ONNX contract on small test-built models, FastDepth, cache."""
from pathlib import Path

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper

from udgs_jax.data.tum import DataError, Frame
from udgs_jax.depth import (
    CachedDepth,
    DepthPrediction,
    DepthSource,
    FastDepth,
    Letterbox,
    SensorDepth,
    UniDepthONNX,
    file_sha256,
    make_depth_source,
    unidepth_rays,
)
from udgs_jax.geometry import Camera

NET_H, NET_W = 42, 56  # multiples of 14, like the real exports (e.g. 462 x 616)
FASTDEPTH_SHA = "87359e7b78e2a1cd89501bf13777fd9f72d04581a6847decb8dedfa75d10a5b8"


def _c(name, value):
    return helper.make_node("Constant", [], [name], value=helper.make_tensor(name + "_t", TensorProto.FLOAT, np.shape(value), np.ravel(value).tolist()))


def _ci(name, value):
    return helper.make_node("Constant", [], [name], value=helper.make_tensor(name + "_t", TensorProto.INT64, [len(value)], list(value)))


def _slice(inp, out, start, end, axis=1):
    return [
        _ci(out + "_s", [start]),
        _ci(out + "_e", [end]),
        _ci(out + "_a", [axis]),
        helper.make_node("Slice", [inp, out + "_s", out + "_e", out + "_a"], [out]),
    ]


def _save(tmp_path, name, nodes, inputs, outputs):
    g = helper.make_graph(nodes, name, inputs, outputs)
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 14)])
    m.ir_version = 8
    onnx.checker.check_model(m)
    p = tmp_path / f"{name}.onnx"
    onnx.save(m, p)
    return p


def _vi(name, shape):
    return helper.make_tensor_value_info(name, TensorProto.FLOAT, shape)


def unidepth_v2_model(tmp_path, with_rays=True, nan=False):
    """V2 contract. With rays: depth = 1 / ray_z (= |K^-1 [u+.5, v+.5, 1]|), which exposes the
    intrinsics the wrapper computed; confidence = normalised red channel; intrinsics const."""
    ins = [_vi("rgbs", [1, 3, NET_H, NET_W])]
    nodes = []
    if with_rays:
        ins.append(_vi("rays", [1, 3, NET_H, NET_W]))
        nodes += _slice("rays", "rz", 2, 3) + _slice("rays", "rxy", 0, 2)
        nodes.append(helper.make_node("Reciprocal", ["rz"], ["depth"]))
    else:
        nodes += _slice("rgbs", "g", 1, 2) + [_c("zero", [0.0]), _c("two", [2.0])]
        nodes += [helper.make_node("Mul", ["g", "zero"], ["g0"]), helper.make_node("Add", ["g0", "two"], ["depth"])]
        nodes += _slice("rgbs", "rxy", 0, 2)
    if nan:
        nodes += [_c("m1", [-1.0]), helper.make_node("Mul", ["depth", "m1"], ["neg"]), helper.make_node("Log", ["neg"], ["depth_out"])]
    else:
        nodes.append(helper.make_node("Identity", ["depth"], ["depth_out"]))
    nodes.append(helper.make_node("Concat", ["rxy", "depth_out"], ["pts_3d"], axis=1))
    nodes += _slice("rgbs", "confidence", 0, 1)
    nodes.append(_c("intrinsics", np.eye(3)[None]))
    outs = [_vi("pts_3d", [1, 3, NET_H, NET_W]), _vi("confidence", [1, 1, NET_H, NET_W]), _vi("intrinsics", [1, 3, 3])]
    return _save(tmp_path, f"unidepth_v2_{'rays' if with_rays else 'norays'}{'_nan' if nan else ''}", nodes, ins, outs)


def unidepth_2024_model(tmp_path):
    """2024 contract: image, K -> depth = K[0,0] / 10 everywhere (exposes the rescaled fx)."""
    ins = [_vi("image", [1, 3, NET_H, NET_W]), _vi("K", [1, 3, 3])]
    nodes = _slice("image", "r", 0, 1)
    nodes += [_ci("kshape", [9])]
    nodes += [helper.make_node("Reshape", ["K", "kshape"], ["kflat"])] + _slice("kflat", "fx", 0, 1, axis=0)
    nodes += [_c("zero", [0.0]), _c("tenth", [0.1])]
    nodes += [
        helper.make_node("Mul", ["r", "zero"], ["r0"]),
        helper.make_node("Mul", ["fx", "tenth"], ["fx10"]),
        helper.make_node("Add", ["r0", "fx10"], ["depth"]),
        helper.make_node("Identity", ["r"], ["confidence"]),
        helper.make_node("Identity", ["K"], ["out_K"]),
    ]
    outs = [_vi("depth", [1, 1, NET_H, NET_W]), _vi("confidence", [1, 1, NET_H, NET_W]), _vi("out_K", [1, 3, 3])]
    return _save(tmp_path, "unidepth_2024", nodes, ins, outs)


def wrong_model(tmp_path):
    nodes = [helper.make_node("Identity", ["x"], ["y"])]
    return _save(tmp_path, "wrong", nodes, [_vi("x", [1, 3, NET_H, NET_W])], [_vi("y", [1, 3, NET_H, NET_W])])


def _expected_unit_ray_depth(cam: Camera, net_w: int, net_h: int) -> np.ndarray:
    """1/ray_z at frame pixels, through the letterbox mapping x_net = s x + 0.5 s - 0.5 + pad."""
    lb = Letterbox(cam.width, cam.height, net_w, net_h)
    s = lb.inner[0] / cam.width
    u, v = np.meshgrid(np.arange(cam.width), np.arange(cam.height))
    x = (u - cam.cx) / cam.fx + 0.5 / (s * cam.fx)
    y = (v - cam.cy) / cam.fy + 0.5 / (s * cam.fy)
    return np.sqrt(x * x + y * y + 1.0)


@pytest.mark.parametrize("size", [(64, 48), (80, 40), (112, 84)])
def test_unidepth_v2_rays_geometry(tmp_path, size):
    w, h = size
    cam = Camera(0.6 * w, 0.62 * w, w / 2 - 1.3, h / 2 + 0.7, w, h)  # wide field of view
    src = UniDepthONNX(unidepth_v2_model(tmp_path))
    assert src.layout == "v2" and src.use_camera and src.net_hw == (NET_H, NET_W)
    rgb = np.full((h, w, 3), [200, 100, 50], np.uint8)
    pred = src.predict(rgb, cam)
    assert pred.depth.shape == (h, w) and pred.depth.dtype == np.float32
    exp = _expected_unit_ray_depth(cam, NET_W, NET_H)
    inner = (slice(2, -2), slice(2, -2))  # bilinear resize clamps at the very border
    assert np.max(np.abs(pred.depth[inner] / exp[inner] - 1)) < 3e-3
    # a 1-pixel error in the principal point would be visible
    bad = Camera(cam.fx, cam.fy, cam.cx + 1.0, cam.cy, w, h)
    assert np.max(np.abs(pred.depth[inner] / _expected_unit_ray_depth(bad, NET_W, NET_H)[inner] - 1)) > 3e-3
    # confidence = ImageNet-normalised red channel, passed through
    assert pred.confidence.shape == (h, w)
    assert np.allclose(pred.confidence, (200 / 255 - 0.485) / 0.229, atol=1e-5)


def test_unidepth_inputs_normalisation_padding_rays(tmp_path):
    src = UniDepthONNX(unidepth_v2_model(tmp_path))
    cam = Camera(50.0, 50.0, 39.5, 19.5, 80, 40)
    rgb = np.zeros((40, 80, 3), np.uint8)
    rgb[..., 1] = 255
    feed, lb = src.inputs(rgb, cam)
    x = feed["rgbs"]
    assert x.shape == (1, 3, NET_H, NET_W) and x.dtype == np.float32
    py = lb.pad[1]
    assert py > 0 and lb.pad[0] == 0
    assert np.allclose(x[0, 1, py + 2, 5], (1 - 0.456) / 0.224, atol=1e-5)
    assert np.allclose(x[0, 0, py + 2, 5], (0 - 0.485) / 0.229, atol=1e-5)
    assert np.all(x[0, :, : py - 1] == 0)  # padding = ImageNet mean
    rays = feed["rays"][0]
    assert np.allclose(np.linalg.norm(rays, axis=0), 1.0, atol=1e-6)
    assert np.allclose(rays, unidepth_rays(lb.camera(cam)))


def test_unidepth_v2_without_rays_and_2024(tmp_path):
    cam = Camera(60.0, 60.0, 31.5, 23.5, 64, 48)
    rgb = np.random.default_rng(0).integers(0, 255, (48, 64, 3), dtype=np.uint8)
    p = UniDepthONNX(unidepth_v2_model(tmp_path, with_rays=False))
    assert not p.use_camera
    assert np.allclose(p.predict(rgb, cam).depth, 2.0)
    old = UniDepthONNX(unidepth_2024_model(tmp_path))
    assert old.layout == "2024"
    # fx at network resolution = 60 * 56 / 64 = 52.5 -> depth 5.25
    assert np.allclose(old.predict(rgb, cam).depth, 5.25, atol=1e-5)


def test_unidepth_wrong_contract_lists_expected_and_found(tmp_path):
    p = wrong_model(tmp_path)
    with pytest.raises(DataError) as e:
        UniDepthONNX(p)
    msg = str(e.value)
    assert str(p) in msg and "rgbs" in msg and "pts_3d" in msg and "found inputs [x[1, 3, 42, 56]" in msg


def test_unidepth_nan_output_is_an_error(tmp_path):
    src = UniDepthONNX(unidepth_v2_model(tmp_path, nan=True))
    with pytest.raises(DataError, match=r"unidepth_v2_rays_nan\.onnx.*NaN"):
        src.predict(np.zeros((48, 64, 3), np.uint8), Camera(60, 60, 32, 24, 64, 48))


def test_make_depth_source_parsing(tmp_path):
    assert isinstance(make_depth_source("sensor"), SensorDepth)
    u = make_depth_source(f"unidepth:{unidepth_v2_model(tmp_path)}")
    assert isinstance(u, UniDepthONNX) and u.key.startswith("unidepth-" + file_sha256(u.path)[:16])
    with pytest.raises(ValueError, match="unidepth needs"):
        make_depth_source("unidepth")
    with pytest.raises(ValueError, match="known: sensor"):
        make_depth_source("midas")
    with pytest.raises(DataError, match="not found"):
        make_depth_source(f"unidepth:{tmp_path / 'absent.onnx'}")
    # sessions are created once per model file
    assert make_depth_source(f"unidepth:{u.path}").session is u.session


def _frame(rgb, depth=None, ts=1.0, mask=None):
    h, w = rgb.shape[:2]
    return Frame(0, ts, rgb, depth, None, np.ones((h, w), bool) if mask is None else mask, Camera(50, 50, w / 2, h / 2, w, h), Path(f"rgb/{ts}.png"))


class _Counting(DepthSource):
    name, key = "counting", "counting-v1"

    def __init__(self, value=1.5):
        self.calls, self.value = 0, value

    def predict(self, rgb, camera):
        self.calls += 1
        return DepthPrediction(np.full(rgb.shape[:2], self.value, np.float32), None)


def test_cache_hits_misses_and_corruption(tmp_path):
    src = _Counting()
    c = CachedDepth(src, tmp_path / "cache", "seqA")
    f = _frame(np.zeros((8, 10, 3), np.uint8))
    a = c.predict_frame(f)
    b = c.predict_frame(f)
    assert src.calls == 1 and c.hits == 1 and np.array_equal(a.depth, b.depth)
    # different content (e.g. undistorted or rescaled) misses
    c.predict_frame(_frame(np.ones((8, 10, 3), np.uint8)))
    assert src.calls == 2
    # another sequence key does not share entries
    CachedDepth(src, tmp_path / "cache", "seqB").predict_frame(f)
    assert src.calls == 3
    entry = next((tmp_path / "cache" / "seqA" / "counting-v1").glob("1.000000_10x8_*.npz"))
    entry.write_bytes(b"junk")
    with pytest.warns(UserWarning, match="unreadable"):
        c.predict_frame(f)
    assert src.calls == 4


def test_predict_frame_nan_names_file_and_border_masked():
    src = _Counting(np.nan)
    with pytest.raises(DataError, match=r"rgb/1\.0\.png.*non-finite"):
        src.predict_frame(_frame(np.zeros((8, 10, 3), np.uint8)))
    mask = np.ones((8, 10), bool)
    mask[0] = False
    d = _Counting(2.0).predict_frame(_frame(np.zeros((8, 10, 3), np.uint8), mask=mask)).depth
    assert np.all(d[0] == 0) and np.all(d[1:] == 2.0)


def test_sensor_depth():
    dep = np.full((8, 10), 1.25, np.float32)
    assert np.array_equal(SensorDepth().predict_frame(_frame(np.zeros((8, 10, 3), np.uint8), dep)).depth, dep)
    with pytest.raises(DataError, match="no sensor depth"):
        SensorDepth().predict_frame(_frame(np.zeros((8, 10, 3), np.uint8)))


@pytest.fixture(scope="module")
def fastdepth_path(shared_dir):
    p = shared_dir / "models" / "fastdepth_nyu_224.onnx"
    if not p.is_file():
        pytest.skip(f"FastDepth model not at {p}")
    return p


def test_fastdepth_real_frame(fastdepth_path, shared_dir):
    from udgs_jax.data import TumSequence

    assert file_sha256(fastdepth_path) == FASTDEPTH_SHA
    seq = TumSequence(shared_dir / "data" / "tum" / "rgbd_dataset_freiburg3_teddy", stride=50, max_frames=2)
    f = seq[1]
    nyu = FastDepth(fastdepth_path, framing="nyu").predict_frame(f)
    full = FastDepth(fastdepth_path, framing="full").predict_frame(f)
    for p in (nyu, full):
        assert p.depth.shape == (480, 640) and p.depth.dtype == np.float32 and p.confidence is None
    x0, y0, x1, y1 = FastDepth(fastdepth_path, framing="nyu").crop_box(640, 480)
    assert (x1 - x0, y1 - y0) == (584, 438)
    assert np.all(nyu.depth[:, :x0] == 0) and np.all(nyu.depth[y0:y1, x0:x1] > 0)
    assert np.all(full.depth > 0)
    # metric and in the right range against the sensor (indoor scene, 0.5 - 5 m)
    m = (f.depth > 0) & (nyu.depth > 0)
    ratio = np.median(f.depth[m] / nyu.depth[m])
    assert 0.4 < ratio < 2.5
    assert make_depth_source("fastdepth").key.startswith("fastdepth-" + FASTDEPTH_SHA[:16])


def test_fastdepth_rejects_other_models(tmp_path):
    with pytest.raises(DataError, match=r"not a FastDepth model.*found inputs \[x"):
        FastDepth(wrong_model(tmp_path))
