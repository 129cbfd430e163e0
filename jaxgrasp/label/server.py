"""The labelling page's web server: a Flask app over a `FrameStore` and, optionally, a `Proposer`.

    GET  /                                  the page (package data: static/, no CDN, no build step)
    GET  /api/frames                        every frame's state and counts
    GET  /api/frames/NAME                   a frame's labels, version, image size and the model's proposals
    GET  /api/image/colour|depth/NAME       its colour image, or its depth colourised (PNG)
    PUT  /api/frames/NAME                   save a frame's labels: {version, skipped, grasps, negatives}

Answers to bad requests are JSON `{"error": "..."}` with a 4xx status: 400 a label that fails its checks,
403 a Host header that is not this server's (a web page elsewhere reaching the loopback address through DNS
rebinding), 404 an unknown frame or path, 409 a stale version, 413 a body over 1 MiB, 415 a body that is not
JSON or a file that is not an image. Saves need `Content-Type: application/json`, which a page of another
origin cannot send without a CORS preflight this server never grants.
"""

from __future__ import annotations

import cv2
import numpy as np
from flask import Flask, abort, jsonify, request, send_file
from werkzeug.exceptions import HTTPException

from jaxgrasp.data.images import read_depth
from jaxgrasp.grasp import corners
from jaxgrasp.label.store import GRASP_FIELDS, FrameStore, LabelError, _grasp_dict

MAX_BODY_BYTES = 1 << 20
SAME = 1e-6  # px and radians: a saved grasp within this of a proposal is that proposal, accepted or rejected


def colourised_depth(path) -> bytes:
    """PNG bytes of a depth image in OpenCV's TURBO colour map, near = warm, holes black."""
    depth = read_depth(path)
    valid = np.isfinite(depth) & (depth > 0)
    lo, hi = np.percentile(depth[valid], [1, 99]) if valid.any() else (0.0, 1.0)
    scaled = np.clip((hi - np.nan_to_num(depth, nan=hi)) / max(hi - lo, 1e-6), 0, 1)
    image = cv2.applyColorMap((scaled * 255).astype(np.uint8), cv2.COLORMAP_TURBO)
    image[~valid] = 0
    ok, png = cv2.imencode(".png", image)
    if not ok:
        raise LabelError(f"{path}: OpenCV could not encode the depth view", 415)
    return png.tobytes()


def _matches(g: dict, saved: list[dict]) -> bool:
    a = corners(*(g[k] for k in GRASP_FIELDS))[0]
    return any(np.abs(a - corners(*(s[k] for k in GRASP_FIELDS))[0]).max() < SAME for s in saved)


def create_app(store: FrameStore, proposer=None, *, allowed_hosts: set[str] | None = None) -> Flask:
    """The app; `allowed_hosts` (host:port values of the Host header) is checked when given."""
    app = Flask(__name__, static_folder="static", static_url_path="/static")
    app.config["MAX_CONTENT_LENGTH"] = MAX_BODY_BYTES
    app.url_map.merge_slashes = False  # "//etc/passwd" is a 404 like any unknown name, not a redirect
    app.json.sort_keys = False
    sizes: dict[str, tuple[int, int]] = {}

    def size_of(name):
        if name not in sizes:
            sizes[name] = store.image_size(name)
        return sizes[name]

    def detail(name: str, on_disk: dict | None = None) -> dict:
        frame = store.frame(name)
        d = on_disk or store.read(name)
        width, height = size_of(name)
        proposals, note = ([], "no model (--model none)") if proposer is None else proposer(frame)
        listed = []
        for k, g in enumerate(proposals):
            p = _grasp_dict(g)
            status = ("accepted" if _matches(p, d["grasps"]) else
                      "rejected" if _matches(p, d["negatives"]) else "pending")
            listed.append(dict(p, id=k, status=status))
        return dict(d, width=width, height=height, views=sorted(frame.images), refused=frame.refused,
                    proposals=listed, proposals_note=note)

    @app.errorhandler(LabelError)
    def label_error(exc: LabelError):
        return jsonify(error=str(exc)), exc.status

    @app.errorhandler(HTTPException)
    def http_error(exc: HTTPException):
        return jsonify(error=exc.description or exc.name), exc.code

    @app.before_request
    def check_host():
        if allowed_hosts is not None and request.host not in allowed_hosts:
            abort(403, description=f"Host {request.host!r} is not this server's ({', '.join(sorted(allowed_hosts))})")

    @app.after_request
    def no_sniffing(response):
        response.headers["X-Content-Type-Options"] = "nosniff"
        response.headers["Cache-Control"] = "no-store"
        return response

    @app.get("/")
    def page():
        return app.send_static_file("index.html")

    @app.get("/api/frames")
    def frames():
        listed = store.summary()
        counts = {s: sum(f["state"] == s for f in listed) for s in ("not labelled", "labelled", "skipped", "error")}
        return jsonify(folder=str(store.folder), frames=listed, counts=counts,
                       model=None if proposer is None else proposer.source)

    @app.get("/api/frames/<path:name>")
    def frame(name):
        return jsonify(detail(name))

    @app.put("/api/frames/<path:name>")
    def save(name):
        store.frame(name)  # 404 before anything else
        if not request.is_json:
            raise LabelError(f"a label is sent as JSON (Content-Type: application/json), got "
                             f"{request.content_type or 'no content type'!r}", 415)
        body = request.get_json(silent=True)
        if body is None:
            raise LabelError("the body is not valid JSON", 400)
        saved = store.save(name, body, size_of(name))
        return jsonify(detail(name, saved))

    @app.get("/api/image/<view>/<path:name>")
    def image(view, name):
        frame = store.frame(name)
        if view not in ("colour", "depth"):
            raise LabelError(f"unknown view {view!r}: colour or depth", 404)
        if view not in frame.images:
            why = "; ".join(f"{k}: {v}" for k, v in frame.refused.items())
            raise LabelError(f"frame {name} has no {view} image" + (f" ({why})" if why else ""),
                             415 if frame.refused else 404)
        if view == "colour":
            return send_file(frame.images["colour"], mimetype="image/png")
        from io import BytesIO

        return send_file(BytesIO(colourised_depth(frame.images["depth"])), mimetype="image/png")

    return app


def loopback(host: str) -> bool:
    return host in ("127.0.0.1", "localhost", "::1") or host.startswith("127.")


def allowed_hosts_for(host: str, port: int) -> set[str]:
    """The Host header values a browser sends to this server (the loopback names, and --host itself)."""
    names = {"127.0.0.1", "localhost", "[::1]", f"[{host}]" if ":" in host else host}
    return {f"{n}:{port}" for n in names}

