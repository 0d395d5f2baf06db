"""report.html: a self-contained page from a run folder's files, checked by parsing it and by
loading it in a real headless Chromium over the DevTools protocol (pipe transport, stdlib only).

The run folder is built from real stage outputs: `tendonplan stops` on a 4 m `rect` (one cable)
gives the stops, viewpoints, coverage and coverage.png; `tendonplan plan` + `tendonplan time`
give a real timed trajectory folder (the free-space path of tests/test_time_cli.py, which the
pipeline's own per-stop motion will replace) whose probe-tip positions at the stop's mount are
the probe path. Only the assembly into plan.json / scene_view.json is this fixture's.
"""

from __future__ import annotations

import base64
import contextlib
import fcntl
import io
import json
import os
import queue
import shutil
import subprocess
import sys
import threading
import time
from html.parser import HTMLParser
from pathlib import Path
from typing import Any, NoReturn

import numpy as np
import pytest
from test_stops import CABLE
from test_stops import SMALL_PRESET as STOPS_PRESET

from tendonplan.cli import main
from tendonplan.errors import UserInputError
from tendonplan.report.html import STOP_PLOTS, render_report
from tendonplan.report.report_assets import PATH_RGB, coverage_rgb

# tests/test_stops.py's small preset without the diagnoses (4 s of the stage's 8 s here).
SMALL_PRESET = (STOPS_PRESET.replace("max_ik_calls = 80", "max_ik_calls = 40")
                .replace("max_diagnoses = 6", "max_diagnoses = 0")
                .replace("diagnose_stops = 1", "diagnose_stops = 0"))
START = ["11.5", "17.2", "17.2", "-34.4", "0", "0", "0"]
GOAL = ["11.5", "17.2", "17.2", "34.4", "0", "0", "0"]
EVIL = "</script><b>bold</b><img src=http://example.com/x.png>"


def _cli(argv: list[str]) -> str:
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(argv) == 0, argv
    return out.getvalue()


# --- the run folder (fixture) ---------------------------------------------------------------------

@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from tendonplan.report.trajectory import read_trajectory
    from tendonplan.robot import paper_arm_robot
    from tendonplan.scene import CarrierPose, build_scene, load_scene

    root = tmp_path_factory.mktemp("report")
    scene_toml = build_scene("rect", length_m=4.0).write(root / "scene")
    preset = root / "small.toml"
    preset.write_text(SMALL_PRESET)
    _cli(["stops", str(scene_toml), "-o", str(root / "stops"), "--preset", str(preset),
          "--cables", CABLE, "--max-ik-calls", "40"])
    stops = json.loads((root / "stops" / "stops.json").read_text())
    assert stops["status"] == "planned" and stops["stops"]
    run = root / "run"
    run.mkdir()
    shutil.copy(root / "stops" / "coverage.png", run / "coverage.png")
    first = stops["stops"][0]["id"]
    path_json = root / "path.json"
    path_json.write_text(_cli(["plan", "--json", "--deg", "--start", *START, "--goal", *GOAL]))
    timed = json.loads(_cli(["time", str(path_json), "-o", str(run / first), "--json"]))
    traj = read_trajectory(run / first / "trajectory.csv")

    plan_stops = [{"id": s["id"], "pose": s["pose"], "viewpoints": s["viewpoints"],
                   "status": "done" if s["id"] == first else "failed",
                   "reason": "" if s["id"] == first else "not timed by this fixture",
                   "trajectory": f"{first}/trajectory.csv" if s["id"] == first else None,
                   "duration_s": timed["duration_s"] if s["id"] == first else None}
                  for s in stops["stops"]]
    keys = ("id", "cable", "position", "approach", "stop", "status", "reason", "q")
    plan = {"status": stops["status"], "reason": stops["reason"], "scene": stops["scene"],
            "preset": stops["preset"], "seed": stops["seed"], "stops": plan_stops,
            "viewpoints": [{k: v[k] for k in keys} for v in stops["viewpoints"]],
            "coverage": stops["coverage"], "timings": stops["timings"] | {"timing": timed["solve_ms"] / 1e3},
            "counts": stops["counts"]}
    scene = load_scene(scene_toml)
    pose = CarrierPose(*plan_stops[0]["pose"])
    arm = paper_arm_robot().with_mount(pose.se3())
    tips = [arm.state(q).tip_position.tolist() for q in traj.q[::10]]
    per_cable = stops["coverage"]["per_cable"]
    view = {"structure": {"vertices": scene.mesh.vertices.tolist(), "faces": scene.mesh.faces.tolist()},
            "cables": [{"id": c.id, "points": np.asarray(c.points).tolist(), "radius_m": c.radius_m,
                        "coverage": per_cable.get(c.id)} for c in scene.cables],
            "stops": [{"id": s["id"], "pose": s["pose"]} for s in plan_stops],
            "probe_paths": [{"stop": first, "points": tips}]}
    (run / "plan.json").write_text(json.dumps(plan))
    (run / "scene_view.json").write_text(json.dumps(view))
    return run


@pytest.fixture(scope="module")
def report(run_dir: Path) -> Path:
    out = render_report(run_dir)
    assert out == run_dir / "report.html"
    return out


def _variant(run_dir: Path, tmp_path: Path, edit_plan=None, edit_view=None) -> Path:
    """A copy of the run folder with plan.json / scene_view.json edited in place."""
    run = tmp_path / "run"
    shutil.copytree(run_dir, run, ignore=shutil.ignore_patterns("report.html"))
    for name, edit in (("plan.json", edit_plan), ("scene_view.json", edit_view)):
        if edit is not None:
            data = json.loads((run / name).read_text())
            edit(data)
            (run / name).write_text(json.dumps(data))
    return run


# --- parsing the page -----------------------------------------------------------------------------

class _Page(HTMLParser):
    """Tags, attributes and the embedded JSON of a page."""

    def __init__(self, text: str) -> None:
        super().__init__(convert_charrefs=True)
        self.tags: list[tuple[str, dict[str, str | None]]] = []
        self.json_blocks: list[str] = []
        self.scripts: list[str] = []
        self._in: str | None = None
        self.feed(text)
        self.close()

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.tags.append((tag, dict(attrs)))
        if tag == "script":
            self._in = "json" if dict(attrs).get("type") == "application/json" else "js"

    def handle_endtag(self, tag: str) -> None:
        if tag == "script":
            self._in = None

    def handle_data(self, data: str) -> None:
        if self._in == "json":
            self.json_blocks.append(data)
        elif self._in == "js":
            self.scripts.append(data)

    def data(self) -> dict:
        assert len(self.json_blocks) == 1
        return json.loads(self.json_blocks[0])


def _assert_offline(page: _Page) -> None:
    for tag, attrs in page.tags:
        for key in ("src", "href", "srcset", "action", "poster", "data"):
            value = (attrs.get(key) or "").strip().lower()
            assert not value.startswith(("http:", "https:", "//")), (tag, key, value)
        if tag == "img":
            assert (attrs.get("src") or "").startswith("data:image/png;base64,"), attrs
        assert not (tag == "script" and "src" in attrs) and tag != "link", (tag, attrs)


def test_the_page_is_self_contained_and_its_data_round_trips(report: Path, run_dir: Path) -> None:
    text = report.read_text(encoding="utf-8")
    page = _Page(text)
    _assert_offline(page)
    plan = json.loads((run_dir / "plan.json").read_text())
    view = json.loads((run_dir / "scene_view.json").read_text())
    assert page.data() == {"plan": plan, "scene_view": view}  # every number, exactly
    imgs = [a for t, a in page.tags if t == "img"]
    assert len(imgs) == 1 + 3 * sum(s["status"] == "done" for s in plan["stops"])  # coverage + plots
    png = base64.b64decode(imgs[0]["src"].split(",", 1)[1])
    assert png == (run_dir / "coverage.png").read_bytes()
    assert f"{100 * plan['coverage']['total']:.1f} %" in text
    for reason, area in plan["coverage"]["area_by_reason_m2"].items():
        assert reason in text and f"{area:.4f} m²" in text
    for s in plan["stops"]:
        assert f"Stop {s['id']}" in text
    assert f"{plan['stops'][0]['duration_s']:.2f} s" in text
    assert sum(len(s) for s in page.scripts) > 5000 and "Content-Security-Policy" in text


def _hostile_plan(plan: dict) -> None:
    """Markup in a cable id, a stop's reason and a reason label: user data, to be shown as text."""
    plan["coverage"]["per_cable"] = {EVIL: plan["coverage"]["per_cable"][CABLE]}
    plan["stops"][0]["reason"] = EVIL
    plan["coverage"]["area_by_reason_m2"][EVIL] = 0.5


def _hostile_view(view: dict) -> None:
    view["cables"][0]["id"] = view["stops"][0]["id"] = EVIL


def test_user_data_cannot_inject_markup(run_dir: Path, tmp_path: Path) -> None:
    out = render_report(_variant(run_dir, tmp_path, _hostile_plan, _hostile_view))
    page = _Page(out.read_text(encoding="utf-8"))
    _assert_offline(page)
    assert not [t for t, _ in page.tags if t == "b"]
    assert EVIL in page.data()["plan"]["coverage"]["per_cable"]
    assert page.data()["scene_view"]["cables"][0]["id"] == EVIL


def test_missing_optional_pieces_and_nothing_reached_still_render(run_dir: Path, tmp_path: Path) -> None:
    def nothing(plan: dict) -> None:
        plan.update(status="nothing-reached", reason="no stop reaches any viewpoint", stops=[])
        plan["coverage"] |= {"total": 0.0, "per_cable": dict.fromkeys(plan["coverage"]["per_cable"], 0.0)}

    run = _variant(run_dir, tmp_path, nothing)
    (run / "scene_view.json").unlink()
    (run / "coverage.png").unlink()
    text = render_report(run, tmp_path / "elsewhere" / "r.html").read_text(encoding="utf-8")
    assert "No 3D view" in text and "No coverage picture" in text and "no stop reaches any viewpoint" in text
    assert _Page(text).data()["scene_view"] is None


def test_a_stop_without_plots_says_why(run_dir: Path, tmp_path: Path) -> None:
    def failed(plan: dict) -> None:
        plan["stops"][0] |= {"status": "failed", "reason": "every viewpoint failed", "trajectory": None,
                             "duration_s": None}
        plan["stops"].append(dict(plan["stops"][0], id="../../etc"))  # never read outside the run

    run = _variant(run_dir, tmp_path, failed, lambda v: v.pop("probe_paths"))
    shutil.rmtree(run / json.loads((run / "plan.json").read_text())["stops"][0]["id"])
    text = render_report(run).read_text(encoding="utf-8")
    assert "No plots for this stop (failed: every viewpoint failed)" in text
    assert [t for t, _ in _Page(text).tags if t == "img"] == ["img"]  # the coverage picture only


def test_plots_beyond_the_budget_are_linked_to_their_files(run_dir: Path, tmp_path: Path) -> None:
    """The 10 m default job's 576 plots made a 115 MB page: past `plot_budget_bytes` a stop's plots
    are links, relative to the page, to the PNGs of the run; within it they are embedded."""
    plan = json.loads((run_dir / "plan.json").read_text())
    [done] = [s for s in plan["stops"] if s["status"] == "done"]
    files = [run_dir / done["id"] / name for name, _ in STOP_PLOTS]
    page_dir = tmp_path / "elsewhere"
    page = _Page(render_report(run_dir, page_dir / "r.html", plot_budget_bytes=0).read_text("utf-8"))
    _assert_offline(page)
    assert [t for t, _ in page.tags if t == "img"] == ["img"]  # the coverage picture only
    links = [a["href"] for t, a in page.tags if t == "a" and a.get("href")]
    assert [(page_dir / h).resolve() for h in links] == [f.resolve() for f in files]
    exact = sum(f.stat().st_size for f in files)
    page = _Page(render_report(run_dir, page_dir / "r.html", plot_budget_bytes=exact).read_text("utf-8"))
    assert len([t for t, _ in page.tags if t == "img"]) == 4
    assert not [a for t, a in page.tags if t == "a" and a.get("href")]


@pytest.mark.parametrize(("name", "text", "message"), [
    ("plan.json", "{not json", "plan.json: not valid JSON"),
    ("plan.json", "[1, 2]", "plan.json: must hold a JSON object"),
    ("plan.json", '{"status": "planned", "reason": "", "stops": [], "viewpoints": []}',
     "plan.json: key 'coverage' is missing"),
    ("plan.json", '{"status": "planned", "reason": "", "stops": [{"id": "s", "pose": [1, 2]}]}',
     "plan.json: key 'stops[0].pose' must be a list of 5 numbers"),
    ("plan.json", '{"status": "planned", "reason": "", "stops": [], "viewpoints": [], '
                  '"coverage": {"total": NaN, "per_cable": {}}}', "plan.json: holds NaN"),
    ("scene_view.json", '{"structure": {"vertices": [[0, 0, 0]], "faces": [[0, 0, 5]]}, "cables": []}',
     "scene_view.json: key 'structure.faces[0]' must be 3 vertex indices in 0..0"),
    ("scene_view.json", '{"cables": [{"id": "c", "points": [[0, 0]], "radius_m": 0.05}]}',
     "scene_view.json: key 'cables[0].points' must be a list of [x, y, z] points"),
])
def test_malformed_json_is_one_line_naming_the_file_and_key(run_dir: Path, tmp_path: Path, name: str,
                                                            text: str, message: str) -> None:
    run = _variant(run_dir, tmp_path)
    (run / name).write_text(text)
    with pytest.raises(UserInputError) as info:
        render_report(run)
    assert message in str(info.value) and "\n" not in str(info.value)
    assert not (run / "report.html").exists()


def test_no_plan_is_refused(tmp_path: Path) -> None:
    with pytest.raises(UserInputError, match=r"plan\.json: no such file"):
        render_report(tmp_path)


def test_the_renderer_imports_no_planner() -> None:
    code = ("import sys, tendonplan.report.html; "
            "print(sorted(m for m in sys.modules if m.startswith(('tendonplan.plan', 'tendonplan.robot', "
            "'tendonplan.scene', 'numpy', 'matplotlib'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


# --- the browser ----------------------------------------------------------------------------------

CHROMIUM = "/usr/bin/chromium"
INSTALL = ["apt-get", "install", "-y", "--no-install-recommends", "chromium"]


def _install_chromium() -> str:
    """Install Debian's chromium (as root, non-interactive); '' on success, else why not."""
    if os.geteuid() != 0:
        return f"chromium is not installed and this process is not root, so `{' '.join(INSTALL)}` cannot run"
    if shutil.which("apt-get") is None:
        return "chromium is not installed and there is no apt-get to install it with"
    env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
    run = lambda cmd: subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=1800)  # noqa: E731
    result = run(INSTALL)
    if result.returncode != 0:  # a fresh image may have no package lists yet
        run(["apt-get", "update"])
        result = run(INSTALL)
    if result.returncode != 0 or not Path(CHROMIUM).exists():
        tail = (result.stderr or result.stdout).strip().splitlines()[-1:] or ["no output"]
        return f"`{' '.join(INSTALL)}` failed: {tail[0]}"
    return ""


@pytest.fixture(scope="session")
def chromium() -> str:
    """The browser's path; installed from the system packages when missing. Without it the test
    is skipped saying why, except under CI=true, where it fails."""
    why = "" if Path(CHROMIUM).exists() else _install_chromium()
    if why:
        _no_browser(why)
    return CHROMIUM


def _no_browser(why: str) -> NoReturn:
    if os.environ.get("CI", "").lower() == "true":
        pytest.fail(f"CI=true and no browser: {why}", pytrace=False)
    pytest.skip(why)


def test_without_a_browser_it_skips_saying_why_but_fails_under_ci(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(os, "geteuid", lambda: 1000)
    why = _install_chromium()
    assert why.startswith("chromium is not installed and this process is not root")
    monkeypatch.delenv("CI", raising=False)
    with pytest.raises(pytest.skip.Exception, match="not root"):
        _no_browser(why)
    monkeypatch.setenv("CI", "true")
    with pytest.raises(pytest.fail.Exception, match="CI=true and no browser: chromium is not installed"):
        _no_browser(why)


class Browser:
    """Headless Chromium driven over --remote-debugging-pipe: NUL-terminated JSON messages on
    fds 3 (to the browser) and 4 (from it); no websocket library needed."""

    FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
             "--disable-component-update", "--disable-sync", "--no-first-run", "--disable-dev-shm-usage",
             "--disable-extensions", "--mute-audio", "--window-size=1280,900")

    def __init__(self, exe: str, profile: Path) -> None:
        to_r, self._to_w = os.pipe()
        self._from_r, from_w = os.pipe()

        def child_fds() -> None:  # in the child: the pipe ends onto fds 3 and 4
            a, b = fcntl.fcntl(to_r, fcntl.F_DUPFD, 10), fcntl.fcntl(from_w, fcntl.F_DUPFD, 10)
            os.dup2(a, 3)
            os.dup2(b, 4)

        self.log = profile / "chromium.log"
        with self.log.open("wb") as err:
            self.proc = subprocess.Popen([exe, *self.FLAGS, f"--user-data-dir={profile}",
                                          "--remote-debugging-pipe", "about:blank"],
                                         stdin=subprocess.DEVNULL, stdout=err, stderr=err,
                                         preexec_fn=child_fds, close_fds=False)
        os.close(to_r)
        os.close(from_w)
        self._inbox: queue.Queue[dict | None] = queue.Queue()
        self.events: list[dict] = []
        self._next = 0
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        buf = b""
        while chunk := os.read(self._from_r, 1 << 16):
            buf += chunk
            *messages, buf = buf.split(b"\0")
            for m in messages:
                self._inbox.put(json.loads(m))
        os.close(self._from_r)
        self._inbox.put(None)  # the browser is gone

    def _pump(self, deadline: float) -> dict:
        try:
            msg = self._inbox.get(timeout=max(deadline - time.monotonic(), 0.01))
        except queue.Empty:
            raise TimeoutError(f"chromium did not answer; its log: {self.log.read_text()[-2000:]}") from None
        if msg is None:
            raise RuntimeError(f"chromium exited; its log: {self.log.read_text()[-2000:]}")
        return msg

    def send(self, method: str, params: dict | None = None, session: str | None = None,
             timeout: float = 20.0) -> dict:
        self._next += 1
        msg: dict[str, Any] = {"id": self._next, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        os.write(self._to_w, json.dumps(msg).encode() + b"\0")
        deadline = time.monotonic() + timeout
        while True:
            reply = self._pump(deadline)
            if reply.get("id") == self._next:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply["result"]
            self.events.append(reply)

    def wait_event(self, method: str, session: str, since: int, timeout: float = 20.0) -> None:
        deadline = time.monotonic() + timeout
        while not any(e.get("method") == method and e.get("sessionId") == session
                      for e in self.events[since:]):
            self.events.append(self._pump(deadline))

    def evaluate(self, session: str, expression: str) -> Any:
        result = self.send("Runtime.evaluate", {"expression": expression, "awaitPromise": True,
                                                "returnByValue": True}, session)
        assert "exceptionDetails" not in result, result["exceptionDetails"]
        return result["result"].get("value")

    def open(self, path: Path) -> Tab:
        """A new tab with the page loaded and two animation frames drawn; its events recorded."""
        target = self.send("Target.createTarget", {"url": "about:blank"})["targetId"]
        session = self.send("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
        for domain in ("Runtime", "Log", "Network", "Page"):
            self.send(f"{domain}.enable", session=session)
        self.send("Emulation.setDeviceMetricsOverride", {"width": 1280, "height": 900,
                                                         "deviceScaleFactor": 1, "mobile": False}, session)
        since = len(self.events)
        self.send("Page.navigate", {"url": path.resolve().as_uri()}, session)
        self.wait_event("Page.loadEventFired", session, since)
        tab = Tab(self, session, since)
        tab.frames()
        return tab

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.send("Browser.close", timeout=5)
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()  # our own child, by its handle
            self.proc.wait()
        os.close(self._to_w)  # the reader thread ends on the browser's end of its pipe


class Tab:
    def __init__(self, browser: Browser, session: str, since: int) -> None:
        self.browser, self.session, self.since = browser, session, since

    def js(self, expression: str) -> Any:
        return self.browser.evaluate(self.session, expression)

    def frames(self) -> None:
        self.js("new Promise(r => requestAnimationFrame(() => requestAnimationFrame(() => r(true))))")

    def events(self, *methods: str) -> list[dict]:
        return [e for e in self.browser.events[self.since:]
                if e.get("sessionId") == self.session and e.get("method") in methods]

    def problems(self) -> list[dict]:
        """Console errors/warnings, uncaught exceptions and error log entries (CSP refusals too)."""
        out = self.events("Runtime.exceptionThrown")
        out += [e for e in self.events("Runtime.consoleAPICalled")
                if e["params"]["type"] in ("error", "warning", "assert")]
        out += [e for e in self.events("Log.entryAdded")
                if e["params"]["entry"]["level"] in ("error", "warning")]
        return out

    def canvas_rgba(self) -> np.ndarray:
        """The 3D view's pixels (H, W, 4) in 0..255, read back with canvas.toDataURL()."""
        import matplotlib.image

        uri = self.js("document.getElementById('tp-scene').toDataURL('image/png')")
        png = base64.b64decode(uri.split(",", 1)[1])
        return np.round(matplotlib.image.imread(io.BytesIO(png), format="png") * 255).astype(int)

    def drag_and_zoom(self) -> None:
        x, y = self.js("(() => { const c = document.getElementById('tp-scene'); c.scrollIntoView();"
                       " const r = c.getBoundingClientRect(); return [r.x + r.width / 2, r.y + r.height / 2];"
                       " })()")
        mouse = lambda kind, px, **kw: self.browser.send("Input.dispatchMouseEvent", {  # noqa: E731
            "type": kind, "x": px, "y": y, "button": "left", **kw}, self.session)
        mouse("mousePressed", x, buttons=1, clickCount=1)
        for dx in (20, 60, 120):
            mouse("mouseMoved", x + dx, buttons=1)
        mouse("mouseReleased", x + 120, buttons=0, clickCount=1)
        self.browser.send("Input.dispatchMouseEvent", {"type": "mouseWheel", "x": x, "y": y,
                                                       "deltaX": 0, "deltaY": -300}, self.session)
        self.frames()


@pytest.fixture(scope="module")
def browser(chromium: str, tmp_path_factory: pytest.TempPathFactory):
    b = Browser(chromium, tmp_path_factory.mktemp("chromium-profile"))
    yield b
    b.close()


@pytest.fixture(scope="module")
def tab(browser: Browser, report: Path) -> Tab:
    return browser.open(report)


def test_the_page_loads_in_chromium_without_console_errors(tab: Tab) -> None:
    assert tab.problems() == []
    assert tab.js("document.title").startswith("tendonplan inspection")
    assert tab.js("document.querySelectorAll('img').length") == tab.js(
        "[...document.images].filter(i => i.complete && i.naturalWidth > 0).length") > 0  # all decoded


def test_the_scene_is_drawn(tab: Tab, run_dir: Path) -> None:
    view = json.loads((run_dir / "scene_view.json").read_text())
    stats = tab.js("window.tendonplanView")
    assert stats["draws"] >= 1 and stats["triangles"] > 0.5 * len(view["structure"]["faces"])
    assert stats["stops"] == len(view["stops"]) and stats["pathSegments"] > 0
    assert stats["cableSegments"] >= sum(len(c["points"]) - 1 for c in view["cables"])
    rgba = tab.canvas_rgba()
    drawn = rgba[..., 3] > 0
    assert rgba.shape[0] > 300 and drawn.mean() > 0.05  # more than a blank canvas
    opaque = rgba[drawn & (rgba[..., 3] == 255)][:, :3]
    assert len(np.unique(opaque, axis=0)) > 50  # shading, cables, paths: many colours

    def pixels_of(rgb: tuple[int, int, int]) -> int:
        return int((np.abs(opaque - np.array(rgb)).max(axis=1) <= 2).sum())

    inspected = next(c for c in view["cables"] if c["coverage"] is not None)
    assert pixels_of(coverage_rgb(inspected["coverage"])) > 30  # the cable in its coverage colour
    assert pixels_of(PATH_RGB) > 30  # the probe path


def test_the_page_makes_no_network_requests(tab: Tab, report: Path) -> None:
    urls = [e["params"]["request"]["url"] for e in tab.events("Network.requestWillBeSent")]
    assert report.resolve().as_uri() in urls
    assert all(u.startswith(("file:", "data:")) for u in urls), urls


def test_drag_rotates_and_the_wheel_zooms(browser: Browser, report: Path) -> None:
    tab = browser.open(report)
    before, pixels = tab.js("window.tendonplanView"), tab.canvas_rgba()
    tab.drag_and_zoom()
    after = tab.js("window.tendonplanView")
    assert after["draws"] > before["draws"] and after["yaw"] < before["yaw"]
    assert after["distance"] < before["distance"]
    assert (tab.canvas_rgba() != pixels).any(axis=2).mean() > 0.01
    assert tab.problems() == []


def test_hostile_ids_and_bare_runs_load_cleanly(browser: Browser, run_dir: Path, tmp_path: Path) -> None:
    hostile = render_report(_variant(run_dir, tmp_path / "a", _hostile_plan, _hostile_view))
    tab = browser.open(hostile)
    assert tab.problems() == [] and tab.js("document.querySelectorAll('b').length") == 0
    stops = len(json.loads((run_dir / "scene_view.json").read_text())["stops"])
    assert tab.js("window.tendonplanView.stops") == stops
    bare = _variant(run_dir, tmp_path / "b", lambda p: p.update(status="nothing-reached", stops=[]))
    (bare / "scene_view.json").unlink()
    tab = browser.open(render_report(bare))
    assert tab.problems() == [] and tab.js("window.tendonplanView.draws") == 0


def test_the_harness_sees_errors_and_requests(browser: Browser, tmp_path: Path) -> None:
    """The checks above can fail: a page that logs an error, throws and fetches from the network
    is caught by all three."""
    page = tmp_path / "bad.html"
    page.write_text('<!DOCTYPE html><html><head><meta charset="utf-8"><title>bad</title></head><body>'
                    '<img src="http://127.0.0.1:9/x.png"><script>console.error("logged");'
                    'throw new Error("thrown");</script></body></html>')
    tab = browser.open(page)
    kinds = {e["method"] for e in tab.problems()}
    assert {"Runtime.consoleAPICalled", "Runtime.exceptionThrown"} <= kinds
    urls = [e["params"]["request"]["url"] for e in tab.events("Network.requestWillBeSent")]
    assert "http://127.0.0.1:9/x.png" in urls
