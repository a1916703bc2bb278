"""The annotation web app: a FastAPI app over a :class:`~catfree3d.annotate.session.Session`, and its static page.

Routes (JSON unless said otherwise; every error is a 4xx with ``{"detail": "<one line>"}``):

- ``GET /`` the page; ``GET /static/...`` its script and style sheet;
- ``GET /api/state``: revision, settings (step sizes, slider range), the images (name, size, object counts);
- ``GET /api/images/{i}``: one image's K and objects with their labelled boxes (predicts them on first visit);
- ``GET /files/{name}``: an image's pixels, by its name relative to the image root (nothing else is served);
- ``POST /api/images/{i}/preview`` ``{"id", "depth"}``: an object's box at another depth, nothing saved (the
  slider while it moves);
- ``POST /api/images/{i}/objects`` ``{"revision", "bbox2D", "label"}``: a new object;
- ``POST /api/images/{i}/objects/{id}`` ``{"revision", "op", "value"}``: one edit (ops in ``ops.EDIT_OPS``);
- ``POST /api/undo``, ``POST /api/redo`` ``{"revision"}``; ``POST /api/export``: the accepted objects to the
  export file.

Changes carry the revision the page last saw; a stale one (another tab saved since) gets 409 and changes nothing.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import Any

from fastapi import Body, FastAPI, HTTPException
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse, Response
from fastapi.staticfiles import StaticFiles
from starlette.middleware.trustedhost import TrustedHostMiddleware

from catfree3d.annotate import edits
from catfree3d.annotate.labels import export
from catfree3d.annotate.ops import EDIT_OPS, STATUSES
from catfree3d.annotate.session import Conflict, NotFound, Obj, Session
from catfree3d.errors import InputError

STATIC = resources.files("catfree3d.annotate") / "static"
#: Keyboard shortcuts shown in the page (the page's script binds the same keys).
KEYS = [
    ["n / p", "next / previous object"],
    ["PageDown / PageUp", "next / previous image"],
    ["a / r / u", "accept / reject / back to pending"],
    ["Up / Down", f"depth x{edits.DEPTH_STEP:g} / ÷{edits.DEPTH_STEP:g} (Shift: x{edits.DEPTH_COARSE_STEP:g})"],
    ["t / T", "turn 90 deg about the up axis (left / right)"],
    ["q / e", f"yaw -{edits.YAW_STEP_DEG:g} / +{edits.YAW_STEP_DEG:g} deg"],
    ["w h l / W H L", f"width, height, length x{edits.DIM_STEP:g} / ÷{edits.DIM_STEP:g}"],
    ["c / C", "next / previous alternative box"],
    ["0", "reset turns, nudges and alternative"],
    ["Delete", "delete the object"],
    ["drag on the image", "draw a new 2D box; drag a corner of the selected box to edit it"],
    ["Ctrl+Z / Ctrl+Y", "undo / redo"],
    ["x", "export the accepted objects"],
]


def _object_json(session: Session, index: int, o: Obj) -> dict[str, Any]:
    return {"id": o.id, "label": o.label, "bbox2D": o.bbox2D, "depth": round(o.depth, 6),
            "depth_source": o.depth_source, "status": o.status, "adjustment": o.adj.to_dict(),
            "edits": len(o.edits), **session.box(index, o)}


def _image_json(session: Session, index: int) -> dict[str, Any]:
    entry = session.image(index)
    return {"index": index, "name": entry.name, "width": entry.size[0], "height": entry.size[1],
            "objects": len(entry.objects), "accepted": sum(o.status == "accepted" for o in entry.objects)}


def _revision(body: dict) -> object:
    if "revision" not in body:
        raise InputError('revision: missing (send the "revision" of the last state you loaded)')
    return body["revision"]


def _int(value: Any, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise InputError(f"{what}: expected an integer, got {str(value)[:40]!r}")
    return value


def create_app(session: Session, image_root: Path, export_path: Path, allowed_hosts: list[str]) -> FastAPI:
    """The app serving ``session``; image files are served only from ``image_root`` and only for its images;
    requests whose Host header is not in ``allowed_hosts`` are refused (a page on another site cannot reach it)."""
    app = FastAPI(title="catfree3d annotate", docs_url=None, redoc_url=None, openapi_url=None)
    app.add_middleware(TrustedHostMiddleware, allowed_hosts=allowed_hosts)
    app.mount("/static", StaticFiles(directory=str(STATIC)), name="static")
    root = image_root.resolve()
    names = {entry.name: entry.path.resolve() for entry in session.images}

    @app.exception_handler(InputError)
    def _bad(request: Any, exc: InputError) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=400)

    @app.exception_handler(NotFound)
    def _missing(request: Any, exc: NotFound) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=404)

    @app.exception_handler(Conflict)
    def _conflict(request: Any, exc: Conflict) -> JSONResponse:
        return JSONResponse({"detail": str(exc), "revision": session.revision}, status_code=409)

    @app.get("/", response_class=HTMLResponse)
    def page() -> str:
        return (STATIC / "index.html").read_text(encoding="utf-8")

    @app.get("/favicon.ico")
    def favicon() -> Response:
        return Response(status_code=204)

    @app.get("/api/state")
    def state() -> dict[str, Any]:
        with session.lock:
            return {
                "revision": session.revision,
                "images": [_image_json(session, i) for i in range(len(session.images))],
                "export": str(export_path),
                "keys": KEYS,
                "statuses": list(STATUSES),
                "ops": list(EDIT_OPS),
                "settings": {"depth_min": edits.DEPTH_MIN_M, "depth_max": edits.DEPTH_MAX_M,
                             "slider_positions": edits.DEPTH_SLIDER_POSITIONS, "depth_step": edits.DEPTH_STEP,
                             "depth_coarse_step": edits.DEPTH_COARSE_STEP},
            }

    @app.get("/api/images/{index}")
    def image(index: int) -> dict[str, Any]:
        session.visit(index)
        with session.lock:
            entry = session.image(index)
            return {**_image_json(session, index), "revision": session.revision, "url": f"/files/{entry.name}",
                    "K": entry.K.tolist(), "K_source": entry.K_source,
                    "items": [_object_json(session, index, o) for o in entry.objects]}

    @app.get("/files/{name:path}")
    def files(name: str) -> FileResponse:
        target = (root / name).resolve()
        if not target.is_relative_to(root):
            raise HTTPException(403, f"{name}: outside the image folder")
        if names.get(name) != target:
            raise HTTPException(404, f"{name}: not an image of this session")
        return FileResponse(target)

    @app.post("/api/images/{index}/preview")
    def preview(index: int, body: dict = Body(...)) -> dict[str, Any]:
        depth = body.get("depth")
        if isinstance(depth, bool) or not isinstance(depth, (int, float)) \
                or not edits.DEPTH_MIN_M <= depth <= edits.DEPTH_MAX_M:
            raise InputError(f"depth: expected metres in [{edits.DEPTH_MIN_M:g}, {edits.DEPTH_MAX_M:g}], "
                             f"got {str(depth)[:40]!r}")
        o = session.obj(index, _int(body.get("id"), "id"))
        return {"id": o.id, "depth": depth, **session.box(index, o, depth=float(depth))}

    @app.post("/api/images/{index}/objects")
    def add(index: int, body: dict = Body(...)) -> dict[str, Any]:
        if "bbox2D" not in body:
            raise InputError("bbox2D: missing ([x1, y1, x2, y2] pixels)")
        o = session.add(index, _revision(body), body["bbox2D"], body.get("label"))
        return {"revision": session.revision, "item": _object_json(session, index, o)}

    @app.post("/api/images/{index}/objects/{obj_id}")
    def edit(index: int, obj_id: int, body: dict = Body(...)) -> dict[str, Any]:
        op = body.get("op")
        if not isinstance(op, str):
            raise InputError(f"op: missing (one of {', '.join(EDIT_OPS)})")
        o = session.edit(index, obj_id, _revision(body), op, body.get("value"))
        return {"revision": session.revision, "item": None if o is None else _object_json(session, index, o)}

    @app.post("/api/undo")
    def undo(body: dict = Body(...)) -> dict[str, Any]:
        index = session.undo(_revision(body))
        return {"revision": session.revision, "image": index}

    @app.post("/api/redo")
    def redo(body: dict = Body(...)) -> dict[str, Any]:
        index = session.redo(_revision(body))
        return {"revision": session.revision, "image": index}

    @app.post("/api/export")
    def do_export() -> dict[str, Any]:
        return export(session, export_path)

    return app
