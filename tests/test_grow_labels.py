"""Frame-0 labels grown from themselves (segment.grow_labels): a plain part with tracks on a
fraction of it is labelled whole."""

from video2sim.analyze import InitConfig, run_init, write_analysis
from video2sim.capture import load_transforms
from video2sim.metrics import evaluate_scene


def test_plain_fridge_doors_are_labelled_beyond_their_tracks(synth_capture, tmp_path):
    """Black fridge (three plain doors opening one after another), 40 frames 256x192, sensor
    depth, given poses. Few tracks seed on the doors, and frame_labels tests only pixels within
    15 px of them. Measured: door_l / door_r frame-0 IoU 0.838 / 0.924 with grow_rounds = 2,
    0.735 / 0.465 with grow_rounds = 0; the freezer (0.535) does not change."""
    cap_dir = synth_capture("fridge", frames=40, width=256, height=192, depth="sensor", seed=0)
    res = run_init(load_transforms(cap_dir), InitConfig(), progress=False)
    write_analysis(res, tmp_path / "p", capture=cap_dir)
    iou = {p["name"]: p["iou"] for p in evaluate_scene(tmp_path / "p", cap_dir)["parts"]}
    assert iou["door_l"] >= 0.80 and iou["door_r"] >= 0.85, iou
