"""Render a synthetic articulated scene in MuJoCo and write it as a capture
(DESIGN.md "Capture") with ground truth."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from PIL import Image  # noqa: E402
from tqdm import tqdm  # noqa: E402

from video2sim.atomic import write_atomically  # noqa: E402
from video2sim.capture import write_depth_png, write_label_map  # noqa: E402
from video2sim.errors import UserError  # noqa: E402
from video2sim.geometry import GL_TO_CV  # noqa: E402
from video2sim.synth import degrade  # noqa: E402
from video2sim.synth.motion import camera_path, schedule  # noqa: E402
from video2sim.synth.objects import CATEGORIES, ObjectSpec  # noqa: E402
from video2sim.synth.scene import Materials, build_room, scene_xml  # noqa: E402

BACK_Y = 1.0  # y of the back wall's front face


@dataclass
class SynthOptions:
    category: str
    seed: int = 0
    frames: int = 60
    width: int = 256
    height: int = 192
    depth: str = "sensor"  # exact | sensor | mono
    pose_noise: bool = False
    slow: bool = False
    mono_off: tuple = ()  # steps of the mono depth model left out (degrade.MONO_STEPS)


def _subtree_bodies(model: mujoco.MjModel, root: int) -> set[int]:
    out = {root}
    for b in range(model.nbody):
        p = b
        while p > 0:
            if p == root:
                out.add(b)
                break
            p = model.body_parentid[p]
    return out


def _geom_mesh(model, data, g: int) -> tuple[np.ndarray, np.ndarray]:
    """World-frame triangle mesh (verts [V, 3], faces [F, 3]) of a box/cylinder geom."""
    size = model.geom_size[g]
    if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:
        s = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
        v = s * size
        f = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                      [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    elif model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CYLINDER:
        n = 32
        a = np.linspace(0, 2 * np.pi, n, endpoint=False)
        ring = np.stack([np.cos(a) * size[0], np.sin(a) * size[0]], 1)
        v = np.concatenate([np.c_[ring, -np.full(n, size[1])], np.c_[ring, np.full(n, size[1])],
                            [[0, 0, -size[1]], [0, 0, size[1]]]])
        f = []
        for k in range(n):
            k2 = (k + 1) % n
            f += [[k, k2, n + k2], [k, n + k2, n + k], [2 * n, k2, k], [2 * n + 1, n + k, n + k2]]
        f = np.array(f)
    elif model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH:
        m = model.geom_dataid[g]
        v = model.mesh_vert[model.mesh_vertadr[m]: model.mesh_vertadr[m] + model.mesh_vertnum[m]].astype(float)
        f = model.mesh_face[model.mesh_faceadr[m]: model.mesh_faceadr[m] + model.mesh_facenum[m]]
    else:
        raise ValueError(f"geom type {model.geom_type[g]} not supported in ground-truth meshes")
    R = data.geom_xmat[g].reshape(3, 3)
    return v @ R.T + data.geom_xpos[g], f


def _write_obj(path: Path, meshes: list[tuple[np.ndarray, np.ndarray]]) -> None:
    lines, off = [], 1
    for v, f in meshes:
        lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in v]
        lines += [f"f {a + off} {b + off} {c + off}" for a, b, c in f]
        off += len(v)
    path.write_text("\n".join(lines) + "\n")


def _joint_values(spec: ObjectSpec, n: int) -> dict[str, np.ndarray]:
    """Per joint name: value per frame."""
    vals: dict[str, np.ndarray] = {}
    for p in spec.parts:
        if p.hinge:
            vals[p.hinge] = schedule(n, p.rot)
        if p.slide:
            if p.pitch is not None:
                vals[p.slide] = p.pitch * (vals[p.hinge] - vals[p.hinge][0])
            else:
                vals[p.slide] = schedule(n, p.lin)
    return vals


def synthesize(opts: SynthOptions, out_dir: str | Path, overwrite: bool = False, progress: bool = True) -> Path:
    """Render the scene and write the capture folder ``out_dir``. Written to a temporary
    sibling folder first and renamed at the end, so a failed run leaves nothing behind."""
    if opts.category not in CATEGORIES:
        raise UserError(f"unknown category {opts.category!r}: choose one of {', '.join(CATEGORIES)}")
    if opts.depth not in degrade.DEPTH_MODES:
        raise UserError(f"unknown --depth {opts.depth!r}: choose one of {', '.join(degrade.DEPTH_MODES)}")
    if opts.frames < 2 or opts.width < 32 or opts.height < 32:
        raise UserError("need --frames >= 2 and --size of at least 32x32")
    bad = set(opts.mono_off) - set(degrade.MONO_STEPS)
    if bad or (opts.mono_off and opts.depth != "mono"):
        raise UserError(f"--mono-off takes steps of --depth mono ({', '.join(degrade.MONO_STEPS)})"
                        + (f", not {', '.join(sorted(bad))}" if bad else ": add --depth mono"))
    out_dir = Path(out_dir)
    if out_dir.exists() and any(out_dir.iterdir()) and not overwrite:
        raise UserError(f"{out_dir} exists and is not empty: pass --force or choose another --out")
    return write_atomically(out_dir, lambda tmp: _render_capture(opts, tmp, progress))


def _render_capture(opts: SynthOptions, out: Path, progress: bool) -> None:
    n, W, H = opts.frames, opts.width, opts.height
    cat_seed = sum(ord(c) for c in opts.category)  # categories differ even at one seed
    rng = np.random.default_rng([opts.seed, cat_seed])
    mats = Materials(np.random.default_rng([opts.seed, cat_seed, 1]))
    spec = CATEGORIES[opts.category](rng, mats, opts.slow)
    w_obj, d_obj, h_obj = spec.size
    x_off = float(rng.uniform(-0.15, 0.15))
    if spec.door_opening is not None:
        spec.root.pos = (x_off, BACK_Y + 0.05, 0.0)
        x0, x1, zt = spec.door_opening
        opening = (x0 + x_off - 0.002, x1 + x_off + 0.002, zt + 0.002)
    else:
        spec.root.pos = (x_off, BACK_Y - d_obj / 2 - 0.012, 0.0)
        opening = None
    room = build_room(mats, rng, BACK_Y, w_obj / 2 + abs(x_off), opening)
    xml = scene_xml(room + [spec.root], mats, W, H)
    model = mujoco.MjModel.from_xml_string(xml, mats.assets)
    data = mujoco.MjData(model)

    jvals = _joint_values(spec, n)
    jadr = {name: model.jnt_qposadr[model.joint(name).id] for name in jvals}

    def set_frame(i: int) -> None:
        data.qpos[:] = 0
        for name, v in jvals.items():
            data.qpos[jadr[name]] = v[i]
        mujoco.mj_forward(model, data)

    # ground-truth labels: geom -> part id
    geom_label = np.zeros(model.ngeom + 1, np.int32)  # index -1 (background) -> 0
    part_geoms: list[list[int]] = []
    for k, p in enumerate(spec.parts, start=1):
        bodies = _subtree_bodies(model, model.body(p.body).id)
        gs = [g for g in range(model.ngeom) if model.geom_bodyid[g] in bodies]
        geom_label[gs] = k
        part_geoms.append(gs)
    obj_id = model.body("object").id
    static_obj_geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] == obj_id]
    scene_geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] not in _subtree_bodies(model, obj_id)]

    # camera path around the object
    fovy = float(rng.uniform(50, 60))
    target_local = np.array(spec.target if spec.target is not None else (0, 0, h_obj / 2))
    target = np.array(spec.root.pos) + target_local
    extent = 0.5 * np.hypot(w_obj, h_obj) if spec.target is None else 0.5 * max(w_obj, h_obj)
    radius = max(0.35, extent / np.tan(np.radians(fovy) / 2) * 1.3 * spec.distance_scale)
    c2w_cv = camera_path(rng, n, target, radius)
    fy = H / (2 * np.tan(np.radians(fovy) / 2))
    model.cam_fovy[0] = fovy

    renderer = mujoco.Renderer(model, H, W)
    mono = (degrade.MonoDepthModel(np.random.default_rng([opts.seed, cat_seed, 2]), n, (H, W), opts.mono_off)
            if opts.depth == "mono" else None)
    noise_rng = np.random.default_rng([opts.seed, cat_seed, 3])
    for sub in ("images", "depth", "masks", "gt_meshes"):
        (out / sub).mkdir()

    set_frame(0)
    gt_parts = []
    for k, p in enumerate(spec.parts, start=1):
        jname = p.hinge or p.slide
        jid = model.joint(jname).id
        axis = data.xaxis[jid].copy()
        point = data.xanchor[jid].copy()
        rot = jvals[p.hinge] - jvals[p.hinge][0] if p.hinge else np.zeros(n)
        lin = jvals[p.slide] - jvals[p.slide][0] if p.slide else np.zeros(n)
        if p.motion_type == "T":  # any point of the part lies on a translation axis: use its centre
            gs = part_geoms[k - 1]
            point = np.mean(data.geom_xpos[gs], axis=0)
        gt_parts.append({
            "id": k, "name": p.name, "motion_type": p.motion_type,
            "axis_direction": (axis / np.linalg.norm(axis)).tolist(), "axis_point": point.tolist(),
            "rotation": rot.tolist(), "translation": lin.tolist(),
            "pitch": p.pitch if p.motion_type == "RT" else None,
            "mesh": f"gt_meshes/part_{k}.obj",
        })
        _write_obj(out / "gt_meshes" / f"part_{k}.obj", [_geom_mesh(model, data, g) for g in part_geoms[k - 1]])
    _write_obj(out / "gt_meshes" / "static_object.obj", [_geom_mesh(model, data, g) for g in static_obj_geoms])
    _write_obj(out / "gt_meshes" / "scene.obj", [_geom_mesh(model, data, g) for g in scene_geoms])
    lo = np.min([data.geom_xpos[g] - model.geom_rbound[g] for g in range(model.ngeom) if geom_label[g] or g in static_obj_geoms], axis=0)
    hi = np.max([data.geom_xpos[g] + model.geom_rbound[g] for g in range(model.ngeom) if geom_label[g] or g in static_obj_geoms], axis=0)

    c2w_written = degrade.noisy_poses(c2w_cv, noise_rng) if opts.pose_noise else c2w_cv
    frames_meta = []
    it = tqdm(range(n), desc=f"synth {opts.category}", disable=not progress, leave=False)
    for i in it:
        set_frame(i)
        R_mj = c2w_cv[i, :3, :3] @ np.diag([1.0, -1.0, -1.0])
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, R_mj.flatten())
        model.cam_pos[0] = c2w_cv[i, :3, 3]
        model.cam_quat[0] = quat
        mujoco.mj_forward(model, data)
        renderer.update_scene(data, camera="cam")
        renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        rgb = renderer.render()
        renderer.enable_depth_rendering()
        renderer.update_scene(data, camera="cam")
        z = renderer.render().astype(np.float32)
        renderer.disable_depth_rendering()
        renderer.enable_segmentation_rendering()
        renderer.update_scene(data, camera="cam")
        seg = renderer.render()
        renderer.disable_segmentation_rendering()
        geom_id = np.where(seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), seg[..., 0], -1)
        labels = geom_label[geom_id]
        z[geom_id < 0] = 0.0
        if opts.depth == "sensor":
            z = degrade.sensor_depth(z, noise_rng)
        elif opts.depth == "mono":
            z = mono(z, i)
        name = f"{i:05d}.png"
        Image.fromarray(rgb).save(out / "images" / name)
        write_depth_png(out / "depth" / name, z, 0.001)
        write_label_map(out / "masks" / name, labels)
        frames_meta.append({
            "file_path": f"images/{name}", "depth_file_path": f"depth/{name}",
            "transform_matrix": (c2w_written[i] @ GL_TO_CV).tolist(), "time": i / max(n - 1, 1),
        })
    renderer.close()

    transforms = {
        "camera_model": "PINHOLE", "fl_x": fy, "fl_y": fy, "cx": W / 2, "cy": H / 2, "w": W, "h": H,
        "depth_unit_scale_factor": 0.001, "frames": frames_meta,
    }
    (out / "transforms.json").write_text(json.dumps(transforms, indent=1))
    gt = {
        "version": 1, "category": opts.category, "seed": opts.seed, "num_frames": n, "width": W, "height": H,
        "depth_mode": opts.depth, "pose_noise": opts.pose_noise, "slow": opts.slow,
        **({"mono_off": sorted(opts.mono_off)} if opts.mono_off else {}),
        "parts": gt_parts,
        "static_mesh": "gt_meshes/static_object.obj", "scene_mesh": "gt_meshes/scene.obj",
        "object_bbox": {"min": lo.tolist(), "max": hi.tolist()},
        "camera_to_world_true": (c2w_cv @ GL_TO_CV).tolist(),
    }
    (out / "ground_truth.json").write_text(json.dumps(gt, indent=1))
    (out / "scene.xml").write_text(xml)
