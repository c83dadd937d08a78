"""The therapist's console driven in headless Chromium over one simulated session.

`exo_sim --console` serves the page (a subprocess in the netns, as a therapist starts it);
selenium drives Debian's chromium through chromedriver (both installed by ./dev.sh test). One
module-scoped session: start it from the page, see the live values change, see a fault
injected on sim_plant in words within 1 s, press STOP and see /estop true on the graph within
200 ms and the torque go to zero, release and reset it with the page's explicit steps, finish
and see the report (the page's actions listed in it); the browser's network log holds no
request outside loopback.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from urllib.parse import urlparse

import pytest
from paths import PATIENTS, ROOT
from rosproc import Probe, fresh_domain, needs_netns, wait_for

pytestmark = [pytest.mark.netns, pytest.mark.ros, pytest.mark.slow, needs_netns]

CHROMIUM, CHROMEDRIVER = "/usr/bin/chromium", "/usr/bin/chromedriver"
#: Flags of a closed machine: without the background-networking ones Chromium's own update,
#: sync and component requests are refused and it stalls; a fresh profile per run.
CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                  "--no-first-run", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync", "--window-size=1280,1500")
PATIENT = "subject2_65kg_170cm"
#: The status line while the session's follow mode has the leg.
TRACKING_WORDS = ("following", "engaging", "starting", "holding: master signal lost")
#: The issue's bounds: /estop on the graph after the click, a fault in words after injection.
ESTOP_WITHIN_S, FAULT_WITHIN_S = 0.2, 1.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def browser(profile: Path):
    if not (os.access(CHROMIUM, os.X_OK) and os.access(CHROMEDRIVER, os.X_OK)):
        # A skip of this netns layer test is a failure under CI (test/required_layers.py).
        pytest.skip("chromium and chromium-driver are not installed: ./dev.sh test installs "
                    "them (scripts/browser-deps.sh)")
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for flag in CHROMIUM_FLAGS:
        options.add_argument(flag)
    options.add_argument(f"--user-data-dir={profile}")
    options.set_capability("goog:loggingPrefs", {"performance": "ALL"})
    return webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)


@pytest.fixture(scope="module")
def console(tmp_path_factory):
    """exo_sim --console on a free loopback port, a probe on its domain, a browser on it."""
    root = tmp_path_factory.mktemp("console")
    patients = root / "patients"
    patients.mkdir()
    shutil.copy(PATIENTS / f"{PATIENT}.yaml", patients)
    port = _free_port()
    domain = fresh_domain()
    env = {**os.environ, "ROS_DOMAIN_ID": str(domain), "OPENBLAS_NUM_THREADS": "1",
           "PYTHONPATH": str(ROOT)}
    log = (root / "exo_sim.log").open("w")
    proc = subprocess.Popen([sys.executable, "-m", "exo_ros.cli.exo_sim", "--console",
                             "--patients", str(patients), "--port", str(port),
                             # 250 Hz: the loop of a shared, loaded test host (exo_sim's own
                             # tests run 500; the console's figures do not depend on it)
                             "--rate", "250"],
                            cwd=root, env=env, stdout=log, stderr=subprocess.STDOUT, text=True)
    probe = Probe(domain, clock=time.time)  # the page's clock: the press is timed there
    driver = None
    try:
        from std_msgs.msg import Bool

        from exo_ros.nodes.qos import ESTOP_VOLATILE_QOS

        probe.subscribe("/estop", Bool, ESTOP_VOLATILE_QOS)
        url = f"http://127.0.0.1:{port}/"

        def serving() -> bool:
            with socket.socket() as s:
                return s.connect_ex(("127.0.0.1", port)) == 0

        driver = browser(root / "profile")  # starts while exo_sim starts
        wait_for(serving, 30.0, "the console serving")
        driver.get(url)
        yield {"driver": driver, "probe": probe, "proc": proc, "patients": patients,
               "log": root / "exo_sim.log", "url": url}
    finally:
        proc.send_signal(signal.SIGINT)  # the console and the browser close side by side
        t0 = time.monotonic()
        if driver is not None:
            driver.quit()
        t1 = time.monotonic()
        probe.close()
        try:
            code = proc.wait(30.0)
            print(f"teardown: browser {t1 - t0:.1f} s, exo_sim {time.monotonic() - t0:.1f} s")
        except subprocess.TimeoutExpired:
            proc.kill()
            code = proc.wait()
        log.close()
        assert code == 0, (root / "exo_sim.log").read_text()[-3000:]


def _log_tail(console) -> str:
    """The end of exo_sim's output, for an assertion's message."""
    return "\n--- exo_sim ---\n" + console["log"].read_text()[-2500:]


def _wait(console, predicate, timeout: float, what: str):
    """wait_for, whose failure quotes exo_sim's output as it is then."""
    try:
        return wait_for(predicate, timeout, what)
    except pytest.fail.Exception:
        status = _text(console["driver"], "status")
        pytest.fail(f"timed out after {timeout:g} s waiting for {what} (the status line: "
                    f"{status!r}){_log_tail(console)}")


def _text(driver, element_id: str) -> str:
    return driver.execute_script(f"return document.getElementById('{element_id}').innerText")


def _number(driver, element_id: str) -> float | None:
    try:
        return float(_text(driver, element_id))
    except ValueError:
        return None


def _faults(driver) -> dict[str, str]:
    """The fault list's key → text, read at once (the page re-renders it every 100 ms)."""
    return driver.execute_script(
        "const out = {}; for (const li of document.querySelectorAll('#faults li[data-key]'))"
        " out[li.dataset.key] = li.innerText; return out;")


def _fault_keys(driver) -> list[str]:
    return list(_faults(driver))


def test_a_session_from_the_page(console):
    d, probe = console["driver"], console["probe"]
    began = time.monotonic()

    def phase(what: str) -> None:  # the phases' times, for --durations hunting (-s)
        print(f"[{time.monotonic() - began:5.1f} s] {what}")

    from selenium.webdriver.support.ui import Select

    wait_for(lambda: Select(d.find_element("id", "patient")).options, 10.0, "the patients")
    Select(d.find_element("id", "patient")).select_by_value(PATIENT)
    assert "65 kg" in _text(d, "patient-info") and "120°" in _text(d, "patient-info")
    Select(d.find_element("id", "exercise")).select_by_value("knee_sine_20deg_0p5hz")
    Select(d.find_element("id", "mode")).select_by_value("follow")
    rom = d.find_element("id", "rom")

    # A bad value is refused with the reason, shown on the page; nothing starts.
    rom.clear()
    rom.send_keys("1.5")
    d.find_element("id", "start").click()
    wait_for(lambda: "outside the allowed range [0, 1]" in _text(d, "message"), 5.0,
             "the refusal's reason on the page")
    assert _text(d, "session-state") == "no session"

    rom.clear()
    rom.send_keys("0.8")
    d.find_element("id", "start").click()
    # Building the session's nodes takes 2 s on a quiet host, 10 s or more on a loaded one.
    _wait(console, lambda: _text(d, "session-state").startswith("running"), 45.0,
          "the session")
    assert "rom_scale 0.8" in _text(d, "session-state")

    phase("started")

    # Live: the leg follows the master's exercise; the angles move, the torque holds it up.
    # "following" once the torque has ramped in and the reference has blended onto the
    # master (about 3 s); on a loaded host the leg may still be engaging, or holding while a
    # late master sample counts as lost: the values must move all the same.
    _wait(console, lambda: _text(d, "status").startswith(TRACKING_WORDS), 30.0,
          "the leg under control")
    knee, torque = [], []
    for _ in range(40):
        knee.append(_number(d, "knee-slave"))
        torque.append(_number(d, "knee-torque"))
        if max(knee) - min(knee) > 2.0 and max(abs(t) for t in torque) > 1.0:
            break
        time.sleep(0.15)
    assert None not in knee and max(knee) - min(knee) > 2.0, (knee, _log_tail(console))
    assert None not in torque and max(abs(t) for t in torque) > 1.0, (torque,
                                                                      _log_tail(console))
    assert _text(d, "knee-limit") == "15.0"

    phase("live values moving")

    # A fault injected on sim_plant, in words within 1 s: the page notes (wall clock) when
    # the words first appear, so webdriver's own round trips are not counted; the injection
    # is timed before the parameter call (the plant applies it somewhere within the call).
    d.execute_script(
        "window.faultSeenAt = {}; new MutationObserver(() => {"
        " for (const li of document.querySelectorAll('#faults li[data-key]'))"
        "  if (!(li.dataset.key in window.faultSeenAt))"
        "   window.faultSeenAt[li.dataset.key] = performance.timeOrigin + performance.now();"
        "}).observe(document.getElementById('faults'), {childList: true});")
    injected = time.time()
    probe.set_parameters("sim_plant", **{"fault.knee.temperature_c": 70.0})
    wait_for(lambda: "motor.knee.hot" in _fault_keys(d), 5.0, "the fault in words")
    seen = d.execute_script("return window.faultSeenAt['motor.knee.hot']") / 1000.0
    assert seen - injected <= FAULT_WITHIN_S, seen - injected
    words = _faults(d)["motor.knee.hot"]
    assert "knee motor is hot" in words and "What to do:" in words, words
    print(f"fault in words {seen - injected:.3f} s after the injection")
    shot = os.environ.get("EXO_CONSOLE_SCREENSHOT")  # the README's picture: docs/images/
    if shot:  # taken once the leg follows (the suite's run does not wait for it)
        with contextlib.suppress(pytest.fail.Exception):
            wait_for(lambda: _text(d, "status") == "following", 10.0, "following")
        d.save_screenshot(shot)

    phase("fault in words")

    # STOP: /estop true on the graph within 200 ms of the press, the torque down to zero.
    # The press is timed in the page (wall clock, as the probe's arrivals), so webdriver's
    # own round trip to deliver the click is not counted as the console's.
    d.execute_script("document.getElementById('stop').addEventListener('click', "
                     "() => { window.stopPressedAt = performance.timeOrigin + "
                     "performance.now(); }, {capture: true});")
    before = time.time()
    d.find_element("id", "stop").click()
    heard = wait_for(lambda: [t for t, m in probe.timed("/estop", since=before) if m.data],
                     2.0, "/estop true")
    pressed = d.execute_script("return window.stopPressedAt") / 1000.0
    assert before <= pressed <= heard[0]
    assert heard[0] - pressed <= ESTOP_WITHIN_S, heard[0] - pressed
    print(f"/estop true on the graph {1e3 * (heard[0] - pressed):.0f} ms after the press")
    wait_for(lambda: _text(d, "status") == "stopped: e-stop pressed", 2.0, "the status line")
    wait_for(lambda: _number(d, "knee-torque") == 0.0 and _number(d, "ankle-torque") == 0.0,
             15.0, "zero torque after the controlled stop (at most stop_time, 3 s)")
    assert "estop.console" in _fault_keys(d)
    assert d.find_element("id", "release-box").is_displayed()  # the explicit steps
    assert "Release STOP" in d.find_element("id", "release-steps").text

    phase("zero torque after STOP")

    # The explicit steps back: Release STOP (/estop false), then Reset (the driver
    # re-activated, the controller's latch cleared): the leg is taken up again.
    released = time.time()
    d.find_element("id", "release").click()
    wait_for(lambda: [m for m in probe.received("/estop", since=released) if not m.data],
             5.0, "/estop false")
    assert _text(d, "status").startswith("stopped"), _text(d, "status")  # not by itself
    d.find_element("id", "reset").click()
    _wait(console, lambda: "motors activate: done" in _text(d, "message"), 20.0,
          "the reset's answer")
    _wait(console, lambda: _text(d, "status").startswith(TRACKING_WORDS), 20.0,
          "the leg taken up again")

    phase("released, reset, taken up again")

    # Finish: the bag closed, the report shown with the page's actions in it.
    d.find_element("id", "finish").click()
    # The report's plots take a few seconds on a quiet host, a minute on a loaded one.
    wait_for(lambda: d.find_elements("id", "report-table"), 150.0, "the report")
    assert "knee" in _text(d, "report-table")
    report = _text(d, "report")
    assert "Operator actions (console)" in report
    for action in ("start", "stop", "release", "reset", "finish"):
        assert f"| {action} | page at 127.0.0.1 |" in report, report
    folders = list((console["patients"] / "sessions" / "subject2").iterdir())
    assert len(folders) == 1 and (folders[0] / "bag" / "metadata.yaml").is_file()
    metrics = json.loads((folders[0] / "metrics.json").read_text())
    assert [a["action"] for a in metrics["actions"]] == [
        "start", "stop", "release", "reset", "finish"], metrics["actions"]
    phase("finished, report shown")
    log = console["log"].read_text()
    print(*[line for line in log.splitlines() if line.startswith("exo_sim: finish:")])
    assert "exo_console: " in log and "stop by page at 127.0.0.1" in log
    # (The progress view over several sessions: test_console_web.py, on synthetic bags.)


def test_the_page_requests_only_loopback(console):
    d = console["driver"]
    d.get(console["url"])
    wait_for(lambda: _text(d, "status") != "connecting…", 10.0, "the page polling")
    urls = []
    for entry in d.get_log("performance"):
        message = json.loads(entry["message"])["message"]
        if message["method"] == "Network.requestWillBeSent":
            urls.append(message["params"]["request"]["url"])
    assert urls, "no request logged"
    # Network requests (http, https, ws, wss) only to loopback; the rest never leaves the
    # browser (its own chrome:// new-tab page before the first navigation, data:, blob:).
    network = [u for u in urls if urlparse(u).scheme in ("http", "https", "ws", "wss")]
    local = {"data", "blob", "about", "chrome"}
    assert all(urlparse(u).scheme in local for u in urls if u not in network), urls
    outside = [u for u in network if urlparse(u).hostname not in ("127.0.0.1", "localhost")]
    assert not outside, outside
    assert any(u.endswith("/api/state") for u in urls)
