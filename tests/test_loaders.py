"""Loaders: each input format is written here from a synthetic capture (the inverse of the loader,
following the format's documented conventions), converted back, and compared with the original:
images (codec tolerance), depth (mm), intrinsics and poses (1e-6)."""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from scipy.spatial.transform import Rotation

from video2sim.capture import load_transforms, write_depth_png
from video2sim.errors import UserError
from video2sim.geometry import GL_TO_CV
from video2sim.loaders import detect_kind, open_capture
from video2sim.loaders._common import ARKIT_WORLD_TO_ZUP

N, W, H = 6, 128, 96
ZUP_TO_ARKIT = np.linalg.inv(ARKIT_WORLD_TO_ZUP)


@pytest.fixture(scope="module")
def src(synth_capture):
    return load_transforms(synth_capture("cabinet", seed=0, frames=N, width=W, height=H, depth="sensor"))


@pytest.fixture(scope="module")
def src_exact(synth_capture):
    return load_transforms(synth_capture("cabinet", seed=1, frames=N, width=W, height=H, depth="exact"))


def _depth_mm(cap, i) -> np.ndarray:
    return np.asarray(Image.open(cap.depth_paths[i])).astype(np.uint16)


def _up2(img: np.ndarray) -> np.ndarray:
    return img.repeat(2, axis=0).repeat(2, axis=1)


def _check_roundtrip(out, src, img_mean_tol, img_p99_tol, depth_mask=None, depth_tol_m=0.0005):
    assert out.num_frames == src.num_frames and (out.width, out.height) == (W, H)
    for i in range(src.num_frames):
        np.testing.assert_allclose(out.K_of(i), src.K, atol=1e-6)
        np.testing.assert_allclose(out.c2w_gl[i], src.c2w_gl[i], atol=1e-6)
        diff = np.abs(out.image(i).astype(float) - src.image(i).astype(float))
        assert diff.mean() <= img_mean_tol and np.percentile(diff, 99) <= img_p99_tol, (diff.mean(), np.percentile(diff, 99))
        want = src.depth(i)
        if depth_mask is not None:
            want = np.where(depth_mask, 0.0, want)
        np.testing.assert_allclose(out.depth(i), want, atol=depth_tol_m)
    np.testing.assert_allclose(out.c2w_cv, src.c2w_cv, atol=1e-6)


# ------------------------------------------------------------------------------- transforms


def test_transforms_native_per_frame_intrinsics_and_npy_depth(src, tmp_path):
    root = tmp_path / "cap"
    (root / "images").mkdir(parents=True)
    frames = []
    for i in range(N):
        Image.fromarray(src.image(i)).save(root / "images" / f"{i}.png")
        d = src.depth(i).astype(np.float32)
        d[0, :5] = np.nan  # NaN depth -> invalid (0)
        np.save(root / "images" / f"{i}.npy", d)
        frames.append({"file_path": f"images/{i}.png", "depth_file_path": f"images/{i}.npy",
                       "transform_matrix": src.c2w_gl[i].tolist(), "fl_x": 100.0 + i, "cx": 64.5})
    meta = {"fl_x": 90.0, "fl_y": 91.0, "cx": 64.0, "cy": 48.0, "w": W, "h": H, "frames": frames}
    (root / "transforms.json").write_text(json.dumps(meta))
    assert detect_kind(root) == "transforms"
    cap = open_capture(root, tmp_path / "work")
    for i in range(N):
        np.testing.assert_allclose(cap.K_of(i), [[100.0 + i, 0, 64.5], [0, 91.0, 48.0], [0, 0, 1]])
        d = cap.depth(i)
        assert np.all(d[0, :5] == 0)
        np.testing.assert_allclose(d[1:], src.depth(i)[1:], atol=1e-6)
    np.testing.assert_allclose(cap.c2w_cv, src.c2w_gl @ GL_TO_CV, atol=1e-12)
    assert not (tmp_path / "work").exists()  # read in place, nothing converted


def test_transforms_depth_size_mismatch_is_user_error(src, tmp_path):
    root = tmp_path / "cap"
    root.mkdir()
    Image.fromarray(src.image(0)).save(root / "f.png")
    write_depth_png(root / "d.png", np.ones((H // 2, W // 2)))
    meta = {"fl_x": 90.0, "fl_y": 90.0, "cx": 64.0, "cy": 48.0, "w": W, "h": H,
            "frames": [{"file_path": "f.png", "depth_file_path": "d.png"}]}
    (root / "transforms.json").write_text(json.dumps(meta))
    with pytest.raises(UserError, match="resample depth"):
        open_capture(root)


# ------------------------------------------------------------------------------------ Stray


def _write_stray(src, root: Path, conf_hole=True, per_frame_K=False, depth_shape=None):
    import imageio.v2 as iio

    (root / "depth").mkdir(parents=True)
    (root / "confidence").mkdir()
    K2 = src.K.copy()
    K2[:2] *= 2.0  # RGB at twice the depth resolution
    np.savetxt(root / "camera_matrix.csv", K2, delimiter=", ", fmt="%.10f")
    writer = iio.get_writer(str(root / "rgb.mp4"), fps=10, codec="libx264", quality=None, pixelformat="yuv444p",
                            output_params=["-crf", "0", "-preset", "ultrafast"], macro_block_size=16)
    header = "timestamp, frame, x, y, z, qx, qy, qz, qw" + (", fx, fy, cx, cy" if per_frame_K else "")
    lines = [header]
    for i in range(src.num_frames):
        writer.append_data(_up2(src.image(i)))
        d = _depth_mm(src, i)
        if depth_shape is not None:
            d = np.zeros(depth_shape, np.uint16)
        Image.fromarray(d).save(root / "depth" / f"{i:06d}.png")
        conf = np.full(d.shape, 2, np.uint8)
        if conf_hole:
            conf[10:20, 30:40] = 0
        Image.fromarray(conf).save(root / "confidence" / f"{i:06d}.png")
        c2w_cv = ZUP_TO_ARKIT @ src.c2w_gl[i] @ GL_TO_CV  # Stray: OpenCV camera axes, ARKit world
        q = Rotation.from_matrix(c2w_cv[:3, :3]).as_quat()
        x, y, z = c2w_cv[:3, 3]
        vals = [x, y, z, *q] + ([K2[0, 0], K2[1, 1], K2[0, 2], K2[1, 2]] if per_frame_K else [])
        row = f"{i / 60:.6f}, {i:06d}, " + ", ".join(repr(float(v)) for v in vals)
        lines.append(row)
    writer.close()
    (root / "odometry.csv").write_text("\n".join(lines) + "\n")
    return root


@pytest.mark.parametrize("per_frame_K", [False, True])
def test_stray_roundtrip(src, tmp_path, per_frame_K):
    root = _write_stray(src, tmp_path / "stray", per_frame_K=per_frame_K)
    assert detect_kind(root) == "stray"
    cap = open_capture(root, tmp_path / "work")
    hole = np.zeros((H, W), bool)
    hole[10:20, 30:40] = True  # confidence 0 < min_confidence 1 -> invalid
    _check_roundtrip(cap, src, img_mean_tol=1.5, img_p99_tol=6, depth_mask=hole, depth_tol_m=1e-9)
    conf = np.asarray(Image.open(cap.root / cap.meta["frames"][0]["confidence_file_path"]))
    assert conf[15, 35] == 0 and conf[50, 50] == 2
    # cached: a second open does not convert again
    mtime = (cap.root / "transforms.json").stat().st_mtime_ns
    cap2 = open_capture(root, tmp_path / "work")
    assert cap2.root == cap.root and (cap2.root / "transforms.json").stat().st_mtime_ns == mtime


def test_stray_depth_rgb_aspect_mismatch(src, tmp_path):
    root = _write_stray(src, tmp_path / "stray", depth_shape=(96, 96))
    with pytest.raises(UserError, match="aspect"):
        open_capture(root, tmp_path / "work")
    # a failed conversion leaves no capture and no temporary folder behind
    assert not (tmp_path / "work").exists() or list((tmp_path / "work").iterdir()) == []


def test_stray_unreadable_depth_frame(src, tmp_path):
    root = _write_stray(src, tmp_path / "stray")
    (root / "depth" / "000003.png").write_bytes(b"not a png")
    with pytest.raises(UserError, match="000003.png"):
        open_capture(root, tmp_path / "work")
    assert list((tmp_path / "work").iterdir()) == []


# --------------------------------------------------------------------------------- Record3D


def _write_r3d(src, path: Path, nan_block=True, per_frame=False):
    import liblzfse

    K2 = src.K.copy()
    K2[:2] *= 2.0
    poses = []
    with zipfile.ZipFile(path, "w") as zf:
        for i in range(src.num_frames):
            buf = io.BytesIO()
            Image.fromarray(_up2(src.image(i))).save(buf, format="JPEG", quality=98, subsampling=0)
            zf.writestr(f"rgbd/{i}.jpg", buf.getvalue())
            d = src.depth(i).astype(np.float32)
            if nan_block:
                d[40:50, 60:70] = np.nan
            zf.writestr(f"rgbd/{i}.depth", liblzfse.compress(d.tobytes()))
            zf.writestr(f"rgbd/{i}.conf", liblzfse.compress(np.full((H, W), 2, np.uint8).tobytes()))
            c2w = ZUP_TO_ARKIT @ src.c2w_gl[i]  # Record3D: OpenGL camera axes, ARKit world
            q = Rotation.from_matrix(c2w[:3, :3]).as_quat()
            poses.append([*q.tolist(), *c2w[:3, 3].tolist()])
        meta = {"K": K2.T.flatten().tolist(), "w": 2 * W, "h": 2 * H, "dw": W, "dh": H, "fps": 30, "poses": poses,
                "initPose": [0, 0, 0, 1, 0, 0, 0]}
        if per_frame:
            meta["perFrameIntrinsicCoeffs"] = [[K2[0, 0], K2[1, 1], K2[0, 2], K2[1, 2]]] * src.num_frames
        zf.writestr("metadata", json.dumps(meta))
    return path


@pytest.mark.parametrize("per_frame", [False, True])
def test_record3d_roundtrip_nan_depth_is_invalid(src, tmp_path, per_frame):
    path = _write_r3d(src, tmp_path / "scan.r3d", per_frame=per_frame)
    assert detect_kind(path) == "record3d"
    cap = open_capture(path, tmp_path / "work")
    nan = np.zeros((H, W), bool)
    nan[40:50, 60:70] = True
    _check_roundtrip(cap, src, img_mean_tol=2.0, img_p99_tol=10, depth_mask=nan, depth_tol_m=0.0005)


def test_record3d_bad_inputs(src, tmp_path):
    (tmp_path / "junk.r3d").write_bytes(b"PK not a zip")
    with pytest.raises(UserError, match="not a Record3D"):
        open_capture(tmp_path / "junk.r3d", tmp_path / "work")
    path = tmp_path / "short.r3d"
    with zipfile.ZipFile(path, "w") as zf:
        import liblzfse

        zf.writestr("metadata", json.dumps({"K": [1, 0, 0, 0, 1, 0, 0, 0, 1], "w": 4, "h": 3, "dw": 4, "dh": 3,
                                            "poses": [[0, 0, 0, 1, 0, 0, 0]]}))
        buf = io.BytesIO()
        Image.fromarray(np.zeros((3, 4, 3), np.uint8)).save(buf, format="PNG")
        zf.writestr("rgbd/0.png", buf.getvalue())
        zf.writestr("rgbd/0.depth", liblzfse.compress(np.zeros(5, np.float32).tobytes()))
    with pytest.raises(UserError, match="holds 5 values"):
        open_capture(path, tmp_path / "work")


# ---------------------------------------------------------------------------------- Polycam


def _write_polycam(src, root: Path, corrected=True):
    kf = root / "keyframes"
    img_dir = kf / ("corrected_images" if corrected else "images")
    cam_dir = kf / ("corrected_cameras" if corrected else "cameras")
    for d in (img_dir, cam_dir, kf / "depth", kf / "confidence"):
        d.mkdir(parents=True)
    stems = [str(7 + 3 * i) for i in range(src.num_frames)]  # 7, 10, 13, ...: numeric, not string, order
    for i, stem in enumerate(stems):
        Image.fromarray(_up2(src.image(i))).save(img_dir / f"{stem}.jpg", quality=98, subsampling=0)
        Image.fromarray(_depth_mm(src, i)).save(kf / "depth" / f"{stem}.png")
        Image.fromarray(np.full((H, W), 255, np.uint8)).save(kf / "confidence" / f"{stem}.png")
        c2w = ZUP_TO_ARKIT @ src.c2w_gl[i]  # Polycam: OpenGL camera axes, ARKit world (nerfstudio polycam_utils)
        cam = {"fx": 2 * src.K[0, 0], "fy": 2 * src.K[1, 1], "cx": 2 * src.K[0, 2], "cy": 2 * src.K[1, 2],
               "width": 2 * W, "height": 2 * H, "blur_score": 100.0}
        cam.update({f"t_{r}{c}": float(c2w[r, c]) for r in range(3) for c in range(4)})
        (cam_dir / f"{stem}.json").write_text(json.dumps(cam))
    return root, stems


@pytest.mark.parametrize("corrected", [True, False])
def test_polycam_roundtrip(src, tmp_path, corrected):
    root, _ = _write_polycam(src, tmp_path / "poly", corrected)
    assert detect_kind(root) == "polycam"
    cap = open_capture(root, tmp_path / "work")
    _check_roundtrip(cap, src, img_mean_tol=2.0, img_p99_tol=10, depth_tol_m=1e-9)


def test_polycam_unreadable_frame(src, tmp_path):
    root, stems = _write_polycam(src, tmp_path / "poly")
    (root / "keyframes" / "corrected_images" / f"{stems[2]}.jpg").write_bytes(b"\xff\xd8 broken")
    with pytest.raises(UserError, match=f"cannot read image .*{stems[2]}.jpg"):
        open_capture(root, tmp_path / "work")
    assert list((tmp_path / "work").iterdir()) == []


def test_empty_folder_and_unknown_file(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(UserError, match="not a recognised capture"):
        open_capture(tmp_path / "empty", tmp_path / "work")
    (tmp_path / "notes.txt").write_text("hi")
    with pytest.raises(UserError, match="not a supported input"):
        open_capture(tmp_path / "notes.txt", tmp_path / "work")
    with pytest.raises(UserError, match="does not exist"):
        open_capture(tmp_path / "nope", tmp_path / "work")


# ------------------------------------------------------------------------- video + ONNX depth


def _onnx_conv_model(path: Path, weight_b: float, bias: float) -> Path:
    """Tiny Depth-Anything-style model: output [B, H, W] = weight_b * x[:, 2] + bias (x normalised)."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    Wt = np.zeros((1, 3, 1, 1), np.float32)
    Wt[0, 2, 0, 0] = weight_b
    nodes = [helper.make_node("Conv", ["pixel_values", "w", "b"], ["d4"]),
             helper.make_node("Squeeze", ["d4", "axes"], ["predicted_depth"])]
    graph = helper.make_graph(
        nodes, "tiny_depth",
        [helper.make_tensor_value_info("pixel_values", TensorProto.FLOAT, ["batch", 3, "height", "width"])],
        [helper.make_tensor_value_info("predicted_depth", TensorProto.FLOAT, ["batch", "height", "width"])],
        [numpy_helper.from_array(Wt, "w"), numpy_helper.from_array(np.array([bias], np.float32), "b"),
         numpy_helper.from_array(np.array([1], np.int64), "axes")])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def _encode_in_blue(src, folder: Path, values: list[np.ndarray]) -> Path:
    """Frames = the synthetic RGB with the blue channel replaced by an 8-bit code of ``values``."""
    folder.mkdir(parents=True)
    for i in range(src.num_frames):
        img = src.image(i).copy()
        img[..., 2] = np.clip(np.round(values[i]), 0, 255).astype(np.uint8)
        Image.fromarray(img).save(folder / f"frame_{i:03d}.png")
    return folder


def _depth_err(est: np.ndarray, gt: np.ndarray) -> np.ndarray:
    ok = (gt > 0) & (est > 0)
    return np.abs(est[ok] - gt[ok]) / gt[ok]


def test_video_depth_model_aligned_to_sensor_anchors(src_exact, tmp_path):
    """Per-frame disparity with a different unknown scale/shift per frame; sensor anchors (noisy, half
    resolution) fix it: the aligned depth matches the exact depth."""
    from video2sim.synth.degrade import sensor_depth

    rng = np.random.default_rng(0)
    gt = [src_exact.depth(i) for i in range(N)]
    codes = []
    for i in range(N):
        disp = np.where(gt[i] > 0, 1.0 / np.maximum(gt[i], 1e-6), 0.0)
        a, c = rng.uniform(60, 90), rng.uniform(5, 30)  # per-frame affine distortion of the disparity
        codes.append(a * disp + c)
    frames = _encode_in_blue(src_exact, tmp_path / "frames", codes)
    anchors = tmp_path / "sensor"
    anchors.mkdir()
    for i in range(N):
        z = sensor_depth(gt[i].astype(np.float32), rng)[::2, ::2]
        write_depth_png(anchors / f"{i:05d}.png", z)
    model = _onnx_conv_model(tmp_path / "tiny.onnx", 1.0, 0.0)
    f = src_exact.K[0, 0]
    cap = open_capture(frames, tmp_path / "work", intrinsics=f"{f},{f},{W / 2},{H / 2}", depth_model=str(model),
                       input_size=98, sensor_depth=str(anchors))
    assert detect_kind(frames) == "image_folder"
    for i in range(N):
        err = _depth_err(cap.depth(i), gt[i])
        assert np.median(err) < 0.01 and np.percentile(err, 90) < 0.03, (i, np.median(err), np.percentile(err, 90))
    from video2sim.poses import pose_errors

    # poses by ICP on the aligned depth (the anchors are half resolution): 6 frames are 12-24 cm apart, the
    # door moves unmasked and the disparity is an 8-bit code (also seen as colour by coloured ICP), so this is
    # looser than tests/test_poses.py: measured 0.64 deg / 1.6 cm worst frame
    rot, tr = pose_errors(cap.c2w_cv, src_exact.c2w_cv)
    assert rot.max() < 1.0 and tr.max() < 0.025, (rot, tr)


def test_video_metric_model_without_anchors(src_exact, tmp_path):
    """A metric model (output = depth in metres) and no sensor depth: frame 0 keeps the model's scale,
    later frames are aligned to SIFT+PnP anchors; depth stays metric and poses match."""
    gt = [src_exact.depth(i) for i in range(N)]
    frames = _encode_in_blue(src_exact, tmp_path / "frames", [g / 4.0 * 255 for g in gt])
    # blue/255 = 0.225 x + 0.406 and depth = 4 * blue/255  =>  depth = 0.9 x + 1.624
    model = _onnx_conv_model(tmp_path / "metric.onnx", 0.9, 1.624)
    cap = open_capture(frames, tmp_path / "work", fov=float(np.degrees(2 * np.arctan(W / 2 / src_exact.K[0, 0]))),
                       depth_model=str(model), depth_kind="metric", input_size=98)
    np.testing.assert_allclose(cap.K, src_exact.K, atol=1e-6)
    for i in range(N):
        err = _depth_err(cap.depth(i), gt[i])
        assert np.median(err) < 0.02, (i, np.median(err))
    from video2sim.poses import pose_errors

    # RGB-only SIFT+PnP at 128x96 over 6 frames 12-24 cm apart with the door moving unmasked: measured
    # 0.9 deg / 3.0 cm worst frame (frame 3); the bound leaves margin, see tests/test_poses.py for masked runs
    rot, tr = pose_errors(cap.c2w_cv, src_exact.c2w_cv)
    assert rot.max() < 1.5 and tr.max() < 0.045, (rot, tr)


def test_video_relative_disparity_sfm_anchors(src_exact, tmp_path):
    """Relative disparity, no sensor depth: two-view SfM + PnP anchors; depth is right up to one global
    scale (reported as metric_scale false)."""
    rng = np.random.default_rng(3)
    gt = [src_exact.depth(i) for i in range(N)]
    codes = [rng.uniform(60, 90) * np.where(g > 0, 1.0 / np.maximum(g, 1e-6), 0.0) + rng.uniform(5, 30) for g in gt]
    frames = _encode_in_blue(src_exact, tmp_path / "frames", codes)
    model = _onnx_conv_model(tmp_path / "tiny.onnx", 1.0, 0.0)
    f = src_exact.K[0, 0]
    cap = open_capture(frames, tmp_path / "work", intrinsics=f"{f},{f},{W / 2},{H / 2}", depth_model=str(model),
                       input_size=98)
    assert cap.meta["metric_scale"] is False
    ratios = np.concatenate([gt[i][(gt[i] > 0) & (cap.depth(i) > 0)] / cap.depth(i)[(gt[i] > 0) & (cap.depth(i) > 0)]
                             for i in range(N)])
    g = np.median(ratios)
    for i in range(N):
        err = _depth_err(g * cap.depth(i), gt[i])
        assert np.median(err) < 0.03, (i, np.median(err))
    from video2sim.poses import pose_errors

    # weak spot (reported): the scale-free chain drifts, measured 2.1 deg at frame 5 of 6
    rot, _ = pose_errors(cap.c2w_cv, src_exact.c2w_cv)
    assert rot.max() < 3.0, rot


def test_video_file_needs_intrinsics_and_depth(src, tmp_path):
    import imageio.v2 as iio

    path = tmp_path / "clip.mp4"
    with iio.get_writer(str(path), fps=10, codec="libx264", macro_block_size=16) as wr:
        for i in range(3):
            wr.append_data(src.image(i))
    assert detect_kind(path) == "video"
    with pytest.raises(UserError, match="--intrinsics fx,fy,cx,cy or --fov"):
        open_capture(path, tmp_path / "work")
    with pytest.raises(UserError, match="--depth-model"):
        open_capture(path, tmp_path / "work", fov=60.0)
    with pytest.raises(UserError, match="does not exist"):
        open_capture(path, tmp_path / "work", fov=60.0, depth_model=str(tmp_path / "missing.onnx"))
    with pytest.raises(UserError, match="do not apply"):
        open_capture(path, tmp_path / "work", fov=60.0, min_confidence=2)
    assert not (tmp_path / "work").exists() or list((tmp_path / "work").iterdir()) == []
