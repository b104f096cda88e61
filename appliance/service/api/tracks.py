"""Tracks and the panorama: GET /tracks, /tracks/{id}, /snapshot.jpg."""

from __future__ import annotations

import time

from fastapi import APIRouter, Depends, HTTPException, Request
from fastapi.responses import JSONResponse, Response

from ...pipeline import TrackReport
from ..loop import Service
from .deps import annotated_jpeg, get_service, latest, picture, picture_key, pictures
from .schemas import TracksOut

router = APIRouter(tags=["tracks"])

NO_FRAME_YET: dict[str, object] = {
    "frame": -1,
    "seq": None,
    "run": None,
    "timestamp": None,
    "size": None,
    "detected": False,
    "tracks": [],
    "age_s": None,
}


# Handlers that only read published state are async: no thread-pool hop per request.
@router.get("/tracks", summary="The tracks of the latest processed frame", response_model=TracksOut)
async def get_tracks(service: Service = Depends(get_service)) -> Response:
    pub = service.published
    if pub is None:
        return JSONResponse(NO_FRAME_YET)
    # serialised once per frame by the loop; only the frame's age is the request's own
    age = b', "age_s": %.3f}' % max(0.0, time.time() - pub.captured_at)
    return Response(pub.tracks_json[:-1] + age, media_type="application/json")


@router.get("/tracks/{track_id}", summary="One track of the latest processed frame", response_model=TrackReport)
async def get_track(track_id: int, service: Service = Depends(get_service)) -> dict:
    pub = latest(service)
    for t in pub.result.tracks:
        if t.id == track_id:
            return t.as_dict()
    raise HTTPException(404, f"no track {track_id} in frame {pub.result.index}")


@router.get("/snapshot.jpg", summary="The latest panorama with the tracks drawn", response_class=Response)
async def get_snapshot(request: Request, raw: bool = False, service: Service = Depends(get_service)) -> Response:
    """``raw=true``: the panorama alone (the dashboard draws the boxes itself). ``X-Frame`` and ``X-Seq`` say which
    frame it shows: the WebSocket message with that ``seq`` has its tracks."""
    pub = latest(service)
    quality = service.cfg.server.snapshot_quality
    headers = {"X-Frame": str(pub.result.index), "X-Seq": str(pub.seq), "Cache-Control": "no-store"}
    pics = pictures(request)
    return await picture(request, picture_key(pub, "snapshot", raw), lambda: annotated_jpeg(pics, pub, quality, raw), headers)
