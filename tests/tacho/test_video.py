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


@pytest.mark.parametrize("name, codec, vfr", [("gop.mp4", "h264", False), ("gop.avi", "mpeg4", False),
                                              ("vfr.mp4", "h264", True), ("gop.mkv", "hevc", False)])
def test_a_keyed_decode_gives_the_frames_an_opencv_read_gives_from_any_start(tmp_path, name, codec, vfr):
    """iter_luma_keyed starts at the key frame at or before ``start`` (no frame decoded in vain before
    it, where OpenCV's seek decodes at least 16): from a key frame, from inside a group and at the end,
    the same indices, timestamps and Y-plane bytes as iter_frames(luma_plane="uint8") read on from 0."""
    from engine.synth.video import preset, render_video
    from engine.tacho.video import iter_luma_keyed, keyed_luma_agrees, keyframe_indices

    path = str(tmp_path / name)
    render_video(path, preset("phone", width=320, height=240, seconds=3.0, seed=5, codec=codec,
                              vfr_jitter=0.3 if vfr else 0.0, drop_fraction=0.05 if vfr else 0.0))
    crop = crop_for(150, 110, 96, 320, 240)
    linear = list(iter_frames(path, crop, luma_plane="uint8", decode_threads=1))
    n = len(linear)
    keys = keyframe_indices(path)
    assert keyed_luma_agrees(path)
    starts = sorted({0, 1, n - 3} | {int(k) for k in keys[1:3]} | {int(k) + 5 for k in keys[:2] if k + 5 < n})
    for start in starts:
        got = list(iter_luma_keyed(path, crop, start, start + 12))
        want = linear[start:start + 12]
        assert [f.index for f in got] == [f.index for f in want], start
        assert [f.t_s for f in got] == [f.t_s for f in want], start
        for a, b in zip(got, want):
            assert a.image.dtype == np.uint8 and np.array_equal(a.image, b.image), (start, a.index)


def test_keyed_decoding_is_used_only_where_it_agrees_with_opencv(tmp_path, monkeypatch):
    from engine.synth.video import preset, render_video
    from engine.tacho import video

    path = str(tmp_path / "clip.mp4")
    render_video(path, preset("phone", width=320, height=240, seconds=1.0, seed=3))
    assert video.keyed_luma_agrees(path)
    real = video.iter_luma_keyed

    def one_level_off(*args):  # (a build that decoded otherwise, by one grey level somewhere)
        for f in real(*args):
            img = f.image.copy()
            img[0, 0] ^= 1
            yield video.Frame(f.index, f.t_s, img)

    monkeypatch.setattr(video, "iter_luma_keyed", one_level_off)
    video._keyed_luma_agrees.cache_clear()
    assert not video.keyed_luma_agrees(path)
    monkeypatch.setattr(video, "iter_luma_keyed", real)
    video._keyed_luma_agrees.cache_clear()
    assert video.keyed_luma_agrees(path) and not video.keyed_luma_agrees(str(tmp_path / "missing.mp4"))
