import cv2
import numpy as np
import pytest

from engine.errors import InputError
from engine.tacho.video import crop_for, iter_frames, probe, read_timestamps


@pytest.fixture(scope="module")
def numbered_video(tmp_path_factory):
    """An MPEG-4 clip whose frame k shows the value 8*k in a known square."""
    path = str(tmp_path_factory.mktemp("v") / "numbered.avi")
    w = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"MJPG"), 25, (160, 120))
    for k in range(30):
        img = np.full((120, 160, 3), 30, np.uint8)
        img[40:80, 60:100] = 8 * k
        w.write(img)
    w.release()
    return path


def test_probe_reports_metadata(numbered_video):
    info = probe(numbered_video)
    assert (info.width, info.height, info.n_frames) == (160, 120, 30)
    assert abs(info.fps_nominal - 25) < 1e-6


def test_frames_stream_cropped_with_timestamps(numbered_video):
    crop = crop_for(79.5, 59.5, 20, 160, 120)
    frames = list(iter_frames(numbered_video, crop=crop))
    assert len(frames) == 30 and frames[0].image.shape == (20, 20)
    levels = np.array([f.image.mean() * 255 for f in frames])
    np.testing.assert_allclose(levels, 8 * np.arange(30), atol=3)
    np.testing.assert_allclose([f.t_s for f in frames], np.arange(30) / 25, atol=1e-6)


def test_start_gives_the_same_frame_as_a_linear_read(numbered_video):
    linear = [f.image for f in iter_frames(numbered_video)]
    for k in (1, 13, 29):
        first = next(iter_frames(numbered_video, start=k))
        assert first.index == k
        np.testing.assert_array_equal(first.image, linear[k])


def test_variable_frame_rate_timestamps(tmp_path):
    from engine.synth.video import preset, read_truth, render_video

    path = str(tmp_path / "vfr.mp4")
    render_video(path, preset("clean", width=320, height=240, seconds=1.0, vfr_jitter=0.4, drop_fraction=0.1, seed=2))
    truth = read_truth(path + ".truth.csv")
    ts = read_timestamps(path)
    assert len(ts) == len(truth.t_s)
    np.testing.assert_allclose(ts, truth.t_s, atol=1e-3)


@pytest.mark.parametrize("content,name,reason", [
    (b"", "empty.mp4", "empty"),
    (b"hello, this is text\n" * 20, "notes.mp4", "not a video"),
    (bytes(np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8)), "random.mp4", "not a video"),
    (b"\x89PNG\r\n\x1a\n" + b"\0" * 100, "image.png", "not a video"),
])
def test_bad_files_raise_a_clear_error(tmp_path, content, name, reason):
    p = tmp_path / name
    p.write_bytes(content)
    with pytest.raises(InputError, match=reason) as exc:
        probe(str(p))
    assert name in str(exc.value)


def test_truncated_and_missing_files(tmp_path, numbered_video):
    with pytest.raises(InputError, match="no such file"):
        probe(str(tmp_path / "missing.mp4"))
    data = open(numbered_video, "rb").read()
    p = tmp_path / "truncated.avi"
    p.write_bytes(data[:200])
    with pytest.raises(InputError):
        probe(str(p))


def test_the_luma_plane_is_the_luminance_without_the_colour_round_trip(tmp_path, capfd):
    """iter_frames(luma_plane=True) reads the decoder's Y plane: the BT.601 luminance of the colour
    path up to the video range's affine map (Y = 16 + 219 * lum), the same crop and timestamps, and
    OpenCV's "treated as 8UC1" notice does not reach stderr."""
    from engine.synth.video import preset, render_video
    from engine.tacho.video import has_luma_plane

    path = str(tmp_path / "clip.mp4")
    render_video(path, preset("phone", width=640, height=360, seconds=1.0, seed=3))
    assert has_luma_plane(path)
    crop = crop_for(320, 180, 128, 640, 360)
    colour = list(iter_frames(path, crop, stop=10))
    luma = list(iter_frames(path, crop, stop=10, luma_plane=True))
    assert [f.index for f in luma] == [f.index for f in colour] and [f.t_s for f in luma] == [f.t_s for f in colour]
    for a, b in zip(colour, luma):
        assert b.image.shape == a.image.shape == (128, 128) and b.image.dtype == np.float32
        slope, icpt = np.polyfit(a.image.ravel(), b.image.ravel(), 1)
        assert abs(slope - 219 / 255) < 0.03 and abs(icpt - 16 / 255) < 0.02, (slope, icpt)
        assert np.abs(b.image - (16 + 219 * a.image) / 255).max() < 6 / 255  # chroma rounding only
    assert "8UC1" not in capfd.readouterr().err
    assert not has_luma_plane(str(tmp_path / "missing.mp4"))
