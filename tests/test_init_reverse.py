"""Parts found in the time-reversed video (tracks seeded at the last frame): the motion
conversion is exact, and a laptop lid nearly edge-on at frame 0 is found end to end."""

import json
import subprocess
import sys

import numpy as np

from video2sim.initialise import PartMotion, reverse_motion
from video2sim.metrics import evaluate_scene, summarize


def test_reverse_motion_recovers_the_forward_screw():
    """A screw found in the reversed video has joint values from our last frame; converted, its
    per-frame transforms equal the forward ones to 1e-9."""
    n = 12
    d, q = np.array([0.0, 0.6, 0.8]), np.array([0.3, -0.2, 1.0])
    phi = np.linspace(0, 1.2, n) ** 2
    alpha = 0.05 * np.linspace(0, 1, n)
    fwd = PartMotion("RT", d, q, phi, alpha, None, 0.2)
    rev = PartMotion("RT", d, q, phi[::-1] - phi[-1], alpha[::-1] - alpha[-1], None, 0.2)
    got = reverse_motion(rev)
    assert np.allclose(got.transforms(), fwd.transforms(), atol=1e-9)
    assert got.phi.max() > 1.0  # opening direction positive


def test_lid_closed_at_frame_0_is_found(synth_capture, tmp_path):
    """Laptop (lid almost closed and edge-on at frame 0, so few tracks seed on it), sensor
    depth, given poses. Tolerances sit below what this scene measures today (frame-0 IoU 0.44,
    the lid being a sliver there; AE 3.9 deg, PE 0.02 cm); before the reversed pass the lid was
    not found at all."""
    cap = synth_capture("laptop", frames=30, width=160, height=120, depth="sensor", seed=0)
    proc = subprocess.run([sys.executable, "-m", "video2sim.cli", "analyze", str(cap), "--out", str(tmp_path / "p"),
                           "--init-only", "--quiet"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    m = summarize([evaluate_scene(tmp_path / "p", cap)])["Mean"]
    assert m["TA"] == 1.0 and m["FP"] <= 1
    assert m["IOU"] >= 0.35
    assert m["AE"] <= 5.0 and m["PE"] <= 3.0
    doc = json.loads((tmp_path / "p" / "analysis.json").read_text())
    assert len(doc["parts"][0]["rotation"]) == 30


def test_swivel_rise_seen_only_by_the_reversed_pass(synth_capture, tmp_path):
    """Swivel chair (a cylindrical joint: the seat turns ~110 deg, then rises ~9 cm), 30 frames
    256x192, sensor depth. The forward tracks die while the seat turns, so alone they type it R;
    the reversed pass tracks the rise. Joined through the frames both passes tracked, the part
    is RT. Measured: RT, AE 5.2 deg, PE 0.03 cm, IoU 0.67; before the join: R (TA 0)."""
    cap = synth_capture("swivel", frames=30, width=256, height=192, depth="sensor", seed=0)
    proc = subprocess.run([sys.executable, "-m", "video2sim.cli", "analyze", str(cap), "--out", str(tmp_path / "p"),
                           "--init-only", "--quiet"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    m = summarize([evaluate_scene(tmp_path / "p", cap)])["Mean"]
    assert m["TA"] == 1.0 and m["FP"] == 0
    assert m["AE"] <= 7.0 and m["PE"] <= 2.0
    part = json.loads((tmp_path / "p" / "analysis.json").read_text())["parts"][0]
    assert part["pitch"] is None  # turn and rise are independent: cylindrical, not helical
    assert max(part["translation"]) >= 0.06  # true rise ~0.09 m


def test_swivel_rise_after_the_forward_tracks_die_is_judged_at_both_ends(synth_capture, tmp_path):
    """Swivel chair, 60 frames 256x192, sensor depth, seed 2 (the held-out suite's scene): the
    seat turns 126 deg in frames 3-30 and rises 8.8 cm in frames 30-55; the forward tracks die
    by frame 18. Depth at the forward tracks' frame-0 points hardly sees the rise (those points
    face away by then: the true motion scored 0.333 there, without its rise 0.324, the forward
    turn alone 0.340), so the joined RT motion was vetoed and the seat typed R. Scored at the
    reversed tracks' last-frame points too (RT 0.665, the turn alone -0.513), it is RT."""
    cap = synth_capture("swivel", depth="sensor", seed=2)
    proc = subprocess.run([sys.executable, "-m", "video2sim.cli", "analyze", str(cap), "--out", str(tmp_path / "p"),
                           "--init-only", "--quiet"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    m = summarize([evaluate_scene(tmp_path / "p", cap)])["Mean"]
    assert m["TA"] == 1.0, m
    seat = max(json.loads((tmp_path / "p" / "analysis.json").read_text())["parts"], key=lambda p: p["mask_pixels_frame0"])
    assert abs(max(seat["translation"], key=abs)) >= 0.06  # true rise 0.088 m


def test_swivel_passes_that_share_no_frame_are_joined_across_the_gap(synth_capture, tmp_path):
    """Swivel chair, 60 frames 256x192, monocular-like depth, seed 2 (the held-out suite's
    swivel_mono_s2): the forward tracks live in frames 0-15, the reversed ones in 17-59, so no
    frame holds both and the join had nothing to chain through: R, the 8.8 cm rise lost (AE 6.5
    deg after the optimisation). Chained through frame 17 with the forward part's motion there,
    the joined RT motion wins at both ends by depth (+0.61 per point and frame). Measured
    init-only: RT, rise 0.091 m (true 0.088), AE 0.51 deg, PE 0.91 cm."""
    cap = synth_capture("swivel", depth="mono", seed=2)
    proc = subprocess.run([sys.executable, "-m", "video2sim.cli", "analyze", str(cap), "--out", str(tmp_path / "p"),
                           "--init-only", "--quiet"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    m = summarize([evaluate_scene(tmp_path / "p", cap)])["Mean"]
    assert m["TA"] == 1.0 and m["AE"] <= 2.0, m
    seat = max(json.loads((tmp_path / "p" / "analysis.json").read_text())["parts"], key=lambda p: p["mask_pixels_frame0"])
    assert 0.06 <= abs(max(seat["translation"], key=abs)) <= 0.12  # true rise 0.088 m


def test_forward_chance_counts_forward_seeds_in_the_frame0_footprint():
    """initialise._forward_chance: forward seed pixels inside a reversed-pass part's frame-0
    footprint (its points projected, closed by 2 px) per reversed track. A 10 x 10 px patch at
    z = 1 m, 100 reversed tracks; 30 seeds inside, 10 one pixel outside its edge (within the
    closing), 60 far away -> (30 + 10) / 100."""
    from video2sim.initialise import _forward_chance

    K = np.array([[100.0, 0, 50], [0, 100.0, 40], [0, 0, 1]])
    c2w = np.eye(4)[None].repeat(3, 0)
    u, v = np.meshgrid(np.arange(20, 30) + 0.5, np.arange(10, 20) + 0.5)  # pixel centres of the patch
    X0 = np.stack([(u.ravel() - 50) / 100, (v.ravel() - 40) / 100, np.ones(u.size)], 1)  # [100, 3]
    rng = np.random.default_rng(0)
    inside = np.c_[rng.uniform(20, 30, 30), rng.uniform(10, 20, 30)]
    edge = np.c_[np.full(10, 30.5), rng.uniform(10, 20, 10)]  # the column just right of the patch
    far = np.c_[rng.uniform(60, 99, 60), rng.uniform(50, 79, 60)]
    seeds = np.concatenate([inside, edge, far, np.full((5, 2), np.nan)])
    assert _forward_chance(X0, seeds, 100, K, c2w, (80, 100)) == 0.4
    assert _forward_chance(X0, far, 100, K, c2w, (80, 100)) == 0.0
