import os

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))  # the repository


@pytest.fixture(scope="session")
def phone_clip(tmp_path_factory):
    """A 4 s 720p run-up rendered with phone defects, and its truth."""
    from engine.synth.video import preset, read_truth, render_video

    path = str(tmp_path_factory.mktemp("clips") / "phone.mp4")
    cfg = preset("phone", width=1280, height=720, seconds=4.0, profile="runup", max_rev_per_s=8.0, seed=11)
    render_video(path, cfg)
    return path, cfg, read_truth(path + ".truth.csv")
