"""Per-part, per-frame colour gain and bias (optimise/train.Shading): a part whose brightness
changes from frame to frame (a door turning under fixed lights) is followed by its gain, not
by a wrong pose."""

from __future__ import annotations

import numpy as np
import torch

from video2sim.capture import load_transforms
from video2sim.metrics import axis_angle_deg
from video2sim.optimise import optimise, preset
from video2sim.optimise.gaussians import load_frames
from video2sim.optimise.testing import gt_state
from video2sim.optimise.motion import surfel_normals
from video2sim.optimise.train import Shading
from video2sim.optimise.turned import facing_share


def test_frame_zero_is_the_reference_and_the_change_is_per_part():
    sh = Shading(3, 4, "cpu")
    with torch.no_grad():
        sh.log_gain[1, 2] = torch.log(torch.tensor([0.5, 0.6, 0.7]))
    c = torch.full((3, 3), 0.4)
    part = torch.tensor([0, 1, 2])
    assert torch.equal(sh.apply(c, part, 0), c)
    out = sh.apply(c, part, 3)  # frame 3 = index 2 of the frames after frame 0
    assert torch.allclose(out[1], torch.tensor([0.2, 0.24, 0.28]))
    assert torch.equal(out[0], c[0]) and torch.equal(out[2], c[2])


def _darkening_door(synth_capture):
    """Tiny cabinet, true joints, axes 2 deg off; the door's pixels darken linearly to 0.6 of
    their brightness by the last frame."""
    cap = load_transforms(synth_capture("cabinet", frames=16, width=128, height=96, depth="exact"))
    parts, labels, tracks, gt = gt_state(cap, 2.0, 0.01, seed=1)
    frames = load_frames(cap, labels, 1)
    gain = np.linspace(1.0, 0.6, len(frames))
    for f, g in zip(frames, gain):
        f.image = np.where((f.labels == 1)[..., None], f.image * g, f.image).astype(np.float32)
    cfg = preset("fast", downscale=1, iterations=400, iter_judge=200, use_motion=False, shading=True)
    res = optimise(frames, parts, tracks, cfg, progress=False)
    return cap, res, gt[0], gain


def test_a_darkening_door_is_followed_by_its_gain(synth_capture):
    """With the shading term the door's learnt gain follows the applied one in the frames
    that show its frame-0 surface (mean abs error under 0.05; measured 0.038) and the static
    scene's stays 1 (within 0.01; 0.004); the door's axis, 2 deg off at the start, ends under
    1.3 deg (measured 0.88-1.04 over thread counts; without the term 1.06-1.17, too close to
    the spread to assert the difference). Once the door has turned its front away, its
    frame-0 surfels are culled: no pixel measures its gain, and the prior holds it at 1."""
    cap, res, gt, gain = _darkening_door(synth_capture)
    door = res.parts[res.kept.index(1)]
    sel = res.scene.part == res.kept.index(1) + 1
    means = res.scene.means[sel].detach().numpy().astype(np.float64)
    normals = surfel_normals(res.scene.quats[sel].detach()).numpy().astype(np.float64)
    seen = np.flatnonzero(facing_share(means, normals, door, cap.c2w_cv)[1:] > 0.5)  # frames 1.. -> 0..
    assert len(seen) >= 4
    eff = res.shading.log_gain.detach().exp().mean(-1).numpy()  # [labels, N-1] mean gain over channels
    err_door = np.abs(eff[1, seen] - gain[1:][seen]).mean()
    err_static = np.abs(eff[0] - 1.0).mean()
    ae = axis_angle_deg(door.direction, gt["axis_direction"])
    assert err_door < 0.05 and err_static < 0.01, (eff[1], gain[1:])
    assert ae < 1.3, ae
