"""Camera poses for captures that have none.

Two estimators, both registering each frame against a **model / set of keyframes** rather than
only the previous frame (chained pair-wise odometry drifted 6.8 cm after 8 steps here):

- RGB-D (:func:`estimate_poses_rgbd`): frame-to-model point-to-plane ICP with Open3D. The model is
  the union of the keyframes' point clouds in the world frame (voxel-downsampled, normals facing
  their cameras). Each frame is initialised with a constant-velocity guess, refined by Open3D's
  hybrid RGB-D odometry against the previous frame when ICP against the model fits poorly, and then
  registered to the model coarse to fine with a robust (Tukey) kernel.
- RGB only (:func:`estimate_poses_rgb`): SIFT (OpenCV) matched against all keyframes, 2D-3D
  correspondences from the keyframes' depth, ``cv2.solvePnPRansac`` + Levenberg-Marquardt
  refinement. The keyframes' depth may be re-aligned from the PnP inliers (the video loader passes
  its per-frame scale-shift fit as ``align``).

Pixels to ignore (moving parts) are given per frame as boolean masks ``[H, W]`` (True = ignore);
re-estimating after segmentation is the caller's business.

Conventions: images uint8 ``[H, W, 3]``, depth float metres ``[H, W]`` (0 = invalid), intrinsics
``[3, 3]`` in continuous pixel coordinates (geometry.py), poses camera-to-world ``[4, 4]`` in
OpenCV axes. Without ``c2w0`` the world is frame 0's camera turned to z up (``DEFAULT_C2W0``:
world x = camera x, world y = camera forward, world z = camera up), which is gravity-aligned when
the first frame is held upright, as in the synthetic scenes.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from video2sim.errors import UserError
from video2sim.geometry import GL_TO_CV, backproject

DEFAULT_C2W0 = np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0], [0, -1.0, 0, 0], [0, 0, 0, 1.0]])


@dataclass
class PoseResult:
    c2w_cv: np.ndarray  # [N, 4, 4] camera-to-world, OpenCV axes
    fitness: np.ndarray  # [N] inlier fraction of the final registration (1 for frame 0)
    keyframes: list[int] = field(default_factory=list)
    depths: list[np.ndarray] | None = None  # RGB path with ``align``: the aligned depth per frame

    @property
    def c2w_gl(self) -> np.ndarray:
        return self.c2w_cv @ GL_TO_CV


def _Ks(K: np.ndarray, n: int) -> np.ndarray:
    K = np.asarray(K, dtype=np.float64)
    if K.shape == (3, 3):
        return np.repeat(K[None], n, axis=0)
    if K.shape != (n, 3, 3):
        raise UserError(f"intrinsics have shape {K.shape}: pass one [3, 3] K or one per frame [N, 3, 3]")
    return K


def _check_inputs(n: int, depths, masks) -> None:
    if n < 1:
        raise UserError("no frames to estimate poses for: pass at least one frame")
    if depths is not None and len(depths) != n:
        raise UserError(f"{len(depths)} depth maps for {n} frames: pass one depth map per frame")
    if masks is not None and len(masks) != n:
        raise UserError(f"{len(masks)} ignore masks for {n} frames: pass one mask per frame (or None)")


def rotation_angle_deg(R: np.ndarray) -> float:
    """Angle of a rotation [3, 3] in degrees."""
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0))))


def pose_errors(est_c2w: np.ndarray, gt_c2w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame rotation error (deg) and camera-centre error (m) between [N, 4, 4] pose sets,
    each taken relative to its own frame 0 (the gauge), so any world frame may be used."""
    e0, g0 = np.linalg.inv(est_c2w[0]), np.linalg.inv(gt_c2w[0])
    rot, tr = [], []
    for E, G in zip(est_c2w, gt_c2w):
        Er, Gr = e0 @ E, g0 @ G
        rot.append(rotation_angle_deg(Gr[:3, :3].T @ Er[:3, :3]))
        tr.append(float(np.linalg.norm(Gr[:3, 3] - Er[:3, 3])))
    return np.array(rot), np.array(tr)


# ----------------------------------------------------------------------------------------- RGB-D


def _cloud(depth: np.ndarray, K: np.ndarray, ignore: np.ndarray | None, voxel: float, max_depth: float,
           rgb: np.ndarray | None = None):
    """Camera-frame Open3D cloud (normals facing the camera, colours when ``rgb`` is given) of the
    valid, not ignored pixels."""
    import open3d as o3d

    valid = (depth > 0) & np.isfinite(depth) & (depth < max_depth)
    if ignore is not None:
        valid &= ~ignore
    pts = backproject(np.where(valid, depth, 0.0), K)[valid]  # [M, 3]
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    if rgb is not None:
        pc.colors = o3d.utility.Vector3dVector(rgb[valid].astype(np.float64) / 255.0)
    pc = pc.voxel_down_sample(voxel)
    if len(pc.points) < 50:
        return pc  # the caller reports the frame
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=4 * voxel, max_nn=30))
    pc.orient_normals_towards_camera_location(np.zeros(3))
    return pc


def _rgbd_odometry(src_rgb, src_d, dst_rgb, dst_d, K, init: np.ndarray) -> tuple[bool, np.ndarray]:
    """Open3D hybrid RGB-D odometry: transform [4, 4] taking source-camera points to the target camera."""
    import cv2
    import open3d as o3d

    h, w = src_d.shape
    intr = o3d.camera.PinholeCameraIntrinsic(w, h, K[0, 0], K[1, 1], K[0, 2] - 0.5, K[1, 2] - 0.5)

    def rgbd(rgb, d):
        gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0
        return o3d.geometry.RGBDImage.create_from_color_and_depth(
            o3d.geometry.Image(gray), o3d.geometry.Image(d.astype(np.float32)), depth_scale=1.0,
            depth_trunc=20.0, convert_rgb_to_intensity=False)

    opt = o3d.pipelines.odometry.OdometryOption()
    ok, T, _ = o3d.pipelines.odometry.compute_rgbd_odometry(
        rgbd(src_rgb, src_d), rgbd(dst_rgb, dst_d), intr, init,
        o3d.pipelines.odometry.RGBDOdometryJacobianFromHybridTerm(), opt)
    return bool(ok), np.asarray(T)


def estimate_poses_rgbd(
    images: Sequence[np.ndarray] | None,
    depths: Sequence[np.ndarray],
    K: np.ndarray,
    masks: Sequence[np.ndarray | None] | None = None,
    c2w0: np.ndarray | None = None,
    keyframe_trans: float = 0.05,
    keyframe_rot_deg: float = 5.0,
    voxel: float | None = None,
    max_depth: float = 10.0,
    colored: bool = True,
    progress: Callable = lambda it: it,
) -> PoseResult:
    """Frame-to-model point-to-plane ICP (see the module docstring).

    images: N uint8 [H, W, 3] (used by the RGB-D odometry fallback; may be None);
    depths: N float [H, W] metres; K: [3, 3] or [N, 3, 3]; masks: N bool [H, W] (True = ignore);
    progress wraps the loop over frames 1..N-1 (e.g. a tqdm bar).
    """
    import open3d as o3d

    n = len(depths)
    _check_inputs(n, depths, masks)
    Ks = _Ks(K, n)
    reg = o3d.pipelines.registration
    if voxel is None:  # ~1/150 of the typical depth: 1 cm at 1.5 m
        med = np.median([np.median(d[d > 0]) for d in depths if (d > 0).any()] or [1.0])
        voxel = float(np.clip(med / 150.0, 0.002, 0.05))
    poses = np.zeros((n, 4, 4))
    poses[0] = DEFAULT_C2W0 if c2w0 is None else np.asarray(c2w0, dtype=np.float64)
    fitness = np.ones(n)
    clouds = [None] * n

    def cloud(i):
        if clouds[i] is None:
            clouds[i] = _cloud(depths[i], Ks[i], None if masks is None else masks[i], voxel, max_depth,
                               None if images is None else images[i])
            if len(clouds[i].points) < 50:
                raise UserError(f"frame {i} has fewer than 50 valid depth points after masking: "
                                "check its depth map or the ignore mask")
        return clouds[i]

    feat_cache: dict[int, tuple] = {}

    def feats(i):
        if i not in feat_cache:
            feat_cache[i] = _sift(images[i], None if masks is None else masks[i], 2000)
            feat_cache.pop(i - 2, None)
        return feat_cache[i]

    model = o3d.geometry.PointCloud(cloud(0)).transform(poses[0])  # world-frame union of the keyframes
    coarse_model = model.voxel_down_sample(3.0 * voxel)
    keyframes = [0]

    for i in progress(range(1, n)):
        prev = poses[i - 1]
        vel = np.linalg.inv(poses[i - 2]) @ prev if i >= 2 else np.eye(4)
        guess = prev @ vel
        src = cloud(i)
        if images is not None:  # a global initial guess (large motions): SIFT + PnP on the previous frame's depth
            pnp = _pnp_pair(feats(i - 1), depths[i - 1], Ks[i - 1], poses[i - 1], feats(i), Ks[i])
            if pnp is not None:
                guess = pnp
        est = guess
        eval0 = reg.evaluate_registration(src.voxel_down_sample(3.0 * voxel), coarse_model, 6 * voxel, guess)
        if eval0.fitness < 0.5 and images is not None:
            ok, T = _rgbd_odometry(images[i], depths[i], images[i - 1], depths[i - 1], Ks[i],
                                   np.linalg.inv(prev) @ guess)
            if ok:
                est = prev @ T
        # coarse to fine: (grid of source/model, correspondence distance, iterations), in voxels
        for grid, mult, iters in ((3.0, 6.0, 15), (1.0, 3.0, 15), (1.0, 1.5, 30)):
            s_l, m_l = (src, model) if grid == 1.0 else (src.voxel_down_sample(grid * voxel), coarse_model)
            res = reg.registration_icp(
                s_l, m_l, mult * voxel, est,
                reg.TransformationEstimationPointToPlane(reg.TukeyLoss(k=mult * voxel)),
                reg.ICPConvergenceCriteria(relative_fitness=1e-6, relative_rmse=1e-6, max_iteration=iters))
            est = np.asarray(res.transformation)
        if images is not None and colored:
            # point-to-plane leaves sliding along planar walls free; the photometric term pins it
            try:
                res = reg.registration_colored_icp(
                    src, model, 1.5 * voxel, est,
                    reg.TransformationEstimationForColoredICP(lambda_geometric=0.968),
                    reg.ICPConvergenceCriteria(relative_fitness=1e-6, relative_rmse=1e-6, max_iteration=30))
                est = np.asarray(res.transformation)
            except RuntimeError:  # too few colour correspondences: keep the geometric estimate
                pass
        poses[i] = est
        fitness[i] = res.fitness
        kf = poses[keyframes[-1]]
        rel = np.linalg.inv(kf) @ est
        ang = np.degrees(np.arccos(np.clip((np.trace(rel[:3, :3]) - 1) / 2, -1, 1)))
        if np.linalg.norm(rel[:3, 3]) > keyframe_trans or ang > keyframe_rot_deg or fitness[i] < 0.4:
            keyframes.append(i)
            model += o3d.geometry.PointCloud(src).transform(est)
            model = model.voxel_down_sample(voxel)
            coarse_model = model.voxel_down_sample(3.0 * voxel)
        clouds[i] = None if i not in keyframes else clouds[i]
    return PoseResult(poses, fitness, keyframes)


# ------------------------------------------------------------------------------------------ RGB


def _sift(img: np.ndarray, ignore: np.ndarray | None, nfeatures: int):
    import cv2

    gray = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    mask = None if ignore is None else (~ignore).astype(np.uint8) * 255
    up = max(1, int(np.ceil(480 / max(gray.shape))))  # small frames: detect on an upsampled copy
    if up > 1:
        gray = cv2.resize(gray, None, fx=up, fy=up, interpolation=cv2.INTER_CUBIC)
        if mask is not None:
            mask = cv2.resize(mask, None, fx=up, fy=up, interpolation=cv2.INTER_NEAREST)
    kps, desc = cv2.SIFT_create(nfeatures=nfeatures, contrastThreshold=0.02).detectAndCompute(gray, mask)
    # OpenCV pixel centres are at integers; continuous coordinates put them at +0.5 (geometry.py)
    uv = (np.array([k.pt for k in kps], dtype=np.float64).reshape(-1, 2) + 0.5) / up
    return uv, desc


def _sample_depth(depth: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Nearest-pixel depth [M] at continuous coordinates uv [M, 2]; 0 where outside or invalid,
    and where the 3x3 neighbourhood spans a depth edge (> 3 %)."""
    h, w = depth.shape
    i = np.clip(np.floor(uv[:, 0]).astype(int), 0, w - 1)
    j = np.clip(np.floor(uv[:, 1]).astype(int), 0, h - 1)
    z = depth[j, i].astype(np.float64)
    pad = np.pad(depth, 1, mode="edge")
    nb = np.stack([pad[j + dj, i + di] for dj in range(3) for di in range(3)], axis=1)
    bad = (nb.min(axis=1) <= 0) | (nb.max(axis=1) - nb.min(axis=1) > 0.03 * np.maximum(z, 1e-6))
    z[bad | ~np.isfinite(z)] = 0.0
    return z


def _pnp_pair(fa, depth_a, Ka, c2w_a, fb, Kb, reproj_px: float = 2.0) -> np.ndarray | None:
    """Pose [4, 4] of frame b from SIFT matches to frame a (known pose c2w_a, depth a); None if unreliable."""
    import cv2

    (uva, da), (uvb, db) = fa, fb
    if da is None or db is None or len(uva) < 8 or len(uvb) < 8:
        return None
    pairs = [m[0] for m in cv2.BFMatcher(cv2.NORM_L2).knnMatch(db, da, k=2)
             if len(m) == 2 and m[0].distance < 0.75 * m[1].distance]
    if len(pairs) < 12:
        return None
    qb = np.array([uvb[m.queryIdx] for m in pairs])
    pa = np.array([uva[m.trainIdx] for m in pairs])
    z = _sample_depth(depth_a, pa)
    ok = z > 0
    if ok.sum() < 12:
        return None
    X = np.stack([(pa[ok, 0] - Ka[0, 2]) / Ka[0, 0] * z[ok], (pa[ok, 1] - Ka[1, 2]) / Ka[1, 1] * z[ok], z[ok]], 1)
    X = X @ c2w_a[:3, :3].T + c2w_a[:3, 3]
    good, rvec, tvec, inl = cv2.solvePnPRansac(X, qb[ok], Kb, None, iterationsCount=300, reprojectionError=reproj_px,
                                               confidence=0.999, flags=cv2.SOLVEPNP_EPNP)
    if not good or inl is None or len(inl) < 10:
        return None
    rvec, tvec = cv2.solvePnPRefineLM(X[inl[:, 0]], qb[ok][inl[:, 0]], Kb, None, rvec, tvec)
    R, _ = cv2.Rodrigues(rvec)
    w2c = np.eye(4)
    w2c[:3, :3], w2c[:3, 3] = R, tvec[:, 0]
    return np.linalg.inv(w2c)


def estimate_poses_rgb(
    images: Sequence[np.ndarray],
    K: np.ndarray,
    depths: Sequence[np.ndarray | None],
    masks: Sequence[np.ndarray | None] | None = None,
    c2w0: np.ndarray | None = None,
    align: Callable[[int, np.ndarray, np.ndarray], np.ndarray] | None = None,
    keyframe_every: int = 3,
    nfeatures: int = 3000,
    reproj_px: float = 2.0,
    progress: Callable = lambda it: it,
) -> PoseResult:
    """SIFT + PnP against the keyframes' depth (see the module docstring).

    images: N uint8 [H, W, 3]; K: [3, 3] or [N, 3, 3]; depths: N float [H, W] metres (only the
    keyframes' are read; entries may be None when ``align`` supplies them); masks: N bool [H, W]
    (True = ignore); align(i, uv [M, 2], z [M]) -> depth [H, W]: re-aligns frame i's depth to the
    camera-frame depths z of the PnP inliers at pixels uv (frame 0 is called with empty anchors);
    progress wraps the loop over frames 1..N-1.
    """
    import cv2

    n = len(images)
    _check_inputs(n, depths, masks)
    Ks = _Ks(K, n)
    poses = np.zeros((n, 4, 4))
    poses[0] = DEFAULT_C2W0 if c2w0 is None else np.asarray(c2w0, dtype=np.float64)
    fitness = np.ones(n)
    out_depths: list = [None] * n
    feats = [_sift(images[i], None if masks is None else masks[i], nfeatures) for i in range(n)]
    matcher = cv2.BFMatcher(cv2.NORM_L2)
    kf_pts: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # keyframe -> (world points [M, 3], descriptors)

    def depth_of(i: int, uv: np.ndarray, z: np.ndarray) -> np.ndarray:
        d = align(i, uv, z) if align is not None else depths[i]
        if d is None:
            raise UserError(f"frame {i} is a keyframe but has no depth: pass depth or a depth model")
        out_depths[i] = d
        return d

    def add_keyframe(i: int, d: np.ndarray) -> None:
        uv, desc = feats[i]
        if desc is None or len(uv) == 0:
            return
        z = _sample_depth(d, uv)
        ok = z > 0
        if ok.sum() < 8:
            return
        Ki = Ks[i]
        pc = np.stack([(uv[ok, 0] - Ki[0, 2]) / Ki[0, 0] * z[ok], (uv[ok, 1] - Ki[1, 2]) / Ki[1, 1] * z[ok], z[ok]], 1)
        pw = pc @ poses[i][:3, :3].T + poses[i][:3, 3]
        kf_pts[i] = (pw, desc[ok])

    add_keyframe(0, depth_of(0, np.zeros((0, 2)), np.zeros(0)))
    if not kf_pts:
        raise UserError("frame 0 has fewer than 8 SIFT features with valid depth: the first frame needs texture and depth")
    last_kf = 0
    for i in progress(range(1, n)):
        uv, desc = feats[i]
        if desc is None or len(uv) < 6:
            raise UserError(f"frame {i} has too few SIFT features ({len(uv)}): the video needs texture "
                            "(or pass depth so that ICP can be used)")
        obj, img = [], []
        for k, (pw, kd) in kf_pts.items():
            for m in matcher.knnMatch(desc, kd, k=2):
                if len(m) == 2 and m[0].distance < 0.75 * m[1].distance:
                    obj.append(pw[m[0].trainIdx])
                    img.append(uv[m[0].queryIdx])
        if len(obj) < 6:
            raise UserError(f"frame {i}: only {len(obj)} feature matches to the keyframes: the camera moved too "
                            "far between frames; pass more frames (a higher frame rate)")
        obj = np.asarray(obj, dtype=np.float64)
        img = np.asarray(img, dtype=np.float64)  # continuous coordinates, consistent with K (geometry.py)
        w2c_prev = np.linalg.inv(poses[i - 1])
        rvec0, _ = cv2.Rodrigues(w2c_prev[:3, :3])
        tvec0 = w2c_prev[:3, 3:].copy()
        ok, rvec, tvec, inl = cv2.solvePnPRansac(obj, img, Ks[i], None, rvec0.copy(), tvec0.copy(), True,
                                                 iterationsCount=500, reprojectionError=reproj_px,
                                                 confidence=0.999, flags=cv2.SOLVEPNP_ITERATIVE)
        if not ok or inl is None or len(inl) < 6:
            raise UserError(f"frame {i}: PnP found no consistent pose: the frame is blurred or textureless; "
                            "drop it or pass depth")
        inl = inl[:, 0]
        rvec, tvec = cv2.solvePnPRefineLM(obj[inl], img[inl], Ks[i], None, rvec, tvec)
        R, _ = cv2.Rodrigues(rvec)
        w2c = np.eye(4)
        w2c[:3, :3], w2c[:3, 3] = R, tvec[:, 0]
        poses[i] = np.linalg.inv(w2c)
        fitness[i] = len(inl) / len(obj)
        if i - last_kf >= keyframe_every or fitness[i] < 0.3 or align is not None:
            pc = obj[inl] @ R.T + tvec[:, 0]
            d = depth_of(i, img[inl], pc[:, 2])
            if i - last_kf >= keyframe_every or fitness[i] < 0.3:
                add_keyframe(i, d)
                last_kf = i
    return PoseResult(poses, fitness, sorted(kf_pts), out_depths if align is not None else None)


# ------------------------------------------------------------------------------------- captures


def capture_pose_method(cap, method: str = "auto") -> str:
    """The estimator :func:`estimate_capture_poses` uses for ``method`` (auto -> icp when every frame
    has depth, else pnp); a UserError for an unknown method."""
    if method == "auto":
        return "icp" if all(p is not None for p in cap.depth_paths) else "pnp"
    if method not in ("icp", "pnp"):
        raise UserError(f"unknown pose method {method!r}: choose icp, pnp or auto")
    return method


def estimate_capture_poses(cap, masks: Sequence[np.ndarray | None] | None = None, method: str = "auto",
                           c2w0: np.ndarray | None = None, progress: Callable = lambda it: it) -> PoseResult:
    """Poses for a :class:`~video2sim.capture.Capture`: ``icp`` when every frame has depth
    (``auto``), else ``pnp`` (needs depth on the keyframes). masks: N bool [H, W] (True = ignore)
    or None; c2w0: frame 0's pose [4, 4] (the world frame), default DEFAULT_C2W0."""
    n = cap.num_frames
    has_depth = all(p is not None for p in cap.depth_paths)
    method = capture_pose_method(cap, method)
    if not has_depth:
        raise UserError(f"{cap.root}: frames lack depth, needed to estimate poses: add depth or pass --depth-model")
    images = [cap.image(i) for i in range(n)]
    depths = [cap.depth(i) for i in range(n)]
    Ks = np.stack([cap.K_of(i) for i in range(n)])
    if method == "icp":
        return estimate_poses_rgbd(images, depths, Ks, masks, c2w0, progress=progress)
    return estimate_poses_rgb(images, Ks, depths, masks, c2w0, progress=progress)


def analysed_capture(capture, analysis_dir):
    """The :class:`~video2sim.capture.Capture` as its analysis saw it: estimated camera poses
    (analysis.json's ``poses`` block, ``transform_matrix`` [N, 4, 4] in OpenGL axes, as in
    transforms.json) replace the capture's, and the per-frame re-alignment of drifting depth
    (``preprocess.depth_alignment.scale_shift`` [N, 2], depth_align.py) is applied on read;
    otherwise the capture as it is."""
    import json
    from dataclasses import replace
    from pathlib import Path

    path = Path(analysis_dir) / "analysis.json"
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError):
        return capture  # the caller reports a missing or torn analysis.json
    n = capture.num_frames
    poses = doc.get("poses") or {}
    if poses.get("source") == "estimated" and "transform_matrix" in poses:
        c2w = np.asarray(poses["transform_matrix"], dtype=np.float64)
        if c2w.shape != (n, 4, 4):
            raise UserError(f"{path} has estimated poses of shape {list(c2w.shape)} for {n} frames: "
                            "pass the capture that was analysed, or rerun video2sim analyze")
        capture = replace(capture, c2w_gl=c2w)
    fix = ((doc.get("preprocess") or {}).get("depth_alignment") or {}).get("scale_shift")
    if fix is not None:
        fix = np.asarray(fix, dtype=np.float64)
        if fix.shape != (n, 2):
            raise UserError(f"{path} has a depth re-alignment of shape {list(fix.shape)} for {n} frames: "
                            "pass the capture that was analysed, or rerun video2sim analyze")
        capture = replace(capture, depth_fix=fix)
    return capture
