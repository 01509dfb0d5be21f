"""The browser page (``GET /``) and the endpoints only the page needs.

- ``GET /`` and ``/static/*``: the single page in ``service/static`` (plain
  HTML, CSS and JavaScript shipped inside the package: no CDN, no build step);
- ``POST /v1/videos/preview``: decode the first frame of an uploaded video and
  locate the rotating screw automatically, without starting a job (the
  upload is streamed to a temporary file in the data dir, deleted afterwards);
- ``GET /v1/jobs/{id}/frames/{index}``: one decoded frame of a video job's
  input (optionally the ROI crop), over which the page draws the fitted
  templates from the result JSON.

:func:`service.api.app.create_app` includes :data:`router` (under ``/v1``) and
:data:`page` (at the root) unless it is built with ``web=False``.
"""

from __future__ import annotations

import base64
import os
import threading
import uuid
from collections import OrderedDict

from fastapi import APIRouter, FastAPI, Path, Query, Request
from fastapi.responses import FileResponse, Response
from fastapi.staticfiles import StaticFiles

from engine.errors import InputError
from engine.tacho.models import Roi

from ...store import JobKind
from ..deps import SettingsDep, StoreDep, job_or_404
from ..problems import Problem, problem_responses
from ..schemas import PREVIEW_MAX_SIDE, VideoPreview
from ..uploads import accept_video_upload, probe_upload

STATIC_DIR = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))), "static")
PREVIEW_JPEG_QUALITY = 85

#: the page-support endpoints (under ``/v1``, with the API key)
router = APIRouter()


def _encode_jpeg(img, max_side: int | None = None) -> bytes:
    import cv2

    if max_side:
        h, w = img.shape[:2]
        k = max_side / max(h, w)
        if k < 1:
            img = cv2.resize(img, (max(1, round(w * k)), max(1, round(h * k))), interpolation=cv2.INTER_AREA)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, PREVIEW_JPEG_QUALITY])
    if not ok:  # pragma: no cover - OpenCV encodes any 8-bit BGR image
        raise InputError("the frame cannot be encoded as JPEG")
    return buf.tobytes()


def preview(path: str, filename: str) -> VideoPreview:
    """Probe, first frame and automatic ROI of a video file (InputError when undecodable)."""
    from engine.tacho.roi import auto_center, default_size
    from engine.tacho.video import iter_frames, probe

    info = probe(path)
    first = next(iter_frames(path, stop=1, gray=False), None)
    if first is None:
        raise InputError(f"{filename}: no decodable video frame")
    jpeg = _encode_jpeg(first.image, PREVIEW_MAX_SIDE)
    size = default_size(info.height)
    roi, why = None, None
    try:
        cx, cy = auto_center(path)
        roi = Roi(center_x=round(float(cx), 2), center_y=round(float(cy), 2), size=size)
    except InputError as exc:  # the reason only: the page lets the user click the screw head
        why = str(exc).replace(path, filename)
    except Exception as exc:  # a decoder failing half way through a damaged file
        why = f"the automatic ROI failed ({type(exc).__name__}); click the screw head"
    return VideoPreview(width=info.width, height=info.height, fps=info.fps_nominal, n_frames=info.n_frames,
                        duration_s=info.duration_s, codec=info.codec,
                        image="data:image/jpeg;base64," + base64.b64encode(jpeg).decode("ascii"),
                        auto_roi=roi, auto_roi_error=why, default_size=size)


_TS_CACHE: OrderedDict = OrderedDict()
_TS_LOCK = threading.Lock()


def _timestamps(path: str):
    """Packet timestamps of a job's input (cached: frame requests come in runs)."""
    from engine.tacho.video import packet_timestamps

    key = (path, os.path.getmtime(path))
    with _TS_LOCK:
        if key in _TS_CACHE:
            _TS_CACHE.move_to_end(key)
            return _TS_CACHE[key]
    ts = packet_timestamps(path)
    with _TS_LOCK:
        _TS_CACHE[key] = ts
        while len(_TS_CACHE) > 8:
            _TS_CACHE.popitem(last=False)
    return ts


def frame_jpeg(path: str, index: int, crop) -> bytes | None:
    """JPEG of frame ``index`` (cropped), or None when the video has no such frame."""
    from engine.tacho.video import open_at

    cap, at = open_at(path, index, _timestamps(path))
    try:
        if at != index or not cap.grab():
            return None
        ok, img = cap.retrieve()
        if not ok or img is None:
            return None
    finally:
        cap.release()
    if crop is not None:
        img = img[crop.y0: crop.y0 + crop.size, crop.x0: crop.x0 + crop.size]
    return _encode_jpeg(img)


@router.post("/videos/preview", response_model=VideoPreview,
             responses=problem_responses(400, 408, 413, 415, 422, 507),
             summary="First frame and automatic ROI of a video, without starting a job",
             openapi_extra={"requestBody": {
                 "required": True,
                 "description": "the raw video bytes (a leading part of a large file is enough when "
                                "its index is at the front)",
                 "content": {"application/octet-stream": {"schema": {"type": "string", "format": "binary"}},
                             "video/*": {"schema": {"type": "string", "format": "binary"}}}}})
async def preview_video(request: Request, settings: SettingsDep):
    # kept as "*.part" in uploads/: removed at start-up should the server die mid-preview
    upload = await accept_video_upload(request, settings, f"preview-{uuid.uuid4()}", multipart=False, keep_part=True)
    try:
        return await probe_upload(upload, preview, upload.filename)
    finally:
        upload.discard()


@router.get("/jobs/{job_id}/frames/{index}", response_class=Response,
            responses={200: {"content": {"image/jpeg": {}}, "description": "the decoded frame (JPEG)"},
                       **problem_responses(404, 422)},
            summary="One decoded frame of a video job's input (optionally cropped to a square)")
def job_frame(store: StoreDep, job_id: str, index: int = Path(ge=0, le=10_000_000),
              center_x: float | None = Query(None, ge=-1e6, le=1e6, description="crop centre x, px"),
              center_y: float | None = Query(None, ge=-1e6, le=1e6, description="crop centre y, px"),
              size: int | None = Query(None, ge=8, le=8192, description="crop side, px")):
    row = job_or_404(store, job_id)
    if row["kind"] != JobKind.VIDEO:
        raise Problem(404, f"job {job_id} is an {row['kind']} job; only video jobs have frames",
                      slug="no-frames", title="No frames")
    path = row.get("input_path")
    if not path or not os.path.exists(path):
        raise Problem(404, f"the input video of job {job_id} is no longer stored", slug="no-frames",
                      title="No frames")
    given = [v is not None for v in (center_x, center_y, size)]
    if any(given) and not all(given):
        raise Problem(422, "center_x, center_y and size go together", slug="validation-error",
                      title="Invalid request parameters",
                      errors=[{"loc": ["query", n], "msg": "give center_x, center_y and size together",
                               "type": "missing"} for n, g in zip(("center_x", "center_y", "size"), given)
                              if not g])
    crop = None
    try:
        if all(given):
            from engine.tacho.video import crop_for, probe

            info = probe(path)
            crop = crop_for(center_x, center_y, size, info.width, info.height)
        jpeg = frame_jpeg(path, index, crop)
    except InputError as exc:
        raise Problem(404, str(exc).replace(path, "the input video"), slug="no-frames",
                      title="No frames") from None
    if jpeg is None:
        raise Problem(404, f"job {job_id}'s video has no frame {index}", slug="no-such-frame",
                      title="No such frame")
    headers = {"Cache-Control": "private, max-age=3600"}
    if crop is not None:  # where the crop is in the frame (kept inside it, so maybe off-centre)
        headers.update({"X-Crop-X0": str(crop.x0), "X-Crop-Y0": str(crop.y0), "X-Crop-Size": str(crop.size)})
    return Response(jpeg, media_type="image/jpeg", headers=headers)


#: the page itself (at the root, not in the API description)
page = APIRouter(include_in_schema=False)


@page.get("/")
def index():
    return FileResponse(os.path.join(STATIC_DIR, "index.html"), media_type="text/html",
                        headers={"Cache-Control": "no-cache"})


def mount_static(app: FastAPI) -> None:
    """``/static/*``: the page's script, style sheet and modules."""
    app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")
