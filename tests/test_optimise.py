"""2DGS articulated-scene optimisation (video2sim.optimise) on tiny synthetic scenes with
ground-truth initial states (true masks as segmentation, true axes perturbed by a known
angle, true-motion track correspondences), so the tests do not depend on the init."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from video2sim.capture import load_transforms
from video2sim.geometry import screw_transform
from video2sim.metrics import axis_angle_deg
from video2sim.optimise import optimise, preset
from video2sim.optimise.classify import decide, enclosing_radius, fit_pitch, judge
from video2sim.optimise.gaussians import depth_normals, load_frames, quat_from_normals
from video2sim.optimise.losses import motion_loss
from video2sim.optimise.motion import ScrewMotion, posed
from video2sim.optimise.testing import gt_state

TINY = dict(frames=16, width=128, height=96, depth="exact")


def _run(cap_dir, perturb_deg=10.0, box=None, joint_scale=1.0, **cfg_kw):
    """GT-initialised run; the initial joint values are the true ones x joint_scale (used by
    joint_init "init", the default)."""
    cap = load_transforms(cap_dir)
    parts, labels, tracks, gt = gt_state(cap, perturb_deg, 0.02, seed=1, extra_static_box=box)
    for pm in parts:
        pm.phi, pm.alpha = pm.phi * joint_scale, pm.alpha * joint_scale
    cfg = preset("fast", downscale=1, **cfg_kw)
    res = optimise(load_frames(cap, labels, 1), parts, tracks, cfg, progress=False)
    return parts, res, {p["id"]: p for p in gt}


def test_screw_motion_matches_geometry():
    """Mat_A (cumulative steps) equals geometry.screw_transform; rotations compose on quats."""
    d, q = np.array([0.3, -0.2, 0.9]), np.array([0.1, 0.5, -0.2])
    m = ScrewMotion(d, q, 4)
    with torch.no_grad():
        m.dphi.copy_(torch.tensor([0.1, 0.2, -0.05]))
        m.dalpha.copy_(torch.tensor([0.01, 0.0, 0.03]))
    R, t, quat = m.transform(3)
    T = screw_transform(d, q, 0.25, 0.04)
    assert np.allclose(R.detach().numpy(), T[:3, :3], atol=1e-5)
    assert np.allclose(t.detach().numpy(), T[:3, 3], atol=1e-5)
    from video2sim.splat import quat_to_rotmat

    q0 = torch.tensor([[1.0, 0.0, 0.0, 0.0], [0.8, 0.2, 0.1, -0.3]])
    q0 = q0 / q0.norm(dim=1, keepdim=True)
    mu, qu = posed(torch.zeros(2, 3), q0, torch.tensor([1, 1]), {1: m}, 3)
    assert np.allclose(quat_to_rotmat(qu).detach().numpy(), T[:3, :3] @ quat_to_rotmat(q0).numpy(), atol=1e-5)
    assert np.allclose(mu.detach().numpy(), np.tile(T[:3, 3], (2, 1)), atol=1e-5)
    # the absolute parameterisation: same transforms from the same cumulative joint values
    phi, alpha = np.array([0.0, 0.1, 0.3, 0.25]), np.array([0.0, 0.01, 0.01, 0.04])
    ma = ScrewMotion(d, q, 4, phi, alpha, param="absolute")
    Ra, ta, _ = ma.transform(3)
    assert np.allclose(Ra.detach().numpy(), T[:3, :3], atol=1e-5) and np.allclose(ta.detach().numpy(), T[:3, 3], atol=1e-5)
    assert np.allclose(ScrewMotion(d, q, 4, phi, alpha).joints()[0].detach().numpy(), phi, atol=1e-6)
    # a loss on the last frame's angle moves only that frame's parameter (absolute), but every
    # increment alike (increments: Adam's normalised step moves frames 1..N-1 by lr each)
    for param, moved in (("absolute", [0, 0, 1]), ("increments", [1, 1, 1])):
        mm = ScrewMotion(d, q, 4, phi, alpha, param=param)
        before = mm.joints()[0].detach().clone()
        opt = torch.optim.Adam([mm.dphi], lr=0.01)
        (mm.joints()[0][3] - 1.0).pow(2).backward()
        opt.step()
        step = (mm.joints()[0].detach() - before)[1:].abs()
        assert np.allclose(step.numpy(), 0.01 * np.cumsum(moved) if param == "increments" else 0.01 * np.array(moved),
                           atol=1e-6), (param, step)
    mm.hold_from(1, 3)  # frames 2, 3 start at frame 1's value plus their initial steps from it
    got = mm.joints()[0].detach().numpy()
    assert np.allclose(got[2:], got[1] + phi[2:] - phi[1], atol=1e-6)
    ma.hold_from(1, 3)
    assert np.allclose(ma.joints()[0].detach().numpy(), phi, atol=1e-6)  # unchanged: already at frame 1 + steps
    mz = ScrewMotion(d, q, 4, None, None, param="absolute")
    mz.dphi.data[:] = torch.tensor([0.2, 0.5, 0.7])
    mz.hold_from(1, 3)  # no initial values: frames 2, 3 take frame 1's value
    assert np.allclose(mz.joints()[0].detach().numpy(), [0.0, 0.2, 0.2, 0.2], atol=1e-7)
    ma.set_joints(torch.tensor(phi + 1.0))
    assert np.allclose(ma.joints()[0].detach().numpy(), phi, atol=1e-6)
    # motion loss: mean distance; a capped one lets a track 1 m astray add 0.1 m, not 1 m
    PA = torch.zeros(4, 3)
    PB = torch.tensor([[0.01, 0, 0], [0, 0.01, 0], [0, 0, 0.01], [1.0, 0, 0]])
    eye, zero = torch.eye(3), torch.zeros(3)
    assert float(motion_loss(eye, zero, PA, PB)) == pytest.approx(1.03 / 4, abs=1e-6)
    assert float(motion_loss(eye, zero, PA, PB, trunc=0.1)) == pytest.approx(0.13 / 4, abs=1e-6)


def test_classify_rule_and_pitch():
    phi = np.linspace(0, 1.0, 10)
    assert judge(phi, 0 * phi, 0.3, 0.05 * np.pi, 0.1) == "R"
    assert judge(0 * phi, 0.1 * phi, 0.3, 0.05 * np.pi, 0.1) == "T"
    assert judge(phi, 0.1 * phi, 0.3, 0.05 * np.pi, 0.1) == "RT"
    assert judge(0.1 * phi, 0.01 * phi, 0.3, 0.05 * np.pi, 0.1) is None  # 0.1 rad < 0.157, 1 cm < 3 cm
    # the decision also needs each large component to explain >= 20 % of the loss left without it
    ev = {"R": 0.5, "T": 0.4, "motion": 0.6}
    rule = (0.05 * np.pi, 0.1, 0.2)
    assert decide(phi, 0.1 * phi, 0.3, ev, *rule) == "RT"
    assert decide(phi, 0.1 * phi, 0.3, ev | {"T": 0.1}, *rule) == "R"  # a spurious slide
    assert decide(phi, 0.1 * phi, 0.3, ev | {"R": -0.05}, *rule) == "T"
    assert decide(0.1 * phi, 0.1 * phi, 0.3, ev, *rule) == "T"  # rotation too small
    assert decide(0 * phi, 0.1 * phi, 0.3, ev | {"motion": -0.3}, *rule) is None  # static drift
    assert decide(0 * phi, 0.1 * phi, 0.3, ev | {"motion": 0.1}, *rule) is None
    assert decide(phi, 0.1 * phi, 0.3, {"R": 0.05, "T": 0.15, "motion": 0.5}, *rule) == "T"
    # a component the init also typed needs only 10 %; the whole motion still needs 20 %
    sw = {"R": 0.63, "T": 0.16, "motion": 0.63}  # the swivel chair's measured fractions
    assert decide(phi, 0.1 * phi, 0.3, sw, *rule) == "R"
    assert decide(phi, 0.1 * phi, 0.3, sw, *rule, "RT", 0.1) == "RT"
    assert decide(phi, 0.1 * phi, 0.3, sw, *rule, "R", 0.1) == "R"  # the init saw no slide
    assert decide(phi, 0.1 * phi, 0.3, sw | {"T": 0.05}, *rule, "RT", 0.1) == "R"
    assert decide(0 * phi, 0.1 * phi, 0.3, ev | {"motion": 0.15}, *rule, "T", 0.1) is None
    p, rms = fit_pitch(phi, 0.06 * phi, 0.1, 0.01)
    assert p == pytest.approx(0.06, abs=1e-9) and rms < 1e-9
    alpha = np.r_[np.zeros(5), np.linspace(0, 0.2, 5)]  # turns first, then slides: cylindrical
    assert fit_pitch(phi, alpha, 0.1, 0.01)[0] is None
    # enclosing sphere of points on a 0.3 m sphere (plus one far outlier, trimmed): 0.3 m
    x = np.random.default_rng(0).normal(size=(2000, 3))
    x = 0.3 * x / np.linalg.norm(x, axis=1, keepdims=True) + np.array([1.0, 2.0, 0.5])
    x[0] = [9.0, 9.0, 9.0]
    assert enclosing_radius(x) == pytest.approx(0.3, rel=0.05)


def test_depth_normals_and_quats():
    """A tilted plane's depth normals are its normal; the Gaussian's z axis is that normal."""
    K = np.array([[100.0, 0, 32], [0, 100.0, 24], [0, 0, 1]])
    n_true = np.array([0.3, -0.2, -1.0])
    n_true /= np.linalg.norm(n_true)
    v, u = np.mgrid[0:48, 0:64] + 0.5
    ray = np.stack([(u - 32) / 100, (v - 24) / 100, np.ones_like(u)], -1)
    depth = (-1.0 / (ray @ n_true))  # plane n . x = -1... z-depth along each ray
    depth = depth.astype(np.float32)
    n = depth_normals(depth, K)
    inner = n[2:-2, 2:-2].reshape(-1, 3)
    assert np.abs(inner @ n_true).min() > 0.999
    from video2sim.splat import quat_to_rotmat

    R = quat_to_rotmat(torch.tensor(quat_from_normals(inner[:5].astype(np.float64)))).numpy()
    assert np.allclose(R[:, :, 2], inner[:5], atol=1e-5)


def test_perturbed_axis_recovered_with_rend_loss_only(synth_capture):
    """Cabinet (door R + drawer T), axes tilted 10 deg and moved 2 cm: L_rend alone brings
    the door's axis back under 1 deg; the drawer's slide direction (weaker photometric
    signal: a 3 deg tilt moves the 0.2 m slide's end by 1 cm) under 4 deg (measured 3.6 with the
    default absolute per-frame joints, 2.8 with the paper's increments). From a 10 deg error the
    frames are sampled small motions first (frame_warmup_frac_init 0.3; without: drawer 5.6 deg).
    Joint values start from the truth here (photometric alignment
    alone cannot bridge a 0.27 rad inter-frame step from zero; see the next test). The default
    motion freeze (the Gaussians settle for 20 % of the iterations before the motions move) is
    off: it serves an init within a few degrees, and from 10 deg the Gaussians settle to the
    wrong axis first (door measured 7.3 deg with it)."""
    parts, res, gt = _run(synth_capture("cabinet", **TINY), iterations=700, iter_judge=200, use_normal=False,
                          use_motion=False, lambda_depth=0.0, joint_init="init", frame_warmup_frac_init=0.3,
                          motion_freeze_frac=0.0)
    assert res.kept == [1, 2]
    for k, pm in zip(res.kept, res.parts):
        assert axis_angle_deg(parts[k - 1].direction, gt[k]["axis_direction"]) == pytest.approx(10.0, abs=1e-6)
        assert axis_angle_deg(pm.direction, gt[k]["axis_direction"]) < (1.0 if k == 1 else 4.0), (k, pm.direction)
        assert pm.motion_type == gt[k]["motion_type"]


def test_frame0_anchors_joint_values(synth_capture):
    """Sensor-noise cabinet (30 frames), true joints and axes 2 deg off as the init: with frame 0
    in half of the sampled pairs (OptimConfig.frame0_share, the default) the drawer's 11 frames
    at rest stay at rest (mean offset under 0.05 cm; measured -0.01, and -0.28 cm with frame 0
    drawn like any frame) and its per-frame slide error stays under 0.1 cm (0.035; 0.28 without);
    the door's one rest frame within 0.25 deg (0.10; 0.40 without)."""
    cap = synth_capture("cabinet", frames=30, width=128, height=96, depth="sensor")
    _, res, gt = _run(cap, perturb_deg=2.0, iterations=600, iter_judge=300)
    assert res.kept == [1, 2]
    for k, pm in zip(res.kept, res.parts):
        rot = gt[k]["motion_type"] == "R"
        truth = np.asarray(gt[k]["rotation"] if rot else gt[k]["translation"])
        s = np.sign(np.dot(pm.direction, gt[k]["axis_direction"]))
        err = s * np.asarray(pm.phi if rot else pm.alpha) - truth  # [N] rad or m
        rest = np.flatnonzero(np.abs(truth) < 1e-9)[1:]
        assert len(rest) >= 1
        if rot:
            assert abs(np.degrees(err[rest].mean())) < 0.25, np.degrees(err[rest])
        else:
            assert abs(err[rest].mean()) < 5e-4 and np.abs(err).mean() < 1e-3, (err[rest], np.abs(err).mean())


def test_zero_joints_prune_static_part_and_classify(synth_capture):
    """Full losses from zero joint values (paper Sec. 5.4) and a mis-segmented static box:
    door R, drawer T, the box pruned; the door's axis back under 1.5 deg, the drawer's
    slide direction under 3.5 deg (from 10; see the previous test; measured 3.00-3.03 over
    four runs with the 0.05-radius motion-loss cap: the threaded rasteriser's sums are not
    bit-reproducible, so a 3.0 bound failed CI once at 3.004); the door's final angle
    within 0.1 rad of the truth. The box's drift (it may pass alpha_min) explains none of its
    loss (its tracks are static), the door's slide none of the door's, the drawer's
    rotation none of the drawer's: under 5 % each (measured -31 %, -0.3 %, 0.4 %), against
    over 30 % for the true motions (76 %, 51 %); the decision needs 20 %."""
    _, res, gt = _run(synth_capture("cabinet", **TINY), box=(4, 4, 24, 20), iterations=600, iter_judge=200,
                      joint_init="zero", joint_param="increments")
    ev = res.stats["judge"]
    assert ev["3"]["motion"] < 0.05 and ev["1"]["T"] < 0.05 and ev["2"]["R"] < 0.05, ev
    assert ev["1"]["R"] > 0.3 and ev["2"]["T"] > 0.3, ev
    assert res.judged[3] is None and 3 not in res.kept
    assert res.kept == [1, 2]
    assert [pm.motion_type for pm in res.parts] == ["R", "T"]
    assert int((res.scene.part == 0).sum()) > 0 and set(res.scene.part.unique().tolist()) == {0, 1, 2}
    for k, pm in zip(res.kept, res.parts):
        assert axis_angle_deg(pm.direction, gt[k]["axis_direction"]) < (1.5 if k == 1 else 3.5)
    door = res.parts[0]
    sign = np.sign(door.direction @ np.asarray(gt[1]["axis_direction"]))
    assert abs(sign * door.phi[-1] - gt[1]["rotation"][-1]) < 0.1


def test_liftchair_is_helical_rt(synth_capture):
    """Lift chair (turns and rises, coupled) from joint values 10 % short of the truth and a
    10 deg tilted axis (the default: absolute per-frame joints from the init's): RT with the
    true pitch within 15 %; its rotation and its rise each explain over 30 % of the loss left
    without them (the decision needs 0.2); the final turn closer to the truth than it started."""
    _, res, gt = _run(synth_capture("liftchair", **TINY), joint_scale=0.9, iterations=500, iter_judge=250,
                      frame_warmup_frac_init=0.3, motion_freeze_frac=0.0)  # from a 10 deg axis error: small
    # motions first, and no motion freeze (see the rend-only test; axis measured 3.8 deg with it)
    (pm,) = res.parts
    assert pm.motion_type == "RT"
    ev = res.stats["judge"]["1"]
    assert ev["R"] > 0.3 and ev["T"] > 0.3, ev  # both components explain the chair's loss
    assert pm.pitch is not None and pm.pitch == pytest.approx(gt[1]["pitch"], rel=0.15)
    assert axis_angle_deg(pm.direction, gt[1]["axis_direction"]) < 3.0
    sign = np.sign(pm.direction @ np.asarray(gt[1]["axis_direction"]))
    start, end = 0.1 * abs(gt[1]["rotation"][-1]), abs(sign * pm.phi[-1] - gt[1]["rotation"][-1])
    assert end < 0.7 * start, (pm.phi[-1], gt[1]["rotation"][-1])  # measured 0.156 -> 0.087 rad: absolute
    # per-frame joints correct a joint-wide scale error only slowly (each frame moves when sampled)


def test_parts_too_small_to_render_keep_the_init_motion():
    """keep_small_parts: a retained part under min_px frame-0 pixels (capture resolution) gets
    the init's motion back, a larger one keeps the optimised motion; the ids are recorded.
    small_part_ids: the init's parts under min_px (strictly)."""
    from types import SimpleNamespace

    from video2sim.initialise import PartMotion
    from video2sim.optimise.pipeline import keep_small_parts, small_part_ids

    n = 5
    lab = np.zeros((40, 50), np.int32)
    lab[:20, :20] = 1  # 400 px
    lab[30:35, 30:40] = 3  # 50 px; init part 2 was pruned

    def pm(tag):
        return PartMotion("R", np.array([0, 0, 1.0]), np.zeros(3) + tag, np.linspace(0, 1, n), np.zeros(n), None, 0.2)

    init = SimpleNamespace(labels=[lab] * n, parts=[pm(1), pm(2), pm(3)])
    res = SimpleNamespace(kept=[1, 3], parts=[pm(10), pm(30)], stats={})
    keep_small_parts(init, res, min_px=64 * 4)
    assert res.parts[0].point[0] == 10 and res.parts[1].point[0] == 3
    assert res.stats["init_motion"] == [2]
    assert small_part_ids(init, 64 * 4) == {2, 3} and small_part_ids(init, 50) == {2}  # (the judge keeps their type)


def test_analyze_passes_the_optimisation_options_through(monkeypatch, tmp_path):
    """`video2sim analyze` hands --iterations, --seed and the ablation flags to the
    optimisation's config overrides (the bench compares seeds to see the run-to-run spread)."""
    from pathlib import Path
    from types import SimpleNamespace

    import video2sim.optimise.pipeline as pipeline
    from video2sim.cli import main

    seen = {}

    def fake(capture, out, preset_name, progress, init_cfg, **overrides):
        seen.update(overrides, preset=preset_name)
        return None, SimpleNamespace(parts=[])

    monkeypatch.setattr(pipeline, "analyze_full", fake)
    sample = Path(__file__).resolve().parents[1] / "samples" / "cabinet"
    rc = main(["analyze", str(sample), "--out", str(tmp_path / "a"), "--iterations", "7", "--seed", "3",
               "--no-motion-loss", "--no-depth-loss", "--quiet"])
    assert rc == 0
    assert seen["iterations"] == 7 and seen["seed"] == 3 and seen["use_motion"] is False and seen["use_rend"] is True
    assert seen["lambda_depth"] == 0.0 and seen["lambda_depth_mono"] is None
    assert seen["preset"] == "fast"


def test_monocular_like_depth_takes_the_monocular_settings():
    """for_depth: at the bench's sensor spreads (<= 0.0094) the configuration is unchanged; at
    the monocular ones (>= 0.013) the axis point learns at lr_point_mono, the polish is off and
    the depth loss on; the paper preset keeps its own learning rate (and has no polish and no
    depth loss)."""
    from video2sim.optimise.config import for_depth

    fast = preset("fast")
    assert for_depth(fast, 0.0094) == fast and for_depth(fast, None) == fast
    mono = for_depth(fast, 0.013)
    assert mono.lr_point == pytest.approx(1e-3) and fast.lr_point == pytest.approx(4e-3)
    assert fast.polish_axes and not mono.polish_axes
    assert fast.lambda_depth == 0.0 and mono.lambda_depth == pytest.approx(100.0)
    paper = preset("paper")
    assert for_depth(paper, 0.03).lr_point == paper.lr_point and not for_depth(paper, 0.03).polish_axes
    assert for_depth(paper, 0.03).lambda_depth == 0.0


def test_a_held_slide_keeps_its_direction(synth_capture):
    """hold_direction (a slide the init fitted to its tracks' pixels, slide_fit.py): the drawer's
    direction, 3 deg off, comes out as it went in (to 1e-6) while the door's axis is optimised
    (moves by more than 0.01 deg), and the drawer's slide values are still fitted."""
    cap = load_transforms(synth_capture("cabinet", **TINY))
    parts, labels, tracks, gt = gt_state(cap, 3.0, 0.02, seed=1)
    alpha_in = parts[1].alpha.copy()
    cfg = preset("fast", downscale=2, iterations=200, iter_judge=100, motion_freeze_frac=0.0)  # drawer explains 0.24
    res = optimise(load_frames(cap, labels, 2), parts, tracks, cfg, progress=False, hold_direction=frozenset({2}))
    assert res.kept == [1, 2] and [pm.motion_type for pm in res.parts] == ["R", "T"]
    unit = [np.asarray(pm.direction) / np.linalg.norm(pm.direction) for pm in parts]
    assert np.allclose(res.parts[1].direction, unit[1], atol=1e-6)
    assert axis_angle_deg(res.parts[0].direction, unit[0]) > 0.01
    assert np.abs(res.parts[1].alpha - alpha_in).max() > 1e-4


def test_depth_loss_values():
    """losses.depth_loss: the mean relative error over pixels with observed depth and rendered
    alpha over 0.5, each capped at trunc; zero (with a gradient path) where nothing counts."""
    from video2sim.optimise.losses import depth_loss

    alpha = torch.tensor([[1.0, 0.8, 0.2], [1.0, 1.0, 1.0]])
    depth = torch.tensor([[2.1, 1.6, 0.4], [1.0, 3.0, 5.0]], requires_grad=True)  # sum of w z
    obs = torch.tensor([[2.0, 2.0, 2.0], [0.0, 2.0, 2.0]])
    # counted: (0,0) |2.1 - 2| / 2 = 0.05; (0,1) |2.0 - 2| = 0; (1,1) 0.5 -> cap 0.05; (1,2) 1.5 -> 0.05
    loss = depth_loss(depth, alpha, obs, trunc=0.05)
    assert float(loss) == pytest.approx(0.15 / 4, abs=1e-6)
    loss.backward()
    assert depth.grad[0, 0] > 0 and depth.grad[1, 1] == 0 and depth.grad[0, 2] == 0  # capped / uncounted: no pull
    assert float(depth_loss(depth, alpha * 0.1, obs)) == 0.0


def test_perturbed_axis_recovered_with_the_depth_loss_only(synth_capture):
    """The depth loss reaches the motions: the cabinet's axes tilted 10 deg and moved 2 cm, with
    L_depth alone (no rendering, normal or motion loss; the settings of the L_rend-only test
    above) the door's axis comes back under 2 deg and the drawer's slide under 6 deg
    (measured 1.03 and 4.09; L_rend alone: under 1 and 3.6)."""
    parts, res, gt = _run(synth_capture("cabinet", **TINY), iterations=700, iter_judge=200, use_rend=False,
                          use_normal=False, use_motion=False, lambda_depth=100.0, joint_init="init",
                          frame_warmup_frac_init=0.3, motion_freeze_frac=0.0, explain_min=-1.0, explain_min_init=-1.0)
    # (the type decision weighs the rendering, normal and motion losses, all off here: it keeps both parts)
    assert res.kept == [1, 2]
    for k, pm in zip(res.kept, res.parts):
        assert axis_angle_deg(parts[k - 1].direction, gt[k]["axis_direction"]) == pytest.approx(10.0, abs=1e-6)
        assert axis_angle_deg(pm.direction, gt[k]["axis_direction"]) < (2.0 if k == 1 else 6.0), (k, pm.direction)


def test_a_part_too_small_to_judge_keeps_its_init_type(synth_capture):
    """A part in ``unjudged`` (pipeline.small_part_ids: a few dozen pixels at the render
    resolution, faucet_sensor_s2's lever, whose motion explained 0.105 of its loss and was
    pruned) keeps the init's type at iter_judge. The mis-segmented static box of the test
    above, given as unjudged: the judgement itself still decides "not a motion part"
    (recorded as "decided"), but the part is kept with the type it came with; the door and
    drawer are judged as before."""
    cap = load_transforms(synth_capture("cabinet", **TINY))
    parts, labels, tracks, gt = gt_state(cap, 10.0, 0.02, seed=1, extra_static_box=(4, 4, 24, 20))
    cfg = preset("fast", downscale=1, iterations=220, iter_judge=200, joint_init="zero", joint_param="increments")
    res = optimise(load_frames(cap, labels, 1), parts, tracks, cfg, progress=False, unjudged=frozenset({3}))
    ev = res.stats["judge"]
    assert ev["3"]["decided"] is None and ev["3"]["unjudged"], ev["3"]
    assert res.judged[3] == parts[2].motion_type and 3 in res.kept
    assert (res.judged[1], res.judged[2]) == ("R", "T") and not ev["1"]["unjudged"]
