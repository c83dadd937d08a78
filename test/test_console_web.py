"""The console's actions (exo_ros.console.service) and its web app (exo_ros.console.web) over
a stand-in runner: every action logged and handed on for the bag, the STOP rules, the bind
and token rules, the assets shipped in the package and the page's security headers.
"""

import asyncio
import json
import shutil
from pathlib import Path

import pytest
from aiohttp.test_utils import TestClient, TestServer
from paths import PATIENTS, ROOT

from exo_ros.console.live import LiveState
from exo_ros.console.requests import RequestError
from exo_ros.console.service import RELEASE_STEPS, ConsoleService
from exo_ros.console.web import (
    CSP,
    STATIC,
    check_bind,
    foreign_request,
    is_loopback,
    make_app,
)
from exo_ros.schema import ConfigError

EXERCISES = ROOT / "config" / "exercises.yaml"
START = {"patient": "subject2_65kg_170cm", "exercise": "knee_sine_20deg_0p5hz",
         "rom_scale": 0.5, "mode": "follow"}


class FakeRunner:
    """Records what the service asked of the graph."""

    def __init__(self):
        self.calls = []
        self.events = []
        self.refuse_start = ""

    def press_estop(self, pressed):
        self.calls.append(("estop", pressed))

    def start_session(self, request, folder):
        if self.refuse_start:
            raise ConfigError(self.refuse_start)
        self.calls.append(("start", request.describe(), folder))

    def finish_session(self):
        folder = next(c[2] for c in reversed(self.calls) if c[0] == "start")
        folder.mkdir(parents=True)
        (folder / "report.md").write_text("# Session report\n")
        (folder / "metrics.json").write_text(json.dumps({"joints": {}, "events": []}))
        (folder / "angles.png").write_bytes(b"\x89PNG")
        self.calls.append(("finish",))
        return folder / "report.md"

    def reset(self):
        self.calls.append(("reset",))
        return "motors: done; controller: faults cleared"

    def record_event(self, event):
        self.events.append(event)


@pytest.fixture
def service(tmp_path):
    shutil.copy(PATIENTS / "subject2_65kg_170cm.yaml", tmp_path)
    lines = []
    svc = ConsoleService(FakeRunner(), LiveState(), tmp_path, EXERCISES, log=lines.append,
                         wall_clock=lambda: 1798182000.0)
    svc.lines = lines
    return svc


def test_every_action_is_logged_with_time_and_source_and_handed_on_for_the_bag(service):
    runner = service.runner
    service.start(START, "page at 127.0.0.1")
    service.stop("page at 127.0.0.1")
    service.release("page at 127.0.0.1")
    service.reset("page at 127.0.0.1")
    service.finish("page at 127.0.0.1")
    assert [e.action for e in runner.events] == ["start", "stop", "release", "reset", "finish"]
    assert all(e.source == "page at 127.0.0.1" and e.time == 1798182000.0
               for e in runner.events)
    assert [c[0] for c in runner.calls] == ["start", "estop", "estop", "reset", "finish"]
    assert runner.calls[1:3] == [("estop", True), ("estop", False)]
    assert len(service.lines) == 5
    assert all(line.startswith("exo_console: 20") and " by page at 127.0.0.1" in line
               for line in service.lines)
    assert "start by page at 127.0.0.1: patient subject2" in service.lines[0]
    folder = runner.calls[0][2]
    assert folder.parent == service.patients_dir / "sessions" / "subject2"
    assert service.live.session["state"] == "finished"
    assert service.report()["plots"] == ["angles.png"]


def test_a_refused_start_is_recorded_and_nothing_starts(service):
    with pytest.raises(RequestError, match="rom_scale 2 outside"):
        service.start({**START, "rom_scale": 2}, "page at 127.0.0.1")
    service.runner.refuse_start = "can_driver did not become active"
    with pytest.raises(RequestError, match="did not become active"):
        service.start(START, "page at 127.0.0.1")
    assert [e.action for e in service.runner.events] == ["refused", "refused"]
    assert service.runner.calls == [] and service.folder is None
    assert service.live.session == {"state": "idle"}


def test_one_session_at_a_time_and_none_while_stop_is_pressed(service):
    service.start(START, "a")
    with pytest.raises(RequestError, match="a session is running"):
        service.start(START, "a")
    service.finish("a")
    with pytest.raises(RequestError, match="no session is running"):
        service.finish("a")
    service.stop("a")
    with pytest.raises(RequestError, match="STOP is pressed: release it"):
        service.start(START, "a")
    with pytest.raises(RequestError, match="release it first"):
        service.reset("a")  # Reset is a separate step after the release
    service.release("a")
    assert service.reset("a").startswith("motors: done")


def test_a_release_the_runner_refuses_leaves_stop_pressed(service):
    service.stop("a")

    def refuse(pressed):
        if not pressed:
            raise ConfigError("1 other publisher(s) on /estop")

    service.runner.press_estop = refuse
    with pytest.raises(RequestError, match="other publisher"):
        service.release("a")
    assert service.live.console_pressed is True
    assert [e.action for e in service.runner.events] == ["stop", "refused"]


def test_the_release_steps_are_the_explicit_ones():
    text = " ".join(RELEASE_STEPS)
    assert "Release STOP" in text and "Reset" in text and "elsewhere" in text


def test_a_failing_bag_never_stops_an_action(service):
    def broken(event):
        raise RuntimeError("bag closing")

    service.runner.record_event = broken
    service.stop("a")
    assert service.runner.calls == [("estop", True)]
    assert "event not recorded in the bag: bag closing" in service.lines[-1]


@pytest.mark.parametrize(("host", "loopback"), [
    ("127.0.0.1", True), ("127.1.2.3", True), ("::1", True), ("localhost", True),
    ("0.0.0.0", False), ("192.0.2.10", False), ("example.org", False)])
def test_loopback(host, loopback):
    assert is_loopback(host) is loopback


def test_binding_elsewhere_needs_the_flag_and_a_token_and_says_so():
    assert check_bind("127.0.0.1", False, "") == ""
    with pytest.raises(ConfigError, match="needs --allow-remote and --token"):
        check_bind("0.0.0.0", False, "x" * 20)
    with pytest.raises(ConfigError, match="--token of at least 16"):
        check_bind("0.0.0.0", True, "short")
    assert "WARNING: serving on 0.0.0.0" in check_bind("0.0.0.0", True, "x" * 20)


def test_another_sites_page_cannot_act_through_the_browser():
    ok = ("POST", "127.0.0.1:8080", "http://127.0.0.1:8080", "application/json", True)
    assert foreign_request(*ok) == ""
    assert foreign_request("POST", "127.0.0.1:8080", None, "application/json", True) == ""
    assert foreign_request("GET", "localhost:8080", None, "", True) == ""
    assert foreign_request("GET", "[::1]:8080", None, "", True) == ""
    assert "Origin 'http://evil.example'" in foreign_request(
        "POST", "127.0.0.1:8080", "http://evil.example", "application/json", True)
    assert "application/json" in foreign_request("POST", "127.0.0.1:8080", None,
                                                 "text/plain", True)
    assert "is not this machine" in foreign_request("GET", "evil.example:8080", None, "",
                                                    True)  # DNS rebinding
    assert foreign_request("GET", "192.0.2.10:8080", None, "", False) == ""  # --allow-remote


def test_the_assets_ship_in_the_package_and_refer_to_nothing_outside():
    names = sorted(p.name for p in STATIC.iterdir())
    assert names == ["console.css", "console.js", "index.html"]
    setup = (ROOT / "setup.py").read_text()
    assert '"static/*.html", "static/*.js", "static/*.css"' in setup
    for path in STATIC.iterdir():
        text = path.read_text()
        assert "http://" not in text and "https://" not in text and "//cdn" not in text, path


def run(coro_fn, service, token=""):
    async def main():
        client = TestClient(TestServer(make_app(service, token)))
        await client.start_server()
        try:
            return await coro_fn(client)
        finally:
            await client.close()

    return asyncio.run(main())


def test_the_api_over_http(service):
    async def story(client):
        page = await client.get("/")
        assert page.status == 200 and "STOP" in await page.text()
        assert page.headers["Content-Security-Policy"] == CSP
        assert (await client.get("/static/console.js")).status == 200
        config = await (await client.get("/api/config")).json()
        assert [p["key"] for p in config["patients"]] == ["subject2_65kg_170cm"]
        assert "knee_sine_20deg_0p5hz" in config["exercises"]
        bad = await client.post("/api/session/start", json={**START, "gains": {"knee": 1}})
        assert bad.status == 400
        assert "gains: not accepted from the console" in (await bad.json())["error"]
        junk = await client.post("/api/session/start", data="{not json",
                                 headers={"Content-Type": "application/json"})
        assert "JSON object" in (await junk.json())["error"]
        ok = await client.post("/api/session/start", json=START)
        assert (await ok.json())["ok"] is True
        state = await (await client.get("/api/state")).json()
        assert state["session"]["state"] == "running"
        assert state["joints"]["knee"]["limits"]["max_deg"] == 120.0
        assert (await client.post("/api/stop", data="x")).status == 403  # no JSON: refused
        stop = await client.post("/api/stop", json={})
        assert (await stop.json())["ok"] is True
        assert (await (await client.get("/api/state")).json())["estop"]["console"] is True
        done = await (await client.post("/api/session/finish", json={})).json()
        assert done["ok"] and done["message"].endswith("report.md")
        report = (await (await client.get("/api/report")).json())["report"]
        assert report["plots"] == ["angles.png"]
        assert (await client.get("/api/report/angles.png")).status == 200
        assert (await client.get("/api/report/..%2Fsecret.png")).status == 404
        assert (await client.get("/api/report/report.md")).status == 404
        progress = await client.get("/api/progress/subject2_65kg_170cm")
        assert progress.status == 400  # the stand-in's folder has no bag
        assert "no finished session" in (await progress.json())["error"]
        return True

    assert run(story, service)
    assert [e.action for e in service.runner.events] == ["refused", "refused", "start",
                                                         "stop", "finish"]


def test_with_a_token_every_request_must_carry_it(service):
    token = "t" * 20

    async def story(client):
        assert (await client.get("/api/state")).status == 403
        assert (await client.post("/api/stop", json={})).status == 403
        assert (await client.get("/api/state", headers={"X-Exo-Token": "wrong"})).status == 403
        assert (await client.get("/api/state", headers={"X-Exo-Token": token})).status == 200
        assert (await client.get(f"/?token={token}")).status == 200
        return True

    assert run(story, service, token)
    assert service.runner.calls == []  # the refused STOP did nothing


def test_the_report_of_no_session_is_none(service):
    assert service.report() is None
    assert isinstance(STATIC, Path)


def test_the_progress_view_of_one_patients_sessions(service):
    from exo_ros.recording.synthetic import exercise_session, write_bag

    text = (PATIENTS / "subject2_65kg_170cm.yaml").read_text()
    root = service.patients_dir / "sessions" / "subject2"
    t0, week = 1_700_000_000 * 10**9, 7 * 86_400 * 10**9
    for i, amplitude in enumerate((0.2, 0.3)):
        entries = exercise_session(t0 + i * week, duration=4.0, rate=50.0,
                                   amplitude={"knee": amplitude, "ankle": amplitude / 2})
        write_bag(root / f"2023111{i}-090000" / "bag", entries,
                  custom_data={"exo_ros.patient_yaml": text})

    async def story(client):
        view = await (await client.get("/api/progress/subject2_65kg_170cm")).json()
        assert view["ok"] and view["sessions"] == 2 and view["plot"] == "progress.png"
        assert "subject2" in view["markdown"]
        png = await client.get("/api/progress/subject2_65kg_170cm/progress.png")
        assert png.status == 200 and (await png.read()).startswith(b"\x89PNG")
        assert (await client.get("/api/progress/nobody/progress.png")).status == 404
        return True

    assert run(story, service)
    assert (root / "progress" / "progress.csv").is_file()
