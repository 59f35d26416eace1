"""pipeline.merge_tiny_parts: a retained part too small to judge whose frame-0 label touches a
larger part's is merged into it; one alone on the static scene (a faucet lever) is kept."""

from types import SimpleNamespace

import numpy as np
import torch

from video2sim.optimise.pipeline import merge_tiny_parts, relabel


def _setup():
    lab = np.zeros((40, 60), np.int64)
    lab[5:30, 5:30] = 1  # a seat, 625 px
    lab[30:34, 10:20] = 2  # a 40 px sliver along its bottom edge
    lab[5:30, 40:55] = 4  # a door, 375 px
    lab[34:38, 50:53] = 3  # a 12 px lever away from both
    init_res = SimpleNamespace(labels=[lab, lab.copy()], parts=[None] * 4)  # 4 input parts
    kept = [1, 2, 3, 4]  # every input part retained
    gauss = torch.tensor([0, 1, 1, 2, 2, 3, 4, 4, 0])  # Gaussians' result ids
    parts = ["seat", "sliver", "lever", "door"]
    res = SimpleNamespace(scene=SimpleNamespace(part=gauss.clone()), parts=list(parts), trained_parts=None,
                          kept=list(kept), stats={})
    return init_res, res


def test_sliver_merged_into_the_part_it_touches_lever_kept():
    init_res, res = _setup()
    merged = merge_tiny_parts(init_res, res, min_px=256)
    assert merged == {"2": 1}
    assert res.kept == [1, 3, 4] and res.parts == ["seat", "lever", "door"]
    assert res.scene.part.tolist() == [0, 1, 1, 1, 1, 2, 3, 3, 0]  # the sliver's Gaussians are the seat's
    lab = relabel(init_res.labels, res.kept, {int(j): k for j, k in merged.items()})[0]
    assert (lab[30:34, 10:20] == 1).all() and (lab[5:30, 5:30] == 1).all()  # sliver -> seat (new id 1)
    assert (lab[34:38, 50:53] == 2).all() and (lab[5:30, 40:55] == 3).all()  # lever, door renumbered
    assert (lab[init_res.labels[0] == 0] == 0).all()


def test_nothing_below_the_size_touches_a_larger_part():
    init_res, res = _setup()
    assert merge_tiny_parts(init_res, res, min_px=10) == {}  # the sliver (40 px) is no longer tiny
    assert res.kept == [1, 2, 3, 4] and res.scene.part.tolist() == [0, 1, 1, 2, 2, 3, 4, 4, 0]
