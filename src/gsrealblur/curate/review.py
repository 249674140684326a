"""The review page: a small local web server (127.0.0.1 only) to accept or reject a scene's pairs.

The page shows blurry | render | anaglyph side by side with the scores; keys: ``a`` accept, ``r`` reject
(both advance), ``n``/``→`` next, ``p``/``←`` previous, ``u`` undo. Every decision rewrites
``config/reviews/<scene>.tsv`` atomically (temporary file + rename), so a crash never loses earlier
decisions and the file is always a valid table. Only the images listed in the scene's render table can be
requested: a request names a frame, never a path, so nothing outside the scene's outputs is reachable.
"""

from __future__ import annotations

import html
import json
import logging
import os
import tempfile
import threading
import time
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import unquote, urlsplit

import pandas as pd

from .filter import DECISIONS, REVIEW_COLUMNS, read_reviews

log = logging.getLogger(__name__)

HOST = "127.0.0.1"
MAX_BODY = 4096
IMAGE_KINDS = {"blurry": "blurry_path", "sharp": "sharp_path", "inspect": "inspect_path"}
SCORE_COLUMNS = ["quality", "quality_scorer", "hole_share", "camera_distance", "centroid_offset_px", "lowfreq_psnr", "flow_lowfreq_px",
                 "blur_magnitude_px"]


class ReviewStore:
    """The decisions of one scene, persisted to a TSV after every change (thread-safe)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self._lock = threading.Lock()
        table = read_reviews(self.path)
        self.decisions: dict[str, dict] = {r["name"]: dict(r) for r in table.to_dict("records")}
        self._history: list[tuple[str, dict | None]] = []

    def set(self, name: str, decision: str, note: str = "") -> None:
        if decision not in DECISIONS:
            raise ValueError(f"decision must be one of {DECISIONS}")
        with self._lock:
            self._history.append((name, self.decisions.get(name)))
            self.decisions[name] = {"name": name, "decision": decision, "note": note, "time": time.strftime("%Y-%m-%dT%H:%M:%S")}
            self._write()

    def verdicts(self) -> dict[str, str]:
        """{frame name: accept | reject}."""
        return {k: v["decision"] for k, v in self.decisions.items()}

    def undo(self) -> str | None:
        """Revert the last decision of this session; returns the frame name it concerned."""
        with self._lock:
            if not self._history:
                return None
            name, previous = self._history.pop()
            if previous is None:
                self.decisions.pop(name, None)
            else:
                self.decisions[name] = previous
            self._write()
            return name

    def _write(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        rows = sorted(self.decisions.values(), key=lambda r: r["name"])
        fd, tmp = tempfile.mkstemp(dir=self.path.parent, prefix=f".{self.path.name}.", suffix=".tmp")
        try:
            with os.fdopen(fd, "w", newline="") as fh:
                fh.write("\t".join(REVIEW_COLUMNS) + "\n")
                for r in rows:
                    fh.write("\t".join(str(r.get(c, "")).replace("\t", " ").replace("\n", " ") for c in REVIEW_COLUMNS) + "\n")
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, self.path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise


def review_items(renders: pd.DataFrame, scores: pd.DataFrame | None, pairs: pd.DataFrame | None) -> list[dict]:
    """One entry per rendered frame: name, image paths (server side only), scores, filter verdict."""
    table = renders.copy()
    if scores is not None and len(scores):
        table = table.merge(scores[["index", *SCORE_COLUMNS]], on="index", how="left")
    if pairs is not None and len(pairs):
        table = table.merge(pairs[["index", "kept", "reasons"]], on="index", how="left")
    items = []
    for r in table.sort_values("index").to_dict("records"):
        items.append({k: (None if isinstance(v, float) and v != v else v) for k, v in r.items()})
    return items


PAGE = """<!doctype html>
<html><head><meta charset="utf-8"><title>gs-realblur review: {scene}</title>
<style>
body {{ font-family: sans-serif; margin: 1em; background: #222; color: #eee; }}
.row {{ display: flex; gap: 8px; }} .row figure {{ margin: 0; }} img {{ max-width: 32vw; image-rendering: pixelated; }}
#status {{ font-size: 1.2em; margin: .5em 0; }} .accept {{ color: #6f6; }} .reject {{ color: #f66; }}
table {{ border-collapse: collapse; }} td {{ padding: 2px 8px; border-bottom: 1px solid #444; }}
</style></head><body>
<h2>Scene {scene}</h2>
<div id="status">loading…</div>
<div class="row">
 <figure><img id="blurry" alt="blurry"><figcaption>blurry frame</figcaption></figure>
 <figure><img id="sharp" alt="render"><figcaption>3DGS render</figcaption></figure>
 <figure><img id="inspect" alt="anaglyph"><figcaption>anaglyph (red blurry, cyan render)</figcaption></figure>
</div>
<table id="scores"></table>
<p>Keys: <b>a</b> accept · <b>r</b> reject · <b>n</b>/→ next · <b>p</b>/← previous · <b>u</b> undo</p>
<script>
let items = [], decisions = {{}}, pos = 0;
async function load() {{
  const data = await (await fetch('/api/items')).json();
  items = data.items; decisions = data.decisions; show();
}}
function show() {{
  if (!items.length) {{ document.getElementById('status').textContent = 'no rendered pairs'; return; }}
  const it = items[pos], d = decisions[it.name];
  for (const k of ['blurry', 'sharp', 'inspect']) document.getElementById(k).src = '/img/' + k + '/' + encodeURIComponent(it.name);
  const st = document.getElementById('status');
  st.innerHTML = (pos + 1) + ' / ' + items.length + ' — ' + it.name + ' — ' + (d ? '<span class="' + d + '">' + d + '</span>' : 'undecided')
    + (it.reasons ? ' — filter: ' + it.reasons : '');
  st.dataset.name = it.name; st.dataset.decision = d || '';
  const rows = ['quality', 'quality_scorer', 'hole_share', 'camera_distance', 'centroid_offset_px', 'lowfreq_psnr', 'flow_lowfreq_px', 'blur_magnitude_px']
    .map(k => '<tr><td>' + k + '</td><td>' + (it[k] === null || it[k] === undefined ? '-' : (typeof it[k] === 'number' ? it[k].toFixed(3) : it[k])) + '</td></tr>');
  document.getElementById('scores').innerHTML = rows.join('');
}}
async function post(url, body) {{
  const r = await fetch(url, {{ method: 'POST', headers: {{ 'Content-Type': 'application/json' }}, body: JSON.stringify(body) }});
  if (!r.ok) throw new Error(await r.text());
  return r.json();
}}
async function decide(decision) {{
  const name = items[pos].name;
  const res = await post('/api/decision', {{ name, decision }});
  decisions = res.decisions; if (pos < items.length - 1) pos++; show();
}}
async function undo() {{
  const res = await post('/api/undo', {{}});
  decisions = res.decisions;
  if (res.name) pos = items.findIndex(i => i.name === res.name);
  show();
}}
document.addEventListener('keydown', e => {{
  if (e.key === 'a') decide('accept');
  else if (e.key === 'r') decide('reject');
  else if (e.key === 'n' || e.key === 'ArrowRight') {{ pos = Math.min(pos + 1, items.length - 1); show(); }}
  else if (e.key === 'p' || e.key === 'ArrowLeft') {{ pos = Math.max(pos - 1, 0); show(); }}
  else if (e.key === 'u') undo();
}});
load();
</script></body></html>
"""


def make_handler(scene: str, items: list[dict], store: ReviewStore):
    by_name = {it["name"]: it for it in items}
    public = [{k: v for k, v in it.items() if not k.endswith("_path")} for it in items]
    page = PAGE.format(scene=html.escape(scene)).encode()

    class Handler(BaseHTTPRequestHandler):
        server_version = "gsrealblur-review"

        def log_message(self, fmt, *args):  # route to logging, not stderr
            log.info("%s %s", self.address_string(), fmt % args)

        def _send(self, status: int, body: bytes, ctype: str = "application/json") -> None:
            self.send_response(status)
            self.send_header("Content-Type", ctype)
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Cache-Control", "no-store")
            self.send_header("X-Content-Type-Options", "nosniff")
            self.end_headers()
            self.wfile.write(body)

        def _error(self, status: int, message: str) -> None:
            self._send(status, json.dumps({"error": message}).encode())

        def _state(self, **extra) -> bytes:
            return json.dumps({"decisions": store.verdicts(), **extra}).encode()

        def do_GET(self):  # noqa: N802
            path = urlsplit(self.path).path
            if ".." in unquote(path) or "\\" in unquote(path):
                return self._error(HTTPStatus.BAD_REQUEST, "path traversal refused")
            if path in ("/", "/index.html"):
                return self._send(HTTPStatus.OK, page, "text/html; charset=utf-8")
            if path == "/api/items":
                return self._send(HTTPStatus.OK, json.dumps({"scene": scene, "items": public,
                                                             "decisions": store.verdicts()}).encode())
            parts = path.split("/")
            if len(parts) == 4 and parts[1] == "img" and parts[2] in IMAGE_KINDS:
                item = by_name.get(unquote(parts[3]))
                if item is None or not item.get(IMAGE_KINDS[parts[2]]):
                    return self._error(HTTPStatus.NOT_FOUND, "no such frame in this scene")
                try:
                    data = Path(item[IMAGE_KINDS[parts[2]]]).read_bytes()
                except OSError:
                    return self._error(HTTPStatus.NOT_FOUND, "image missing on disk")
                return self._send(HTTPStatus.OK, data, "image/png")
            return self._error(HTTPStatus.NOT_FOUND, "not found")

        def do_POST(self):  # noqa: N802
            path = urlsplit(self.path).path
            try:
                length = int(self.headers.get("Content-Length", ""))
            except ValueError:
                return self._error(HTTPStatus.LENGTH_REQUIRED, "Content-Length required")
            if length < 0 or length > MAX_BODY:
                return self._error(HTTPStatus.REQUEST_ENTITY_TOO_LARGE, f"request body over {MAX_BODY} bytes")
            try:
                body = json.loads(self.rfile.read(length) or b"{}")
                if not isinstance(body, dict):
                    raise ValueError("not an object")
            except ValueError:
                return self._error(HTTPStatus.BAD_REQUEST, "malformed JSON body")
            if path == "/api/decision":
                name, decision, note = body.get("name"), body.get("decision"), body.get("note", "")
                if name not in by_name:
                    return self._error(HTTPStatus.BAD_REQUEST, "unknown frame")
                if decision not in DECISIONS or not isinstance(note, str) or len(note) > 500:
                    return self._error(HTTPStatus.BAD_REQUEST, f"decision must be one of {list(DECISIONS)}")
                store.set(name, decision, note)
                return self._send(HTTPStatus.OK, self._state())
            if path == "/api/undo":
                return self._send(HTTPStatus.OK, self._state(name=store.undo()))
            return self._error(HTTPStatus.NOT_FOUND, "not found")

    return Handler


def make_server(scene: str, renders: pd.DataFrame, scores: pd.DataFrame | None, pairs: pd.DataFrame | None, reviews_path: str | Path,
                port: int = 8765) -> ThreadingHTTPServer:
    """A server bound to 127.0.0.1 only (port 0 picks a free one); call ``serve_forever``."""
    store = ReviewStore(reviews_path)
    server = ThreadingHTTPServer((HOST, port), make_handler(scene, review_items(renders, scores, pairs), store))
    server.daemon_threads = True
    server.store = store  # type: ignore[attr-defined]
    return server


def serve(scene: str, results: str | Path = "results", reviews_dir: str | Path = "config/reviews", port: int = 8765) -> None:
    from ..io import PAIRS_SCHEMA, RENDERS_SCHEMA, SCORES_SCHEMA, read_table

    scene_dir = Path(results) / "scenes" / scene
    renders_path = scene_dir / "renders.parquet"
    if not renders_path.exists():
        raise FileNotFoundError(f"{renders_path} not found: build the scene first (snakemake --cores 2 {renders_path})")
    opt = lambda p, schema: read_table(p, schema) if p.exists() else None  # noqa: E731
    server = make_server(scene, read_table(renders_path, RENDERS_SCHEMA), opt(scene_dir / "scores.parquet", SCORES_SCHEMA),
                         opt(scene_dir / "pairs.parquet", PAIRS_SCHEMA), Path(reviews_dir) / f"{scene}.tsv", port)
    print(f"review page for scene {scene}: http://{HOST}:{server.server_address[1]}/  (Ctrl-C to stop; decisions -> {server.store.path})", flush=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()
