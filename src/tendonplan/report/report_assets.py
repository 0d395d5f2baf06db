"""The inline CSS and JavaScript of `report.html` (strings, so no package data is needed).

The 3D view is a canvas-2D renderer of its own: an orbit camera with a perspective projection,
the structure as flat-shaded translucent triangles drawn back to front (painter's order), then the
cables, probe paths and stops on top. Canvas 2D rather than WebGL: it draws the same in every
browser, headless ones without a GPU included, and needs no shader code.
"""

from __future__ import annotations

# Coverage colour scale, shared by the JS (cables) and the CSS legend: red at 0, yellow at 0.5,
# green at 1, interpolated linearly in RGB. Tests recompute a cable's colour from it.
COVERAGE_STOPS: tuple[tuple[int, int, int], ...] = ((211, 47, 47), (251, 192, 45), (46, 125, 50))
NOT_INSPECTED_RGB = (158, 158, 158)


def coverage_rgb(c: float) -> tuple[int, int, int]:
    """The scale's colour at coverage c in [0, 1], rounded as the JS rounds it."""
    c = min(max(c, 0.0), 1.0) * (len(COVERAGE_STOPS) - 1)
    k = min(int(c), len(COVERAGE_STOPS) - 2)
    f = c - k
    a, b = COVERAGE_STOPS[k], COVERAGE_STOPS[k + 1]
    return tuple(round(a[i] + (b[i] - a[i]) * f) for i in range(3))  # type: ignore[return-value]


def _css_rgb(rgb: tuple[int, int, int]) -> str:
    return f"rgb({rgb[0]}, {rgb[1]}, {rgb[2]})"


CSS = """
:root { --fg: #1f2328; --muted: #59636e; --line: #d1d9e0; --bg: #ffffff; --band: #f6f8fa; }
* { box-sizing: border-box; }
body { margin: 0 auto; max-width: 1180px; padding: 16px 24px 48px; color: var(--fg);
       background: var(--bg); font: 14px/1.45 system-ui, -apple-system, "Segoe UI", sans-serif; }
h1 { font-size: 22px; margin: 8px 0 2px; }
h2 { font-size: 17px; margin: 28px 0 8px; border-bottom: 1px solid var(--line); padding-bottom: 4px; }
h3 { font-size: 15px; margin: 18px 0 6px; }
.sub, .hint, .note { color: var(--muted); }
.hint { font-size: 12px; }
table { border-collapse: collapse; margin: 6px 0 12px; }
th, td { border: 1px solid var(--line); padding: 3px 8px; text-align: left; vertical-align: top; }
th { background: var(--band); font-weight: 600; }
td.num { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }
.badge { display: inline-block; padding: 0 8px; border-radius: 10px; font-weight: 600; }
.ok { background: #dafbe1; color: #116329; }
.bad { background: #ffebe9; color: #a40e26; }
.bar { display: inline-block; height: 10px; vertical-align: middle; border: 1px solid #8c959f; }
#tp-scene { width: 100%; height: 560px; display: block; border: 1px solid var(--line);
            background: #fbfbfc; cursor: grab; touch-action: none; }
#tp-scene:active { cursor: grabbing; }
.legend { display: flex; gap: 18px; align-items: center; margin: 6px 0; font-size: 12px; }
.scale { width: 180px; height: 12px; border: 1px solid #8c959f; display: inline-block;
         vertical-align: middle; margin: 0 6px;
         background: linear-gradient(to right, %(scale)s); }
.swatch { display: inline-block; width: 14px; height: 4px; vertical-align: middle; margin-right: 4px; }
img.plot { max-width: 100%; border: 1px solid var(--line); margin: 4px 0; }
.plots { display: grid; grid-template-columns: repeat(auto-fill, minmax(540px, 1fr)); gap: 8px; }
details summary { cursor: pointer; color: var(--muted); }
code { font-size: 12px; }
""".replace("%(scale)s", ", ".join(_css_rgb(c) for c in COVERAGE_STOPS))

# Drawn colours, also in the legend: probe paths, stop markers.
PATH_RGB = (21, 101, 192)
STOP_RGB = (33, 33, 33)

JS = r"""
(function () {
  "use strict";
  var data = JSON.parse(document.getElementById("tp-data").textContent);
  var view = data.scene_view;
  var canvas = document.getElementById("tp-scene");
  // What was drawn, read back by the browser test (and handy in a console).
  var stats = { draws: 0, triangles: 0, cableSegments: 0, stops: 0, pathSegments: 0 };
  window.tendonplanView = stats;
  if (!view || !canvas) { return; }
  var ctx = canvas.getContext("2d");
  var SCALE = __COVERAGE_STOPS__, GREY = __NOT_INSPECTED__, PATH = __PATH__, STOP = __STOP__;

  function rgb(c) { return "rgb(" + c[0] + "," + c[1] + "," + c[2] + ")"; }
  // The same scale as report_assets.coverage_rgb: piecewise linear through SCALE.
  function coverageRgb(c) {
    if (c === null || c === undefined) { return GREY; }
    var x = Math.min(Math.max(c, 0), 1) * (SCALE.length - 1);
    var k = Math.min(Math.floor(x), SCALE.length - 2), f = x - k, out = [];
    for (var i = 0; i < 3; i++) { out.push(Math.round(SCALE[k][i] + (SCALE[k + 1][i] - SCALE[k][i]) * f)); }
    return out;
  }

  // --- scene extent: the camera orbits the centre of everything there is to draw ---------------
  var structure = view.structure || { vertices: [], faces: [] };
  var cables = view.cables || [], stops = view.stops || [], paths = view.probe_paths || [];
  var all = structure.vertices.slice();
  cables.forEach(function (c) { all = all.concat(c.points); });
  paths.forEach(function (p) { all = all.concat(p.points); });
  stops.forEach(function (s) { all.push([s.pose[0], s.pose[1], s.pose[3]]); });
  if (all.length === 0) { return; }
  var lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
  all.forEach(function (p) {
    for (var i = 0; i < 3; i++) { lo[i] = Math.min(lo[i], p[i]); hi[i] = Math.max(hi[i], p[i]); }
  });
  var centre = [0, 1, 2].map(function (i) { return (lo[i] + hi[i]) / 2; });
  var radius = Math.max(0.5 * Math.hypot(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]), 0.1);
  var HOME = { yaw: -1.05, pitch: 0.45, distance: 1.8 * radius };
  var cam = { yaw: HOME.yaw, pitch: HOME.pitch, distance: HOME.distance };

  // --- camera: orbit about the centre, z up; `back` points from the centre to the eye ----------
  var basis, focal, width, height;
  function setCamera() {
    var cy = Math.cos(cam.yaw), sy = Math.sin(cam.yaw), cp = Math.cos(cam.pitch), sp = Math.sin(cam.pitch);
    var back = [cp * cy, cp * sy, sp], right = [-sy, cy, 0];
    var up = [back[1] * right[2] - back[2] * right[1], back[2] * right[0] - back[0] * right[2],
              back[0] * right[1] - back[1] * right[0]];
    basis = { back: back, right: right, up: up };
    focal = 0.5 * Math.min(width, height) / Math.tan(0.5 * 0.9);  // ~52° field of view
  }
  function dot(a, b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
  // Screen x, y (CSS px) and the depth from the eye (m); null behind the near plane.
  function project(p) {
    var d = [p[0] - centre[0], p[1] - centre[1], p[2] - centre[2]];
    var z = cam.distance - dot(d, basis.back);
    if (z < 0.02 * radius) { return null; }
    return [width / 2 + focal * dot(d, basis.right) / z, height / 2 - focal * dot(d, basis.up) / z, z];
  }

  // --- layers ------------------------------------------------------------------------------------
  function drawStructure() {
    var v = structure.vertices, tris = [];
    structure.faces.forEach(function (f) {
      var a = project(v[f[0]]), b = project(v[f[1]]), c = project(v[f[2]]);
      if (!a || !b || !c) { return; }
      // Flat shading under a headlight: |n · back| of the face's world normal.
      var p = v[f[0]], q = v[f[1]], r = v[f[2]];
      var u = [q[0] - p[0], q[1] - p[1], q[2] - p[2]], w = [r[0] - p[0], r[1] - p[1], r[2] - p[2]];
      var n = [u[1] * w[2] - u[2] * w[1], u[2] * w[0] - u[0] * w[2], u[0] * w[1] - u[1] * w[0]];
      var len = Math.hypot(n[0], n[1], n[2]) || 1;
      tris.push({ a: a, b: b, c: c, z: (a[2] + b[2] + c[2]) / 3, shade: Math.abs(dot(n, basis.back)) / len });
    });
    tris.sort(function (s, t) { return t.z - s.z; });  // far first
    ctx.lineWidth = 0.6;
    tris.forEach(function (t) {
      var g = Math.round(150 + 80 * t.shade);
      ctx.beginPath(); ctx.moveTo(t.a[0], t.a[1]); ctx.lineTo(t.b[0], t.b[1]); ctx.lineTo(t.c[0], t.c[1]);
      ctx.closePath();
      ctx.fillStyle = "rgba(" + g + "," + g + "," + (g + 8) + ",0.28)";
      ctx.strokeStyle = "rgba(96,104,112,0.35)";
      ctx.fill(); ctx.stroke();
    });
    stats.triangles = tris.length;
  }

  function polyline(points, style, widthOf) {
    var n = 0;
    for (var i = 1; i < points.length; i++) {
      var a = project(points[i - 1]), b = project(points[i]);
      if (!a || !b) { continue; }
      ctx.strokeStyle = style; ctx.lineWidth = widthOf((a[2] + b[2]) / 2);
      ctx.beginPath(); ctx.moveTo(a[0], a[1]); ctx.lineTo(b[0], b[1]); ctx.stroke();
      n++;
    }
    return n;
  }

  function drawCables() {
    ctx.lineCap = "round"; ctx.lineJoin = "round";
    // Far cables first, so a near one covers them (each cable's mean depth, painter's order).
    var depth = function (c) {
      var z = 0;
      c.points.forEach(function (p) {
        z -= dot([p[0] - centre[0], p[1] - centre[1], p[2] - centre[2]], basis.back);
      });
      return z / Math.max(c.points.length, 1);
    };
    cables.slice().sort(function (a, b) { return depth(b) - depth(a); }).forEach(function (c) {
      var diameter = function (z) { return Math.max(2.5, focal * 2 * c.radius_m / z); };
      // A dark outline under the colour reads as a tube against the structure.
      polyline(c.points, "rgba(40,40,40,0.55)", function (z) { return diameter(z) + 2; });
      stats.cableSegments += polyline(c.points, rgb(coverageRgb(c.coverage)), diameter);
    });
  }

  function drawPaths() {
    paths.forEach(function (p) {
      stats.pathSegments += polyline(p.points, rgb(PATH), function () { return 2; });
      var s = p.points.length ? project(p.points[0]) : null;
      if (s) {  // where the path starts
        ctx.fillStyle = rgb(PATH); ctx.beginPath(); ctx.arc(s[0], s[1], 3.5, 0, 2 * Math.PI); ctx.fill();
      }
    });
  }

  function drawStops() {
    ctx.font = "12px system-ui, sans-serif"; ctx.textBaseline = "middle";
    stops.forEach(function (s) {
      var x = s.pose[0], y = s.pose[1], yaw = s.pose[2], z = s.pose[3];
      var m = project([x, y, z]), ahead = project([x + 0.25 * Math.cos(yaw), y + 0.25 * Math.sin(yaw), z]);
      if (!m) { return; }
      if (ahead) {  // the carrier's heading
        ctx.strokeStyle = rgb(STOP); ctx.lineWidth = 2;
        ctx.beginPath(); ctx.moveTo(m[0], m[1]); ctx.lineTo(ahead[0], ahead[1]); ctx.stroke();
      }
      ctx.fillStyle = "#ffffff"; ctx.strokeStyle = rgb(STOP); ctx.lineWidth = 2;
      ctx.fillRect(m[0] - 5, m[1] - 5, 10, 10); ctx.strokeRect(m[0] - 5, m[1] - 5, 10, 10);
      ctx.fillStyle = rgb(STOP);
      ctx.fillText(String(s.id), m[0] + 9, m[1] - 9);  // canvas text: user data is never parsed
      stats.stops++;
    });
  }

  function drawAxes() {  // a small x/y/z triad in the lower left corner
    var o = [42, height - 42];
    var axes = [["x", [1, 0, 0], "#c62828"], ["y", [0, 1, 0], "#2e7d32"], ["z", [0, 0, 1], "#1565c0"]];
    axes.forEach(function (a) {
      var ex = o[0] + 26 * dot(a[1], basis.right), ey = o[1] - 26 * dot(a[1], basis.up);
      ctx.strokeStyle = a[2]; ctx.fillStyle = a[2]; ctx.lineWidth = 2;
      ctx.beginPath(); ctx.moveTo(o[0], o[1]); ctx.lineTo(ex, ey); ctx.stroke();
      ctx.fillText(a[0], ex + 3, ey);
    });
  }

  function draw() {
    var dpr = window.devicePixelRatio || 1;
    width = canvas.clientWidth || 800; height = canvas.clientHeight || 500;
    if (canvas.width !== Math.round(width * dpr) || canvas.height !== Math.round(height * dpr)) {
      canvas.width = Math.round(width * dpr); canvas.height = Math.round(height * dpr);
    }
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    ctx.clearRect(0, 0, width, height);
    setCamera();
    stats.cableSegments = 0; stats.stops = 0; stats.pathSegments = 0;
    drawStructure(); drawCables(); drawPaths(); drawStops(); drawAxes();
    stats.draws++;
    stats.yaw = cam.yaw; stats.pitch = cam.pitch; stats.distance = cam.distance;
  }

  var pending = false;
  function schedule() {
    if (!pending) { pending = true; requestAnimationFrame(function () { pending = false; draw(); }); }
  }

  // --- interaction: drag rotates, the wheel zooms, a double click goes home ----------------------
  var drag = null;
  canvas.addEventListener("pointerdown", function (e) {
    drag = { x: e.clientX, y: e.clientY };
    if (canvas.setPointerCapture) { canvas.setPointerCapture(e.pointerId); }
  });
  canvas.addEventListener("pointermove", function (e) {
    if (!drag) { return; }
    cam.yaw -= 0.008 * (e.clientX - drag.x);
    cam.pitch = Math.min(1.55, Math.max(-1.55, cam.pitch + 0.008 * (e.clientY - drag.y)));
    drag = { x: e.clientX, y: e.clientY };
    schedule();
  });
  ["pointerup", "pointercancel"].forEach(function (t) {
    canvas.addEventListener(t, function () { drag = null; });
  });
  canvas.addEventListener("wheel", function (e) {
    e.preventDefault();  // zoom the view, not the page
    cam.distance = Math.min(20 * radius, Math.max(0.05 * radius, cam.distance * Math.exp(0.0015 * e.deltaY)));
    schedule();
  }, { passive: false });
  canvas.addEventListener("dblclick", function () {
    cam.yaw = HOME.yaw; cam.pitch = HOME.pitch; cam.distance = HOME.distance; schedule();
  });
  window.addEventListener("resize", schedule);
  draw();  // at once, so the page is complete when it has loaded
})();
"""


def script() -> str:
    """The JS with the colour constants filled in."""
    return (JS.replace("__COVERAGE_STOPS__", str([list(c) for c in COVERAGE_STOPS]))
            .replace("__NOT_INSPECTED__", str(list(NOT_INSPECTED_RGB)))
            .replace("__PATH__", str(list(PATH_RGB))).replace("__STOP__", str(list(STOP_RGB))))
