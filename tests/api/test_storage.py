"""A full disk (issue 13 rows 2 and 5) on a real server: the data dir's ``jobs`` and ``uploads``
folders are small tmpfs mounts (root only; skipped otherwise), the SQLite store stays on the
ordinary disk.

* a result write failing with ENOSPC fails the job with a ``storage-full`` problem and removes
  its partial files;
* ``/readyz`` is 503 while the free space is under the reserve (``ORDERTRACK_MIN_FREE_MB``);
* uploads are refused with 507 then, and when the disk fills during an upload;
* all of it recovers once space is freed.
"""

from __future__ import annotations

import errno
import os
import subprocess
import time

import pytest

from tests.server import Server, assert_problem, runup_clip, wait_job

RESERVE_MB = 4


def _mount(path: str, size: str) -> bool:
    os.makedirs(path, exist_ok=True)
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", path], capture_output=True)
    return r.returncode == 0


def _umount(path: str) -> None:
    subprocess.run(["umount", "-l", path], capture_output=True)


def _fill(folder: str, leave: int = 0) -> str:
    """Write a filler file into ``folder`` until only ``leave`` bytes are free (0: until ENOSPC)."""
    import shutil

    path = os.path.join(folder, "filler.bin")
    block = b"\0" * (64 << 10)
    with open(path, "wb") as fh:
        try:
            while shutil.disk_usage(folder).free > leave + len(block):
                fh.write(block)
                fh.flush()
            if not leave:
                while True:
                    fh.write(block)
                    fh.flush()
        except OSError as exc:
            assert exc.errno == errno.ENOSPC, exc
    return path


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    return runup_clip(tmp_path_factory)


@pytest.fixture
def small_disk(tmp_path):
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    data = tmp_path / "data"
    jobs, uploads = str(data / "jobs"), str(data / "uploads")
    mounted = []
    for path, size in ((jobs, "20m"), (uploads, "20m")):
        if not _mount(path, size):
            for p in mounted:
                _umount(p)
            pytest.skip("cannot mount a tmpfs here")
        mounted.append(path)
    srv = None
    try:
        srv = Server(str(data), "--max-upload-mb", "64", env={"ORDERTRACK_MIN_FREE_MB": str(RESERVE_MB)})
        yield srv, jobs, uploads
    finally:
        if srv is not None:
            srv.stop()
        for p in mounted:
            _umount(p)


def _files_under(folder: str) -> list[str]:
    return [os.path.join(d, f) for d, _, files in os.walk(folder) for f in files]


def test_result_write_on_a_full_disk_fails_the_job_as_storage_full(small_disk, clip):
    srv, jobs, uploads = small_disk
    assert srv.client.get("/readyz").status_code == 200
    data = open(clip, "rb").read()
    r = srv.client.post("/v1/videos", content=data, headers={"Content-Type": "video/mp4"})
    assert r.status_code == 202, r.text
    job_id = r.json()["id"]
    filler = _fill(jobs)  # while the job tracks: its results will not fit
    done = wait_job(srv, job_id, timeout=120)
    assert done["status"] == "failed", done
    err = done["error"]
    assert err["type"].endswith("/storage-full") and err["status"] == 507 and err["title"] == "Storage full", err
    assert "removed" in err["detail"] and srv.data_dir not in err["detail"]
    # partial files removed: nothing of the job is left in jobs/ but (empty) folders
    left = [f for f in _files_under(os.path.join(jobs, job_id))]
    assert left == [], left
    assert_problem(srv.client.get(f"/v1/jobs/{job_id}/result"), 409)

    # while the disk is full: not ready, uploads refused with 507 before their body is stored
    r = srv.client.get("/readyz")
    body = assert_problem(r, 503)
    assert "full" in body["detail"] and "MiB free" in body["detail"]
    before = set(os.listdir(uploads))
    body = assert_problem(srv.client.post("/v1/videos", content=data, headers={"Content-Type": "video/mp4"}), 507)
    assert body["type"].endswith("/storage-full")
    assert_problem(srv.client.post("/v1/videos/preview", content=data,
                                   headers={"Content-Type": "application/octet-stream"}), 507)
    assert_problem(srv.client.post("/v1/order-spectra", files={"signal": ("a.csv", b"1\n2\n"),
                                                               "params": (None, "{}")}), 507)
    assert set(os.listdir(uploads)) == before

    # space freed: ready again, the same upload runs to the end
    os.remove(filler)
    assert srv.client.get("/readyz").status_code == 200
    r = srv.client.post("/v1/videos", params={"stages": 1}, content=data, headers={"Content-Type": "video/mp4"})
    assert r.status_code == 202, r.text
    assert wait_job(srv, r.json()["id"], timeout=120)["status"] == "succeeded"


def test_a_job_split_over_the_pool_on_a_full_disk_fails_as_storage_full(small_disk, tmp_path):
    # 240 frames: two chunks, so the job is driven from the server and its result files are
    # written by a pool worker (whose exception comes back without its cause)
    from engine.synth.video import preset, render_video

    srv, jobs, _ = small_disk
    path = str(tmp_path / "two_chunks.mp4")
    render_video(path, preset("phone", width=640, height=360, seconds=8.0, profile="runup", seed=1))
    r = srv.client.post("/v1/videos", content=open(path, "rb").read(), headers={"Content-Type": "video/mp4"})
    assert r.status_code == 202, r.text
    job_id = r.json()["id"]
    filler = _fill(jobs)
    try:
        done = wait_job(srv, job_id, timeout=180)
        assert done["status"] == "failed" and done["error"]["type"].endswith("/storage-full"), done
        assert len(done["chunks"]) == 2, done  # it was split
        assert [f for f in _files_under(os.path.join(jobs, job_id))] == []
    finally:
        os.remove(filler)


def test_disk_filling_up_during_an_upload_is_507_and_leaves_nothing(small_disk, clip):
    srv, jobs, uploads = small_disk
    data = open(clip, "rb").read()
    big = data + b"\0" * (3 << 20)  # a video's first bytes, 3 MiB more (refused before it is probed)
    reserve = RESERVE_MB << 20
    # more than the reserve is free (so the upload is let in), less than the upload needs to stay above it
    filler = _fill(uploads, leave=reserve + (1 << 20))
    before = set(os.listdir(uploads))

    def chunks():  # no Content-Length: the size is not known until the disk is (nearly) full
        for i in range(0, len(big), 1 << 16):
            yield big[i:i + (1 << 16)]

    r = srv.client.post("/v1/videos", content=chunks(), headers={"Content-Type": "video/mp4"})
    assert "content-length" not in r.request.headers
    body = assert_problem(r, 507)
    assert body["type"].endswith("/storage-full")
    assert set(os.listdir(uploads)) == before  # the partial upload is gone
    # with a Content-Length the same upload is refused before a byte of it is stored
    t0 = time.monotonic()
    body = assert_problem(srv.client.post("/v1/videos", content=big, headers={"Content-Type": "video/mp4"}), 507)
    assert "upload of" in body["detail"] and time.monotonic() - t0 < 10
    assert set(os.listdir(uploads)) == before
    # the disk really full: refused at once; and a write's own ENOSPC (no reserve to guard it) is a 507 too
    os.remove(filler)
    filler = _fill(uploads, leave=0)
    assert_problem(srv.client.post("/v1/videos", content=chunks(), headers={"Content-Type": "video/mp4"}), 507)
    assert set(os.listdir(uploads)) == before
    from service.api.problems import Problem
    from service.api.uploads import Sink

    sink = Sink(os.path.join(uploads, "direct.part"), 1 << 30)
    with pytest.raises(Problem) as ei:
        for _ in range(64):
            sink.write(b"\1" * (64 << 10))
        sink.close()
    assert ei.value.status == 507 and ei.value.slug == "storage-full"
    sink.discard()
    assert set(os.listdir(uploads)) == before
    os.remove(filler)
    r = srv.client.post("/v1/videos", params={"stages": 1}, content=data, headers={"Content-Type": "video/mp4"})
    assert r.status_code == 202, r.text
    srv.client.delete(f"/v1/jobs/{r.json()['id']}")
