"""`report.html`: one self-contained page of an inspection run, made from the run folder's files.

It reads `plan.json` (required), `scene_view.json` and the PNGs (optional) and never imports a
planner, so a report can be rebuilt anywhere from the files alone. Nothing comes from the network:
the PNGs are data URIs, the CSS and JS are inline, and a Content-Security-Policy forbids any other
source. The data goes in as one `<script type="application/json">` block whose `<`, `>` and `&` are
JSON-escaped, and every string in the tables is HTML-escaped: ids and reasons are user data.
"""

from __future__ import annotations

import base64
import html
import json
import math
import os
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NoReturn

from tendonplan.config import write_text_atomic
from tendonplan.errors import UserInputError
from tendonplan.report import report_assets

PLAN = "plan.json"
SCENE_VIEW = "scene_view.json"
COVERAGE_PNG = "coverage.png"
STOP_PLOTS = (("cable_lengths.png", "cable lengths"), ("cable_speeds.png", "cable speeds"),
              ("tensions.png", "tensions"))
# The stops' plots embedded in the page at most; the rest are linked to their files. The 10 m
# default job's 576 plots made a 115 MB page (106 MB of it with the coverage picture).
PLOT_BUDGET_BYTES = 12_000_000
CSP = ("default-src 'none'; img-src data:; style-src 'unsafe-inline'; script-src 'unsafe-inline'; "
       "base-uri 'none'; form-action 'none'")


def render_report(run_dir: Path, out_html: Path | None = None,
                  plot_budget_bytes: int = PLOT_BUDGET_BYTES) -> Path:
    """Write the report of the run in `run_dir` (default `run_dir/report.html`, atomically).

    The stops' plots are embedded in tunnel order while they fit in `plot_budget_bytes`; later
    stops link to their PNG files (relative to the page). Raises UserInputError (one line naming
    the file and key) when plan.json is missing or malformed, or scene_view.json is malformed; a
    missing scene view or PNG is left out.
    """
    run_dir = Path(run_dir)
    plan = _check_plan(_read_json(run_dir / PLAN, required=True), run_dir / PLAN)
    view_path = run_dir / SCENE_VIEW
    raw_view = _read_json(view_path, required=False)
    view = None if raw_view is None else _check_view(raw_view, view_path)
    out = Path(out_html) if out_html is not None else run_dir / "report.html"
    return write_text_atomic(out, _page(run_dir, plan, view, _Plots(plot_budget_bytes, out.parent)))


# --- reading: strict about shape, so the page never shows half-understood numbers ---------------

def _read_json(path: Path, required: bool) -> Any:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        if required:
            raise UserInputError(f"{path}: no such file; a run folder holds {PLAN}") from None
        return None
    except (OSError, UnicodeDecodeError) as exc:
        raise UserInputError(f"{path}: cannot be read ({exc})") from None
    try:
        # NaN/Infinity are not JSON: the page's JSON.parse would refuse them.
        return json.loads(text, parse_constant=lambda name: _fail(path, "", f"holds {name}, not a number"))
    except json.JSONDecodeError as exc:
        raise UserInputError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno} column {exc.colno})"
                             ) from None


def _fail(path: Path, key: str, what: str) -> NoReturn:
    raise UserInputError(f"{path}: key {key!r} {what}" if key else f"{path}: {what}")


def _is_num(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _get(obj: dict, key: str, path: Path, where: str, kind: str, optional: bool = False) -> Any:
    """obj[key] checked against `kind`: str, num, dict, list, vec3, vec5, points, or "num?"."""
    full = f"{where}.{key}" if where else key
    if key not in obj:
        if optional:
            return None
        _fail(path, full, "is missing")
    v = obj[key]
    if kind.endswith("?"):
        if v is None:
            return None
        kind = kind[:-1]
    ok = {
        "str": lambda: isinstance(v, str),
        "num": lambda: _is_num(v),
        "dict": lambda: isinstance(v, dict),
        "list": lambda: isinstance(v, list),
        "vec3": lambda: isinstance(v, list) and len(v) == 3 and all(map(_is_num, v)),
        "vec5": lambda: isinstance(v, list) and len(v) == 5 and all(map(_is_num, v)),
        "points": lambda: isinstance(v, list) and all(
            isinstance(p, list) and len(p) == 3 and all(map(_is_num, p)) for p in v),
        "nums": lambda: isinstance(v, dict) and all(map(_is_num, v.values())),
    }[kind]()
    if not ok:
        _fail(path, full, f"must be {_KINDS[kind]}")
    return v


_KINDS = {"str": "a string", "num": "a finite number", "dict": "an object", "list": "a list",
          "vec3": "a list of 3 numbers", "vec5": "a list of 5 numbers [x, y, yaw, z, tilt]",
          "points": "a list of [x, y, z] points", "nums": "an object of numbers"}


def _items(obj: dict, key: str, path: Path) -> list[tuple[str, dict]]:
    """The list obj[key] of objects, each with the key path it is reported under."""
    out = []
    for k, item in enumerate(_get(obj, key, path, "", "list")):
        if not isinstance(item, dict):
            _fail(path, f"{key}[{k}]", "must be an object")
        out.append((f"{key}[{k}]", item))
    return out


def _check_plan(plan: Any, path: Path) -> dict:
    if not isinstance(plan, dict):
        _fail(path, "", "must hold a JSON object (the inspect stage's plan)")
    for key in ("status", "reason"):
        _get(plan, key, path, "", "str")
    for where, stop in _items(plan, "stops", path):
        _get(stop, "id", path, where, "str")
        _get(stop, "pose", path, where, "vec5")
        for key in ("status", "reason"):
            _get(stop, key, path, where, "str")
        if not all(isinstance(v, str) for v in _get(stop, "viewpoints", path, where, "list")):
            _fail(path, f"{where}.viewpoints", "must be a list of viewpoint ids")
        _get(stop, "trajectory", path, where, "str?", optional=True)
        _get(stop, "duration_s", path, where, "num?", optional=True)
    for where, vp in _items(plan, "viewpoints", path):
        for key in ("id", "status"):
            _get(vp, key, path, where, "str")
    coverage = _get(plan, "coverage", path, "", "dict")
    _get(coverage, "total", path, "coverage", "num")
    _get(coverage, "per_cable", path, "coverage", "nums")
    _get(coverage, "area_by_reason_m2", path, "coverage", "nums", optional=True)
    _get(plan, "timings", path, "", "nums", optional=True)
    if "field_check" in plan:  # optional: `inspect --field-check`
        _check_field(plan, path)
    return plan


FIELD_MAXIMA = ("max_field_air_kv_per_m", "max_field_solid_kv_per_m")
FIELD_MARGINS = ("air_breakdown_kv_per_m", "epoxy_strength_kv_per_m")


def _check_field(plan: dict, path: Path) -> None:
    """plan.json's field_check: one record per stop; a checked one carries maxima and margins."""
    for where, rec in _items(plan, "field_check", path):
        for key in ("stop", "status", "reason", "cable"):
            _get(rec, key, path, where, "str")
        for key in ("distance_m", "t_s"):
            _get(rec, key, path, where, "num")
        if rec["status"] != "checked":
            continue
        for key in FIELD_MAXIMA:
            _get(rec, key, path, where, "num")
        margins = _get(rec, "margins", path, where, "dict")
        for key in FIELD_MARGINS:
            _get(margins, key, path, f"{where}.margins", "num")
        for key in ("air_factor", "epoxy_factor"):  # null: no field at all, nothing to break
            _get(margins, key, path, f"{where}.margins", "num?")
        for k, plane in enumerate(_get(rec, "planes", path, where, "list")):
            at = f"{where}.planes[{k}]"
            if not isinstance(plane, dict):
                _fail(path, at, "must be an object")
            _get(plane, "name", path, at, "str")
            for key in ("potential_kv_min", "potential_kv_max"):
                _get(plane, key, path, at, "num")


def _check_view(view: Any, path: Path) -> dict:
    if not isinstance(view, dict):
        _fail(path, "", "must hold a JSON object (the scene view)")
    structure = _get(view, "structure", path, "", "dict", optional=True)
    if structure is not None:
        vertices = _get(structure, "vertices", path, "structure", "points")
        faces = _get(structure, "faces", path, "structure", "list")
        for k, f in enumerate(faces):
            if not (isinstance(f, list) and len(f) == 3 and all(
                    isinstance(i, int) and not isinstance(i, bool) and 0 <= i < len(vertices) for i in f)):
                _fail(path, f"structure.faces[{k}]", f"must be 3 vertex indices in 0..{len(vertices) - 1}")
    for where, cable in _items(view, "cables", path):
        _get(cable, "id", path, where, "str")
        _get(cable, "points", path, where, "points")
        _get(cable, "radius_m", path, where, "num")
        _get(cable, "coverage", path, where, "num?")  # null: a cable not inspected
    for where, stop in _items(view, "stops", path) if "stops" in view else []:
        _get(stop, "id", path, where, "str")
        _get(stop, "pose", path, where, "vec5")
    for where, probe in _items(view, "probe_paths", path) if "probe_paths" in view else []:
        _get(probe, "stop", path, where, "str")
        _get(probe, "points", path, where, "points")
    return view


# --- the page -------------------------------------------------------------------------------------

def _e(value: Any) -> str:
    return html.escape(str(value), quote=True)


def _pct(x: float) -> str:
    return f"{100 * x:.1f} %"


def _num(x: float | None, digits: int = 2, unit: str = "") -> str:
    return "–" if x is None else f"{x:.{digits}f}{unit}"


PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _is_png(path: Path) -> bool:
    try:
        with path.open("rb") as fh:
            return fh.read(len(PNG_SIGNATURE)) == PNG_SIGNATURE
    except OSError:
        return False


def _png(path: Path) -> str | None:
    """The PNG at `path` as a data URI; None when it is missing or not a PNG."""
    try:
        data = path.read_bytes()
    except OSError:
        return None
    if not data.startswith(PNG_SIGNATURE):
        return None
    return "data:image/png;base64," + base64.b64encode(data).decode("ascii")


def _stop_dir(run_dir: Path, stop: dict) -> Path | None:
    """A stop's plot folder: its trajectory's folder, else DIR/<id>; never outside the run."""
    rel = Path(stop["trajectory"]).parent if stop.get("trajectory") else Path(stop["id"])
    root = run_dir.resolve()
    folder = (root / rel).resolve()
    return folder if folder.is_relative_to(root) and folder != root else None


def _embedded_json(data: dict) -> str:
    """JSON that cannot end its <script> element: `<`, `>`, `&` as \\u escapes (still valid JSON)."""
    text = json.dumps(data, ensure_ascii=False, allow_nan=False, separators=(",", ":"))
    return (text.replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")
            .replace("\u2028", "\\u2028").replace("\u2029", "\\u2029"))


def _table(head: list[str] | None, rows: list[list[str]], numeric: tuple[int, ...] = ()) -> str:
    """A table from already escaped cells (no header row when `head` is None); `numeric` columns
    align right."""
    thead = "" if head is None else "<thead><tr>" + "".join(f"<th>{h}</th>" for h in head) + "</tr></thead>"
    body = "".join("<tr>" + "".join(f'<td class="num">{c}</td>' if i in numeric else f"<td>{c}</td>"
                                    for i, c in enumerate(row)) + "</tr>" for row in rows)
    return f"<table>{thead}<tbody>{body}</tbody></table>"


def _badge(status: str, good: set[str]) -> str:
    return f'<span class="badge {"ok" if status in good else "bad"}">{_e(status)}</span>'


def _summary(plan: dict) -> str:
    stops = plan["stops"]
    done = [s for s in stops if s["status"] == "done"]
    by_status = Counter(v["status"] for v in plan["viewpoints"])
    motion = sum(s["duration_s"] or 0.0 for s in done)
    rows = [["status", _badge(plan["status"], {"planned"})
             + (f" {_e(plan['reason'])}" if plan["reason"] else "")],
            ["coverage (jacket area)", _e(_pct(plan["coverage"]["total"]))],
            ["stops", _e(f"{len(stops)} ({len(done)} done, {len(stops) - len(done)} failed)")],
            ["viewpoints", _e(", ".join(f"{n} {s}" for s, n in sorted(by_status.items())) or "none")],
            ["arm motion, all stops", _e(_num(motion, 2, " s"))]]
    for key in ("scene", "preset", "seed"):
        if key in plan:
            rows.append([key, f"<code>{_e(plan[key])}</code>"])
    out = _table(None, rows)
    timings = plan.get("timings") or {}
    if timings:
        out += "<h3>Timings</h3>" + _table(
            ["stage", "wall time"], [[_e(k), _e(_num(v, 2, " s"))] for k, v in timings.items()], (1,))
    return out


def _scene_section(view: dict | None) -> str:
    if view is None:
        return f'<p class="note">No 3D view: the run folder has no {SCENE_VIEW}.</p>'
    path = report_assets.PATH_RGB
    return (
        '<canvas id="tp-scene" width="1100" height="560" role="img" '
        'aria-label="3D view of the tunnel, cables, stops and probe paths"></canvas>'
        '<div class="legend"><span>cable coverage 0 %<span class="scale"></span>100 %</span>'
        '<span><span class="swatch" style="background: rgb(158, 158, 158)"></span>not inspected</span>'
        f'<span><span class="swatch" style="background: rgb{path}"></span>probe path</span>'
        '<span>□ carrier stop (line: heading)</span></div>'
        '<p class="hint">Drag to rotate, wheel to zoom, double-click to reset the view.</p>')


def _coverage_section(run_dir: Path, plan: dict, view: dict | None) -> str:
    cov = plan["coverage"]
    radius = {c["id"]: c["radius_m"] for c in (view or {}).get("cables", [])}
    rows = []
    for cable, frac in cov["per_cable"].items():
        bar = (f'<span class="bar" style="width: {max(1, round(120 * min(max(frac, 0), 1)))}px; '
               f'background: rgb{report_assets.coverage_rgb(frac)}"></span>')
        rows.append([_e(cable), _e(_pct(frac)), bar, _e(_num(radius.get(cable), 3, " m"))])
    out = "<h3>Per cable</h3>" + _table(["cable", "covered", "scale", "radius"], rows, (1, 3))
    areas = cov.get("area_by_reason_m2") or {}
    if areas:
        total = sum(areas.values()) or 1.0
        out += "<h3>Jacket area by reason</h3>" + _table(
            ["reason", "area", "share"],
            [[_e(k), _e(_num(v, 4, " m²")), _e(_pct(v / total))] for k, v in areas.items()], (1, 2))
    uri = _png(run_dir / COVERAGE_PNG)
    picture = (f'<img class="plot" alt="jackets unrolled, coloured by reason" src="{uri}">' if uri
               else f'<p class="note">No coverage picture ({COVERAGE_PNG} missing).</p>')
    out += "<h3>Coverage picture</h3>" + picture
    return out


def _pose_cell(pose: list[float]) -> str:
    x, y, yaw, z, tilt = pose
    return _e(f"x {x:.2f} m, y {y:.2f} m, yaw {math.degrees(yaw):.0f}°, mast {z:.2f} m, "
              f"tilt {math.degrees(tilt):.0f}°")


def _viewpoints_cell(ids: list[str]) -> str:
    if not ids:
        return "0"
    return (f"<details><summary>{len(ids)}</summary>"
            + "<br>".join(f"<code>{_e(v)}</code>" for v in ids) + "</details>")


@dataclass
class _Plots:
    """How much of the plot budget is left, and where the page's links start from."""

    left_bytes: int
    page_dir: Path

    def html(self, stop_id: str, files: list[tuple[str, Path]]) -> str:
        """The stop's plots embedded while they fit, else links to the files."""
        size = sum(path.stat().st_size for _, path in files)
        if size <= self.left_bytes:
            self.left_bytes -= size
            imgs = [f'<figure><img class="plot" alt="{_e(label)} of stop {_e(stop_id)}" src="{uri}">'
                    "</figure>" for label, uri in ((label, _png(path)) for label, path in files) if uri]
            return f'<div class="plots">{"".join(imgs)}</div>'
        links = [f'<a href="{_e(Path(os.path.relpath(path.resolve(), self.page_dir.resolve())).as_posix())}">'
                 f"{_e(label)}</a>" for label, path in files]
        return ('<p class="note">Plots (linked, not embedded: the page holds the first stops\' plots, '
                f'up to its plot budget): {", ".join(links)}</p>')


def _stops_section(run_dir: Path, plan: dict, plots: _Plots) -> str:
    stops = plan["stops"]
    if not stops:
        return f'<p class="note">No stops: {_e(plan["reason"] or plan["status"])}</p>'
    rows = [[_e(s["id"]), _pose_cell(s["pose"]), _viewpoints_cell(s["viewpoints"]),
             _e(_num(s.get("duration_s"), 2, " s")), _badge(s["status"], {"done"}), _e(s["reason"])]
            for s in stops]
    out = _table(["stop", "pose", "viewpoints", "motion", "status", "reason"], rows, (3,))
    for s in stops:
        out += f"<h3>Stop {_e(s['id'])}</h3>"
        folder = _stop_dir(run_dir, s)
        files = [(label, folder / name) for name, label in STOP_PLOTS
                 if _is_png(folder / name)] if folder else []
        out += (plots.html(s["id"], files) if files else
                f'<p class="note">No plots for this stop ({_e(s["status"])}'
                f'{": " + _e(s["reason"]) if s["reason"] else ""}).</p>')
    return out


def _margin_cell(factor: float | None) -> str:
    """limit / field as a factor, a badge: ≥ 1 holds."""
    if factor is None:
        return _e("–")
    return _badge(f"{factor:.2f}×", {f"{factor:.2f}×"} if factor >= 1.0 else set())


def _field_section(plan: dict) -> str:
    """The insulation check at each stop's closest approach to a cable (`inspect --field-check`)."""
    records = plan["field_check"]
    if not records:
        return '<p class="note">No stop was done, so none was checked.</p>'
    rows = []
    for r in records:
        common = [_e(r["stop"]), _e(_num(r["t_s"], 2, " s")), _e(r["cable"]),
                  _e(_num(1000 * r["distance_m"], 1, " mm")), _badge(r["status"], {"checked"})]
        if r["status"] != "checked":
            rows.append([*common, "", "", "", "", _e(r["reason"])])
            continue
        m = r["margins"]
        planes = ", ".join(f"{p['name']} {p['potential_kv_min']:.1f}–{p['potential_kv_max']:.1f}"
                           for p in r["planes"])
        rows.append([*common, _e(_num(r["max_field_air_kv_per_m"], 0)), _margin_cell(m["air_factor"]),
                     _e(_num(r["max_field_solid_kv_per_m"], 0)), _margin_cell(m["epoxy_factor"]),
                     _e(planes)])
    limits = next((r["margins"] for r in records if r["status"] == "checked"), None)
    air, epoxy = (None, None) if limits is None else (
        _e(_num(limits["air_breakdown_kv_per_m"], 0)), _e(_num(limits["epoxy_strength_kv_per_m"], 0)))
    note = ("" if limits is None else
            f'<p class="note">Margin = limit / largest |E|; 1× or more holds. Air: the largest |E| '
            f"in the air near the arm's bodies against breakdown at {air} kV/m; epoxy: inside the "
            f"arm's bodies against {epoxy} kV/m. P1 elements: the maxima at sharp edges grow with "
            "mesh refinement.</p>")
    head = ["stop", "at", "cable", "probe to jacket", "status", "|E| air, kV/m", "air margin",
            "|E| epoxy, kV/m", "epoxy margin", "planes (kV) / reason"]
    return _table(head, rows, (1, 3, 5, 7)) + note


def _page(run_dir: Path, plan: dict, view: dict | None, plots: _Plots) -> str:
    title = f"tendonplan inspection: {plan.get('scene', run_dir.name)}"
    data = {"plan": plan, "scene_view": view}
    return "\n".join([
        "<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
        f'<meta http-equiv="Content-Security-Policy" content="{_e(CSP)}">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>{_e(title)}</title>", f"<style>{report_assets.CSS}</style></head><body>",
        f"<header><h1>Inspection report</h1><p class=\"sub\">{_e(title)}</p></header>",
        f'<section id="summary"><h2>Summary</h2>{_summary(plan)}</section>',
        f'<section id="scene"><h2>Scene</h2>{_scene_section(view)}</section>',
        f'<section id="coverage"><h2>Coverage</h2>{_coverage_section(run_dir, plan, view)}</section>',
        f'<section id="stops"><h2>Stops</h2>{_stops_section(run_dir, plan, plots)}</section>',
        (f'<section id="field"><h2>Insulation check</h2>{_field_section(plan)}</section>'
         if "field_check" in plan else ""),
        f'<script type="application/json" id="tp-data">{_embedded_json(data)}</script>',
        f"<script>{report_assets.script()}</script>", "</body></html>", ""])
