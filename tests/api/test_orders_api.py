"""POST /v1/order-spectra and the overlay, end to end on a real server.

Acceptance: a rendered video is tracked by the service (with an overlay), an
accelerometer is synthesised from the video's *true* shaft angle (orders 1,
2.5 and 7.3), and the order job that takes its speed from the video job's
``job_id`` recovers those orders within one resolution bin.
"""

from __future__ import annotations

import io
import json
import os

import numpy as np
import pytest

from tests.server import Server, assert_problem, wait_job

ORDERS = {1.0: 1.0, 2.5: 0.5, 7.3: 0.3}
FS = 5000.0


@pytest.fixture(scope="module")
def osrv(tmp_path_factory):
    srv = Server(str(tmp_path_factory.mktemp("svc_orders") / "data"), "--max-upload-mb", "8")
    yield srv
    srv.stop()


@pytest.fixture(scope="module")
def steady(tmp_path_factory):
    from engine.synth.video import preset, render_video

    path = str(tmp_path_factory.mktemp("orders_clip") / "steady.mp4")
    cfg = preset("phone", width=1280, height=720, seconds=6.0, profile="steady", max_rev_per_s=8.0, seed=21)
    render_video(path, cfg)
    return path, cfg


def _npy(arr) -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.asarray(arr))
    return buf.getvalue()


def _post_orders(srv, signal: bytes, params, name="acc.npy", extra=None):
    files = {"signal": (name, signal, "application/octet-stream"),
             "params": (None, params if isinstance(params, (bytes, str)) else json.dumps(params), "application/json")}
    files.update(extra or {})
    return srv.client.post("/v1/order-spectra", files=files)


def _accelerometer(cfg, start_s: float = 0.0) -> np.ndarray:
    """Orders locked to the true shaft angle; sample 0 at video time ``start_s``."""
    from engine.synth.video import scene_params

    theta = scene_params(cfg).profile.angle_rad(start_s + np.arange(int((cfg.seconds - start_s) * FS)) / FS)
    x = sum(a * np.sin(o * theta) for o, a in ORDERS.items())
    return x + 0.01 * np.random.default_rng(0).standard_normal(theta.size)


def _check_peaks(spec: dict) -> None:
    orders, amp, res = np.asarray(spec["orders"]), np.asarray(spec["amplitude"]), spec["resolution_orders"]
    for o, a in ORDERS.items():
        near = np.flatnonzero(np.abs(orders - o) <= 3 * res)
        k = near[np.argmax(amp[near])]
        assert abs(orders[k] - o) <= res, (o, orders[k], res)
        assert amp[k] > 0.5 * a / np.sqrt(2)


def test_video_job_speed_drives_order_spectrum(osrv, steady):
    import cv2

    clip, cfg = steady
    r = osrv.client.post("/v1/videos", params={"readout_s": 0.6 / cfg.fps, "overlay": "true"},
                         content=open(clip, "rb").read(), headers={"Content-Type": "video/mp4"})
    assert r.status_code == 202, r.text
    video = r.json()
    acc = _npy(_accelerometer(cfg))
    params = {"fs": FS, "max_order": 10, "resolution": 0.1, "speed": {"job_id": video["id"]}}

    # while the video job is queued or running: 409, nothing kept
    before = osrv.uploads()
    early = _post_orders(osrv, acc, params)
    if early.status_code != 202:
        body = assert_problem(early, 409)
        assert "speed-job-not-finished" in body["type"] and early.headers.get("retry-after")
        assert osrv.uploads() == before
        assert_problem(osrv.client.get(f"/v1/jobs/{video['id']}/overlay.mp4"), 409)

    vdone = wait_job(osrv, video["id"], timeout=120)
    assert vdone["status"] == "succeeded", vdone

    r = _post_orders(osrv, acc, params)
    assert r.status_code == 202, r.text
    job = r.json()
    assert job["kind"] == "orders" and r.headers["location"] == f"/v1/jobs/{job['id']}"
    assert job["params"]["speed"]["job_id"] == video["id"] and job["input"]["filename"] == "acc.npy"
    done = wait_job(osrv, job["id"])
    assert done["status"] == "succeeded", done
    assert done["progress"]["done"] == done["progress"]["total"]
    # an order job has no speed table (its video job has)
    assert "no-csv" in assert_problem(osrv.client.get(f"/v1/jobs/{job['id']}/result.csv"), 404)["type"]
    assert osrv.client.get(f"/v1/jobs/{video['id']}/result.csv").status_code == 200

    r = osrv.client.get(f"/v1/jobs/{job['id']}/result")
    assert r.status_code == 200 and r.headers["content-type"].startswith("application/json")
    from engine.orders.models import OrderSpectrumResult

    spec = OrderSpectrumResult.model_validate(r.json()).model_dump()
    assert spec["speed_source"] == "ias" and spec["meta"]["speed_job_id"] == video["id"]
    assert spec["resolution_orders"] == pytest.approx(0.1)
    _check_peaks(spec)
    r = osrv.client.get(f"/v1/jobs/{job['id']}/plot.png")
    assert r.status_code == 200 and r.content.startswith(b"\x89PNG\r\n\x1a\n")
    assert_problem(osrv.client.get(f"/v1/jobs/{job['id']}/overlay.mp4"), 404)  # an order job has none

    # an accelerometer started 0.5 s into the video: t_acc = t_video - 0.5
    late = {**params, "speed": {"job_id": video["id"], "time_offset_s": -0.5}}
    r = _post_orders(osrv, _npy(_accelerometer(cfg, start_s=0.5)), late)
    assert r.status_code == 202, r.text
    assert wait_job(osrv, r.json()["id"])["status"] == "succeeded"
    spec = osrv.client.get(f"/v1/jobs/{r.json()['id']}/result").json()
    assert spec["meta"]["speed_span_s"][0] < 0
    _check_peaks(spec)

    # the overlay that was asked for at submission
    r = osrv.client.get(f"/v1/jobs/{video['id']}/overlay.mp4")
    assert r.status_code == 200 and r.headers["content-type"] == "video/mp4", r.text[:300]
    path = os.path.join(osrv.data_dir, "overlay-check.mp4")
    with open(path, "wb") as fh:
        fh.write(r.content)
    cap = cv2.VideoCapture(path)
    n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    ok, frame = cap.read()
    cap.release()
    assert ok and frame.ndim == 3 and n >= 0.9 * vdone["progress"]["total"], n

    # a deleted video job no longer serves as a speed source; the order job it fed keeps its result
    assert osrv.client.delete(f"/v1/jobs/{video['id']}").status_code == 204
    before = osrv.uploads()
    body = assert_problem(_post_orders(osrv, acc, params), 404)
    assert "speed-job-not-found" in body["type"]
    assert osrv.uploads() == before
    assert osrv.client.get(f"/v1/jobs/{job['id']}/result").status_code == 200


def _steady_profile(seconds=4.0, rev_per_s=10.0):
    t = np.linspace(0.0, seconds, 41)
    return t, np.full_like(t, rev_per_s)


def test_profile_speed_csv_signal(osrv):
    t_p, v_p = _steady_profile()
    t = np.arange(int(4.0 * FS)) / FS
    x = np.sin(2 * np.pi * 3.0 * 10.0 * t)  # order 3 at 10 rev/s
    csv = "t,x,y\n" + "\n".join(f"{a:.6f},{b:.8f},0" for a, b in zip(t, x))
    params = {"fs": FS, "column": 1, "max_order": 8, "resolution": 0.25,
              "speed": {"t_s": t_p.tolist(), "rev_per_s": v_p.tolist()}}
    r = _post_orders(osrv, csv.encode(), params, name="run.csv")
    assert r.status_code == 202, r.text
    done = wait_job(osrv, r.json()["id"])
    assert done["status"] == "succeeded", done
    spec = osrv.client.get(f"/v1/jobs/{done['id']}/result").json()
    orders, amp = np.asarray(spec["orders"]), np.asarray(spec["amplitude"])
    assert abs(orders[np.argmax(amp)] - 3.0) <= spec["resolution_orders"]
    assert spec["speed_source"] == "profile" and spec["meta"]["signal"] == "run.csv"
    # an order job is listed under its kind
    listed = osrv.client.get("/v1/jobs", params={"kind": "orders"}).json()["jobs"]
    assert done["id"] in [j["id"] for j in listed]


def test_issue15_options_and_the_waveform_table(osrv):
    """The order job takes the CLI's options (one OrderParams): volts at 100 mV/g, a fixed 120 Hz
    sinusoid stated as a line, dB re 1e-6, peak hold; its result says its units and finds the
    line, and GET waveform.csv gives order 3 as the analytic component, in g."""
    t_p = np.linspace(0.0, 4.0, 41)
    v_p = 8.0 + 3.0 * t_p  # 8 -> 20 rev/s: the sinusoid stays a fixed line, order 3 moves 24 -> 60 Hz
    t = np.arange(int(4.0 * FS)) / FS
    theta = 8.0 * t + 1.5 * t**2
    g = 0.6 * np.cos(2 * np.pi * 3 * theta + 0.5) + 0.4 * np.cos(2 * np.pi * 120.0 * t)
    signal = _npy(0.1 * g)  # volts
    params = {"fs": FS, "max_order": 8, "speed": {"t_s": t_p.tolist(), "rev_per_s": v_p.tolist()},
              "sensitivity": "100mV/g",
              "fixed_hz": [120.0], "db_ref": 1e-6, "average": "peak-hold", "highpass_hz": 2.0,
              "waveform_orders": [3]}
    r = _post_orders(osrv, signal, params, name="volts.npy")
    assert r.status_code == 202, r.text
    done = wait_job(osrv, r.json()["id"])
    assert done["status"] == "succeeded", done
    spec = osrv.client.get(f"/v1/jobs/{done['id']}/result").json()
    assert spec["units"] == "g" and spec["amplitude_unit"] == "dB re 1e-06 g rms" and spec["db_ref"] == 1e-6
    line = spec["freq_map"]["fixed_lines"][0]
    assert line["stated_hz"] == 120.0 and abs(line["freq_hz"] - 120.0) <= 0.25 * spec["freq_map"]["resolution_hz"]
    assert spec["meta"]["average"] == "peak-hold" and spec["meta"]["conditioning"]["highpass_hz"] == 2.0
    w = osrv.client.get(f"/v1/jobs/{done['id']}/waveform.csv")
    assert w.status_code == 200 and w.headers["content-type"].startswith("text/csv")
    lines = w.text.splitlines()
    assert lines[0] == "t_s,order_3"
    table = np.array([[float(v) for v in ln.split(",")] for ln in lines[1:]])
    th = 8.0 * table[:, 0] + 1.5 * table[:, 0] ** 2
    assert np.abs(table[:, 1] - 0.6 * np.cos(2 * np.pi * 3 * th + 0.5)).max() <= 0.005 * 0.6
    # a job without waveform_orders has no table
    plain = {k: v for k, v in params.items() if k not in ("waveform_orders", "fixed_hz")}
    r = _post_orders(osrv, signal, plain, name="volts.npy")
    assert r.status_code == 202, r.text
    plain_job = wait_job(osrv, r.json()["id"])
    assert plain_job["status"] == "succeeded", plain_job
    body = assert_problem(osrv.client.get(f"/v1/jobs/{plain_job['id']}/waveform.csv"), 404)
    assert "waveform_orders" in body["detail"]


def test_signal_column_by_its_header_name(osrv):
    """A column is an index or the header's name; an unknown name fails the job naming it (no 500)."""
    t_p, v_p = _steady_profile()
    t = np.arange(int(4.0 * FS)) / FS
    x = np.sin(2 * np.pi * 3.0 * 10.0 * t)  # order 3 at 10 rev/s, in the column named "acc"
    csv = "t,zero,acc\n" + "\n".join(f"{a:.6f},0,{b:.8f}" for a, b in zip(t, x))
    speed = {"t_s": t_p.tolist(), "rev_per_s": v_p.tolist()}
    r = _post_orders(osrv, csv.encode(), {"fs": FS, "column": "acc", "max_order": 8, "resolution": 0.25, "speed": speed},
                     name="named.csv")
    assert r.status_code == 202, r.text
    done = wait_job(osrv, r.json()["id"])
    assert done["status"] == "succeeded", done
    spec = osrv.client.get(f"/v1/jobs/{done['id']}/result").json()
    orders, amp = np.asarray(spec["orders"]), np.asarray(spec["amplitude"])
    assert abs(orders[np.argmax(amp)] - 3.0) <= spec["resolution_orders"] and amp.max() > 0.5
    r = _post_orders(osrv, csv.encode(), {"fs": FS, "column": "nope", "max_order": 8, "speed": speed}, name="named.csv")
    assert r.status_code == 202, r.text
    bad = wait_job(osrv, r.json()["id"])
    assert bad["status"] == "failed" and "nope" in json.dumps(bad["error"]), bad


def test_tacho_column_wav_signal(osrv):
    from scipy.io import wavfile

    fs, rev = 8000, 12.5
    t = np.arange(int(3.0 * fs)) / fs
    angle = rev * t
    x = 0.5 * np.sin(2 * np.pi * 2.0 * angle)
    tacho = np.where((angle % 1.0) < 0.1, 0.9, -0.9)
    buf = io.BytesIO()
    wavfile.write(buf, fs, (np.column_stack([x, tacho]) * 32767).astype(np.int16))
    r = _post_orders(osrv, buf.getvalue(), {"max_order": 6, "resolution": 0.2,
                                            "speed": {"tacho_column": 1, "pulses_per_rev": 1}}, name="rig.wav")
    assert r.status_code == 202, r.text
    done = wait_job(osrv, r.json()["id"])
    assert done["status"] == "succeeded", done
    spec = osrv.client.get(f"/v1/jobs/{done['id']}/result").json()
    orders, amp = np.asarray(spec["orders"]), np.asarray(spec["amplitude"])
    assert abs(orders[np.argmax(amp)] - 2.0) <= spec["resolution_orders"]
    assert spec["speed_source"] == "tacho" and spec["meta"]["fs_hz"] == fs


def _bad(osrv, status, signal=None, params=None, **kw):
    before = osrv.uploads()
    jobs_before = set(os.listdir(os.path.join(osrv.data_dir, "jobs")))
    signal = _npy(np.zeros(1000)) if signal is None else signal
    params = {"fs": 1000, "speed": {"t_s": [0, 1], "rev_per_s": [5, 5]}} if params is None else params
    body = assert_problem(_post_orders(osrv, signal, params, **kw), status)
    assert osrv.uploads() == before, "a rejected request left an upload behind"
    assert set(os.listdir(os.path.join(osrv.data_dir, "jobs"))) == jobs_before
    return body


def test_client_may_not_name_a_path(osrv):
    body = _bad(osrv, 422, params={"fs": 1000, "speed": {"path": "/etc/passwd"}})
    assert body["errors"][0]["loc"] == ["body", "params", "speed", "path"]
    _bad(osrv, 422, params={"fs": 1000, "speed": {"job_id": "00000000-0000-4000-8000-000000000000",
                                                  "path": "/tmp/x.json"}})


def test_unknown_speed_job(osrv):
    body = _bad(osrv, 404, params={"fs": 1000, "speed": {"job_id": "00000000-0000-4000-8000-000000000000"}})
    assert "speed-job-not-found" in body["type"]
    _bad(osrv, 404, params={"fs": 1000, "speed": {"job_id": "../../etc", "time_offset_s": 1.5}})


@pytest.mark.parametrize("params,loc", [
    ({"fs": -1, "speed": {"t_s": [0, 1], "rev_per_s": [5, 5]}}, ["body", "params", "fs"]),
    ({"fs": 1000, "bogus": 1, "speed": {"t_s": [0, 1], "rev_per_s": [5, 5]}}, ["body", "params", "bogus"]),
    ({"fs": 1000}, ["body", "params", "speed"]),
    ({"speed": {"t_s": [0, 1], "rev_per_s": [5, 5]}}, ["body", "params", "fs"]),  # NPY has no rate
    ({"fs": 1000, "column": 3, "speed": {"t_s": [0, 1], "rev_per_s": [5, 5]}}, ["body", "params", "column"]),
    ({"fs": 1000, "speed": {"tacho_column": 2}}, ["body", "params", "speed", "tacho_column"]),
    ({"fs": 1000, "window": "kaiser", "speed": {"t_s": [0, 1], "rev_per_s": [5, 5]}},
     ["body", "params", "window"]),
    ({"fs": 1000, "sensitivity": "100mA/g", "speed": {"t_s": [0, 1], "rev_per_s": [5, 5]}},
     ["body", "params", "sensitivity"]),
    ({"fs": 1000, "highpass_hz": 500, "speed": {"t_s": [0, 1], "rev_per_s": [5, 5]}},
     ["body", "params", "highpass_hz"]),
    ({"fs": 1000, "fixed_hz": [46, 600], "speed": {"t_s": [0, 1], "rev_per_s": [5, 5]}},
     ["body", "params", "fixed_hz", 1]),
    ({"fs": 1000, "average": "max", "speed": {"t_s": [0, 1], "rev_per_s": [5, 5]}},
     ["body", "params", "average"]),
    ({"fs": 1000, "db_ref": 0, "speed": {"t_s": [0, 1], "rev_per_s": [5, 5]}}, ["body", "params", "db_ref"]),
    ({"fs": 1000, "waveform_orders": [0], "speed": {"t_s": [0, 1], "rev_per_s": [5, 5]}},
     ["body", "params", "waveform_orders", "0"]),
    ({"fs": 1000, "waveform_orders": [1, -2], "speed": {"t_s": [0, 1], "rev_per_s": [5, 5]}},
     ["body", "params", "waveform_orders", "1"]),
    ({"fs": 1000, "waveform_orders": [0.2], "speed": {"t_s": [0, 1], "rev_per_s": [5, 5]}},
     ["body", "params", "waveform_orders"]),
    # steps too fine for the speeds (300..600 rpm) or the time (1 s) they divide
    ({"fs": 1000, "map": True, "map_rpm_step": 1e-6, "speed": {"t_s": [0, 1], "rev_per_s": [5, 10]}},
     ["body", "params", "map_rpm_step"]),
    ({"fs": 1000, "track_orders": [1], "track_time_step_s": 1e-9, "speed": {"t_s": [0, 1], "rev_per_s": [5, 5]}},
     ["body", "params", "track_time_step_s"]),
])
def test_invalid_params(osrv, params, loc):
    body = _bad(osrv, 422, params=params)
    assert any(e["loc"][: len(loc)] == loc for e in body["errors"]), body["errors"]


def test_params_not_json(osrv):
    _bad(osrv, 422, params=b"{fs: 1000")
    _bad(osrv, 422, params=b"[1, 2]")
    _bad(osrv, 422, params=b"\xff\xfe")


def test_bad_signals(osrv):
    import cv2

    _bad(osrv, 422, signal=b"")
    ok, png = cv2.imencode(".png", np.zeros((8, 8, 3), np.uint8))
    _bad(osrv, 415, signal=png.tobytes(), name="x.csv")
    _bad(osrv, 415, signal=os.urandom(4000), name="x.npy")
    _bad(osrv, 422, signal=b"\x93NUMPY" + os.urandom(200), name="x.npy")  # magic, then garbage
    _bad(osrv, 422, signal=_npy(np.array(["a", "b"])))  # not numeric
    _bad(osrv, 422, signal=b"RIFF\x10\x00\x00\x00WAVEjunkjunk")
    _bad(osrv, 422, signal=b"hello\nworld\n" * 10, name="notes.txt")


def test_multipart_shape(osrv):
    before = osrv.uploads()
    assert_problem(osrv.client.post("/v1/order-spectra", content=b"x" * 10,
                                     headers={"Content-Type": "application/octet-stream"}), 415)
    body = assert_problem(osrv.client.post("/v1/order-spectra", files={
        "params": (None, json.dumps({"fs": 1000, "speed": {"t_s": [0, 1], "rev_per_s": [5, 5]}}))}), 422)
    assert body["errors"][0]["loc"] == ["body", "signal"]
    body = assert_problem(osrv.client.post("/v1/order-spectra", files={"signal": ("a.npy", _npy(np.zeros(10)))}),
                           422)
    assert body["errors"][0]["loc"] == ["body", "params"]
    _bad(osrv, 422, extra={"other": (None, "1")})
    assert_problem(osrv.client.post("/v1/order-spectra", content=b"--x\r\ngarbage",
                                     headers={"Content-Type": "multipart/form-data; boundary=x"}), (400, 422))
    assert osrv.uploads() == before


def test_over_limit_signal(osrv):
    big = _npy(np.zeros(1_200_000))  # 9.6 MB > 8 MiB
    body = _bad(osrv, 413, signal=big)
    assert "upload-too-large" in body["type"]


def test_failed_analysis_is_a_failed_job(osrv):
    # valid upload and params, but the speed never overlaps the signal: the job fails with a problem
    params = {"fs": 1000, "speed": {"t_s": [100, 101], "rev_per_s": [5, 5]}}
    r = _post_orders(osrv, _npy(np.random.default_rng(1).standard_normal(4000)), params)
    assert r.status_code == 202, r.text
    done = wait_job(osrv, r.json()["id"])
    assert done["status"] == "failed"
    assert done["error"]["status"] == 422 and "overlap" in done["error"]["detail"]
    assert done["error"]["detail"].endswith("(check speed.time_offset_s)")  # the API's name, not the CLI's flag
    assert_problem(osrv.client.get(f"/v1/jobs/{done['id']}/result"), 409)
