"""Dense labels from motion hypotheses (segment.hypothesis_labels) on a hand-built scene whose
depth maps are known exactly."""

import numpy as np

from video2sim.segment import SegConfig, hypothesis_labels


def _translation(x: float) -> np.ndarray:
    M = np.eye(4)
    M[0, 3] = x
    return M


def test_agreement_where_the_static_place_is_out_of_view_does_not_label_a_surface_as_a_part():
    """A wall 2 m away fills the view of a camera that pans 0.8 m to the right over 40 frames
    (64x48 px, f 60 px: frame 0's left 24 px leave the view); a box face 1.5 m away, in the
    middle, moves with the camera. The box's motion keeps the wall's points on the wall, where
    they agree with its depth in every frame, while the static hypothesis of the wall's left
    pixels can only agree in the frames that still see them. Those later frames, which see
    nothing of where a static wall point stays, must not outvote static: with them counted,
    every wall pixel of the left 24 columns took the box's label. The box, whose old place
    later frames see through, keeps its label."""
    n, h, w = 40, 48, 64
    K = np.array([[60.0, 0, 32], [0, 60.0, 24], [0, 0, 1]])
    b = np.linspace(0.0, 0.8, n)  # [N] camera and box x, m
    c2w = np.stack([_translation(x) for x in b])  # [N, 4, 4]
    box = np.zeros((h, w), bool)
    box[18:30, 26:38] = True
    depth = np.where(box, 1.5, 2.0).astype(np.float32)  # the same in every frame: the box moves with the camera
    motions = [np.stack([_translation(x) for x in b])]
    lab = hypothesis_labels(0, [depth] * n, K, c2w, motions, np.ones((h, w), bool), SegConfig())
    assert (lab[box] == 1).mean() >= 0.95, (lab[box] == 1).mean()
    assert (lab[:, :18] == 0).all(), (lab[:, :18] == 1).mean()
