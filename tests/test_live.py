"""Issue 31: the monitor live - a Foxglove WebSocket server, a live MCAP recording, a replay at the bag's speed,
``/diagnostics`` on ROS 2, and the project's own viewer page in headless Chromium.

Everything runs as a user would: ``python -m limbwatch monitor ... --foxglove 127.0.0.1:0`` in a subprocess (port
0: the server takes a free port of 127.0.0.1 and says which on standard error), real WebSocket clients
(``websockets``, and raw sockets for the misbehaving ones), Chromium driven over its DevTools protocol. One
replay of a bag with a mid-run loss of LF (a trial no model here saw) serves the clients, the stalled and
garbage clients and the browser at once (``live_run``); a second replay is killed with SIGKILL mid-run.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from importlib import resources
from pathlib import Path

import pytest

from limbwatch.cli import main
from limbwatch.stream.live import (
    DIAGNOSTICS_TOPIC,
    EVENTS_TOPIC,
    EVIDENCE_TOPIC,
    JOINTS_TOPIC,
    SUBPROTOCOLS,
    RealtimeSource,
    parse_address,
    read_live_mcap,
)

ROOT = Path(__file__).resolve().parent.parent
TOPICS = {EVENTS_TOPIC, EVIDENCE_TOPIC, JOINTS_TOPIC, DIAGNOSTICS_TOPIC}
BAG_S = 6.0  # the replayed trial: 1 s of log time before the first record's tick, then 6 s; LF lost at 4 s


def _env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT / "src") + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _start_monitor(args: list[str]) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "limbwatch", "monitor", *args], env=_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _port_of(proc: subprocess.Popen, lines: list[str], timeout_s: float = 90.0) -> int:
    """The port the monitor says it serves on (standard error), reading its lines into ``lines``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        if not line:
            break
        lines.append(line)
        if "foxglove: ws://" in line:
            return int(line.split("ws://", 1)[1].split()[0].rsplit(":", 1)[1])
    raise AssertionError(f"the monitor never said its port: {lines}")


@pytest.fixture(scope="module")
def lf_bag(tmp_path_factory) -> Path:
    """A mid-run loss of LF at 3 s into a 6 s synthetic pronk (seed 4242: not one of tiny_model's trials), as a
    rosbag2 (MCAP storage) bag of JointState messages."""
    from limbwatch.bags import write_joint_bag
    from limbwatch.detect._synthetic import synthetic_trial
    from limbwatch.limbs import Condition

    trial = synthetic_trial(Condition.LF, seed=4242, duration_s=BAG_S, fault_time_s=3.0)
    return write_joint_bag(trial, tmp_path_factory.mktemp("live") / "lf_bag")


# ------------------------------------------------------------------------------------------- WebSocket
def _ws_frame(payload: bytes, opcode: int = 1) -> bytes:
    """A client's (masked) WebSocket frame."""
    mask = os.urandom(4)
    n = len(payload)
    head = bytes([0x80 | opcode]) + (bytes([0x80 | n]) if n < 126 else bytes([0x80 | 126]) + struct.pack(">H", n))
    return head + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(payload))


def _raw_ws(port: int, *, rcvbuf: int | None = None, protocol: str = SUBPROTOCOLS[0]) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    if rcvbuf is not None:  # before connecting: the window it advertises stays this small
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
    s.settimeout(10)
    s.connect(("127.0.0.1", port))
    s.sendall((f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
               "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n"
               f"Sec-WebSocket-Protocol: {protocol}\r\n\r\n").encode())
    head = s.recv(12)
    assert head.startswith(b"HTTP/1.1 101"), head
    return s


def _tcp_queues(local_port: int, remote_port: int) -> tuple[int, int] | None:
    """(tx_queue, rx_queue) bytes of the IPv4 TCP socket local_port -> remote_port (/proc/net/tcp), None if gone."""
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        f = line.split()
        if int(f[1].split(":")[1], 16) == local_port and int(f[2].split(":")[1], 16) == remote_port:
            tx, rx = f[4].split(":")
            return int(tx, 16), int(rx, 16)
    return None


class GoodClient:
    """A real client (``websockets``): subscribes to every channel, the events channel last (the monitor waits for
    that), and keeps every message with its arrival time."""

    def __init__(self, port: int):
        from websockets.sync.client import connect

        self._stack = contextlib.ExitStack()
        self.ws = self._stack.enter_context(connect(f"ws://127.0.0.1:{port}", subprotocols=list(SUBPROTOCOLS),
                                                    open_timeout=20))
        self.info = json.loads(self.ws.recv(timeout=10))
        self.channels: dict[int, dict] = {}
        while set(c["topic"] for c in self.channels.values()) != TOPICS:
            msg = json.loads(self.ws.recv(timeout=10))
            assert msg["op"] == "advertise", msg
            self.channels.update({c["id"]: c for c in msg["channels"]})
        self.by_topic = {c["topic"]: cid for cid, c in self.channels.items()}
        self.sub_topic: dict[int, str] = {}
        self.got: dict[str, list[tuple[float, bytes]]] = {t: [] for t in TOPICS}
        self.text: list[dict] = []

    def subscribe(self, topics) -> None:
        subs = []
        for t in topics:
            sid = len(self.sub_topic) + 1
            self.sub_topic[sid] = t
            subs.append({"id": sid, "channelId": self.by_topic[t]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def read_all(self) -> None:
        """Until the server goes away (the monitor ended)."""
        from websockets.exceptions import ConnectionClosed

        while True:
            try:
                m = self.ws.recv(timeout=60)
            except (ConnectionClosed, TimeoutError):
                return
            now = time.monotonic()
            if isinstance(m, str):
                self.text.append(json.loads(m))
                continue
            assert m[0] == 1  # message data: opcode, subscription id (u32), receive time (u64 ns), payload
            (sid,) = struct.unpack_from("<I", m, 1)
            self.got[self.sub_topic[sid]].append((now, bytes(m[13:])))


# ------------------------------------------------------------------------------------------- Chromium (CDP)
def _chromium() -> str | None:
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        if os.environ.get("CI"):
            pytest.fail("chromium is not installed (.ci/apt-packages.txt lists it): the live view test needs it")
        return None
    return exe


class Browser:
    """Headless Chromium on a fresh profile, driven over the DevTools protocol (its WebSocket, ``websockets``)."""

    def __init__(self, exe: str, url: str, profile: Path):
        self.proc = subprocess.Popen(
            [exe, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
             "--disable-component-update", "--disable-sync", "--no-first-run", "--disable-extensions",
             f"--user-data-dir={profile}", "--remote-debugging-port=0", "--remote-allow-origins=*",
             "--window-size=1000,900", url], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        port_file = profile / "DevToolsActivePort"
        deadline = time.monotonic() + 60
        while not (port_file.exists() and len(port_file.read_text().split()) >= 2):
            assert self.proc.poll() is None and time.monotonic() < deadline, "chromium did not start"
            time.sleep(0.05)
        port = int(port_file.read_text().split()[0])
        from urllib.request import urlopen

        while True:  # the page's own DevTools socket
            pages = [t for t in json.load(urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10))
                     if t.get("type") == "page"]
            if pages:
                break
            assert time.monotonic() < deadline
            time.sleep(0.05)
        from websockets.sync.client import connect

        self._stack = contextlib.ExitStack()
        self.ws = self._stack.enter_context(connect(pages[0]["webSocketDebuggerUrl"], max_size=None,
                                                    open_timeout=20))
        self._id = 0

    def call(self, method: str, **params):
        self._id += 1
        self.ws.send(json.dumps({"id": self._id, "method": method, "params": params}))
        while True:
            r = json.loads(self.ws.recv(timeout=30))
            if r.get("id") == self._id:
                assert "error" not in r, r
                return r["result"]

    def js(self, expr: str):
        r = self.call("Runtime.evaluate", expression=expr, returnByValue=True)
        assert "exceptionDetails" not in r, r
        return r["result"].get("value")

    def close(self) -> None:
        try:
            self._stack.close()
        finally:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()


# ------------------------------------------------------------------------------------------- the live run
@pytest.fixture(scope="module")
def to_kill(tiny_model, lf_bag, tmp_path_factory):
    """A monitor recording live, started beside ``live_run`` (its start-up overlaps that run): it waits for a
    client on its WebSocket before replaying."""
    rec = tmp_path_factory.mktemp("killed") / "killed.mcap"
    proc = _start_monitor([str(tiny_model), "--bag", str(lf_bag), "--realtime", "--record-mcap", str(rec),
                           "--foxglove", "127.0.0.1:0", "--wait-clients", "1"])
    try:
        yield proc, rec
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)


@pytest.fixture(scope="module")
def live_run(to_kill, tiny_model, lf_bag, tmp_path_factory, artifacts_dir):
    """One ``monitor --bag B --foxglove 127.0.0.1:0 --realtime`` with every kind of client at once."""
    tmp = tmp_path_factory.mktemp("live_run")
    jsonl, rec = tmp / "events.jsonl", tmp / "live.mcap"
    exe = _chromium()
    proc = _start_monitor([str(tiny_model), "--bag", str(lf_bag), "--foxglove", "127.0.0.1:0", "--realtime",
                           "--jsonl", str(jsonl), "--record-mcap", str(rec),
                           "--wait-clients", "2" if exe else "1"])
    err: list[str] = []
    out = {"tmp": tmp, "jsonl": jsonl, "mcap": rec, "browser": None}
    browser = None
    try:
        port = _port_of(proc, err)
        good = GoodClient(port)
        assert good.ws.subprotocol == "foxglove.sdk.v1"  # the SDK's name for foxglove.websocket.v1
        ids = good.by_topic
        # garbage: not WebSocket at all; a WebSocket client sending junk, subscribing, then dropping the socket
        with socket.create_connection(("127.0.0.1", port), timeout=5) as junk:
            junk.sendall(b"\x16\x03\x01\x02\x00garbage that is no HTTP\r\n\r\n" + os.urandom(256))
        rude = _raw_ws(port)
        for f in (_ws_frame(b"this is not JSON"), _ws_frame(os.urandom(64), opcode=2),
                  _ws_frame(b'{"op": "subscribe", "subscriptions": [{"id": 1, "channelId": 987654}]}'),
                  _ws_frame(b'{"op": "no such op"}'),
                  _ws_frame(json.dumps({"op": "subscribe", "subscriptions": [
                      {"id": k + 1, "channelId": ids[t]} for k, t in enumerate(sorted(TOPICS - {EVENTS_TOPIC}))]}).encode())):
            rude.sendall(f)
        # the stalled client: a 4 KiB receive buffer, subscribed to everything, never reads (neither it nor the
        # rude one takes the events channel: --wait-clients counts the good client and the browser)
        stalled = _raw_ws(port, rcvbuf=4096)
        stalled.sendall(_ws_frame(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": k + 1, "channelId": ids[t]} for k, t in enumerate(sorted(TOPICS - {EVENTS_TOPIC}))]}).encode()))
        stalled_port = stalled.getsockname()[1]
        if exe:
            viewer = tmp / "viewer.html"
            viewer.write_text(resources.files("limbwatch").joinpath("data", "viewer.html").read_text())
            browser = Browser(exe, f"{viewer.as_uri()}?ws=ws://127.0.0.1:{port}", tmp / "chromium-profile")
            deadline = time.monotonic() + 60
            while not browser.js("!!(window.limbwatch && window.limbwatch.connected && "
                                 "Object.keys(window.limbwatch.channels).length === 4)"):
                assert time.monotonic() < deadline, "the viewer did not connect"
                time.sleep(0.1)
        good.subscribe(sorted(TOPICS - {EVENTS_TOPIC}))
        time.sleep(0.2)
        good.subscribe([EVENTS_TOPIC])  # the replay starts now (--wait-clients)
        reader = threading.Thread(target=good.read_all, daemon=True)
        reader.start()
        # mid-run: the rude client drops its socket without a close frame; the queues of the stalled one
        time.sleep(1.5)
        rude.close()
        early = browser.js("JSON.stringify({n: window.limbwatch.evidence.length, "
                           "img: document.getElementById('evidence').toDataURL().length, "
                           "h: document.getElementById('evidence').toDataURL().slice(-200)})") if browser else None
        time.sleep(BAG_S - 2.5)
        out["stalled_queues"] = (_tcp_queues(port, stalled_port), _tcp_queues(stalled_port, port))
        if browser is not None:  # the picture of the live view: mid-run, after the verdict, still connected
            import base64

            shot = base64.b64decode(browser.call("Page.captureScreenshot", format="png")["data"])
            (artifacts_dir / "live-view.png").write_bytes(shot)
            out["screenshot"] = shot
            out["shot_state"] = json.loads(browser.js(
                "JSON.stringify({connected: window.limbwatch.connected, verdict: window.limbwatch.verdict})"))
            deadline = time.monotonic() + 30  # every tick's evidence in (the server is still up: it drains)
            while browser.js("window.limbwatch.evidence.length") < 180 and time.monotonic() < deadline:
                time.sleep(0.05)
            browser.call("Runtime.evaluate", awaitPromise=True,  # the last messages drawn
                         expression="new Promise(r => requestAnimationFrame(() => requestAnimationFrame(r)))")
            out["browser"] = {"early": json.loads(early), "late": json.loads(browser.js(
                "JSON.stringify({n: window.limbwatch.evidence.length, "
                "img: document.getElementById('evidence').toDataURL().length, "
                "h: document.getElementById('evidence').toDataURL().slice(-200), "
                "verdict: document.getElementById('verdict').dataset.verdict || null, "
                "text: document.getElementById('verdict').textContent, "
                "events: window.limbwatch.events, subprotocol: window.limbwatch.subprotocol, "
                "maxLF: Math.max(...window.limbwatch.evidence.map(p => p.limbs.LF.evidence || 0))})"))}
        reader.join(60)
        rc = proc.wait(60)
        err += proc.stderr.readlines()
        stalled.close()
        out.update(rc=rc, stdout=proc.stdout.read(), stderr="".join(err), good=good)
        yield out
    finally:
        if browser is not None:
            browser.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)


def test_a_client_sees_the_channels_and_the_jsonl_events_tick_for_tick(live_run):
    assert live_run["rc"] == 0, live_run["stderr"]
    good = live_run["good"]
    by_topic = {c["topic"]: c for c in good.channels.values()}
    assert set(by_topic) == TOPICS
    assert by_topic[DIAGNOSTICS_TOPIC]["encoding"] == "cdr"
    assert by_topic[DIAGNOSTICS_TOPIC]["schemaName"] == "diagnostic_msgs/msg/DiagnosticArray"
    assert by_topic[DIAGNOSTICS_TOPIC]["schemaEncoding"] == "ros2msg"
    for t in (EVENTS_TOPIC, EVIDENCE_TOPIC, JOINTS_TOPIC):
        assert by_topic[t]["encoding"] == "json" and by_topic[t]["schemaEncoding"] == "jsonschema"
    # the events: exactly the monitor's JSONL lines, in order, byte for byte
    jsonl = live_run["jsonl"].read_bytes().splitlines()
    got = [d for _, d in good.got[EVENTS_TOPIC]]
    assert got == jsonl and len(jsonl) >= 2
    verdicts = [json.loads(d) for d in got if json.loads(d)["event"] == "verdict"]
    assert verdicts[0]["verdict"] == "N" and verdicts[-1]["verdict"] == "LF"
    assert verdicts[-1]["recovery_gait"] == "tripod_no_LF" and 4000 <= verdicts[-1]["time_ms"] <= 5000
    # the evidence: every tick's, decimated to <= 50 Hz (60 Hz data: every 2nd tick), and its verdict follows
    # the events (each evidence message carries the verdict in force at its tick)
    ev = [json.loads(d) for _, d in good.got[EVIDENCE_TOPIC]]
    times = [e["time_ms"] for e in ev]
    steps = {round(b - a, 3) for a, b in zip(times, times[1:])}
    assert steps == {33.333}, steps
    assert len(ev) == 180
    change = verdicts[-1]["time_ms"]
    assert {e["verdict"] for e in ev if e["time_ms"] >= change} == {"LF"}
    assert {e["verdict"] for e in ev if e["time_ms"] < change} == {"N"}
    last = ev[-1]["limbs"]
    assert set(last) == {"LF", "RF", "LB", "RB"} and last["LF"]["evidence"] > 0.5
    assert all(isinstance(last[lb]["threshold"], float) for lb in last)
    joints = [json.loads(d) for _, d in good.got[JOINTS_TOPIC]]
    assert [j["time_ms"] for j in joints] == times
    assert set(joints[0]["limbs"]["LF"]) == {"position_m", "velocity_mps", "current_alpha_A", "current_beta_A"}
    # /diagnostics: CDR DiagnosticArray, decoded with mcap_ros2's decoder of the advertised schema
    from mcap.records import Schema as McapSchema
    from mcap_ros2.decoder import DecoderFactory

    sch = by_topic[DIAGNOSTICS_TOPIC]
    dec = DecoderFactory().decoder_for("cdr", McapSchema(id=1, name=sch["schemaName"], encoding="ros2msg",
                                                         data=sch["schema"].encode()))
    diags = [dec(d) for _, d in good.got[DIAGNOSTICS_TOPIC]]
    assert len(diags) >= 7 and all(m.status[0].name == "limbwatch: robot" for m in diags)
    assert diags[-1].status[0].level == 2 and "LF" in diags[-1].status[0].message


def test_stalled_and_garbage_clients_never_slow_the_monitor(live_run):
    """A client whose 4 KiB receive buffer is full and never read, one that sends garbage then drops its socket,
    and a connection that is not WebSocket at all: the replay keeps the bag's own pace to the last tick."""
    assert live_run["rc"] == 0, live_run["stderr"]
    # the stall was real: the stalled client's receive queue was full and the server's send queue to it
    # held what it could not take (TCP flow control pushed back on the server)
    server_side, client_side = live_run["stalled_queues"]
    assert server_side is not None and client_side is not None
    assert client_side[1] >= 2048 and server_side[0] > 0, live_run["stalled_queues"]
    good = live_run["good"]
    ev = good.got[EVIDENCE_TOPIC]
    arrivals = [t for t, _ in ev]
    times = [json.loads(d)["time_ms"] for _, d in ev]
    # each message arrived when its tick was due at the bag's own speed (within 0.25 s), to the last one
    lag = [(a - arrivals[0]) - (t - times[0]) / 1000.0 for a, t in zip(arrivals, times)]
    assert max(abs(x) for x in lag) < 0.25, max(lag, key=abs)
    assert (times[-1] - times[0]) / 1000.0 > BAG_S - 1.1  # the whole bag, not a part of it
    # the recording of the same run: the same channels, every evidence message the client got, finished
    msgs, finished = read_live_mcap(live_run["mcap"])
    assert finished
    rec = {t: [d for tt, _, d in msgs if tt == t] for t in TOPICS}
    assert rec[EVIDENCE_TOPIC] == [d for _, d in ev]
    assert rec[EVENTS_TOPIC] == live_run["jsonl"].read_bytes().splitlines()


def test_the_viewer_page_plots_the_evidence_and_shows_the_verdict(live_run):
    b = live_run["browser"]
    if b is None:
        pytest.skip("chromium is not installed (CI installs it: .ci/apt-packages.txt)")
    early, late = b["early"], b["late"]
    assert late["subprotocol"] == "foxglove.sdk.v1"
    assert 0 < early["n"] < late["n"] == 180  # it kept receiving: the plot moved ...
    assert early["h"] != late["h"]  # ... and the canvas changed
    assert late["verdict"] == "LF" and "tripod_no_LF" in late["text"] and late["maxLF"] > 0.5
    assert late["events"] == [json.loads(x) for x in live_run["jsonl"].read_bytes().splitlines()]
    png = live_run["screenshot"]  # taken mid-run, once the verdict named LF
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000
    assert live_run["shot_state"] == {"connected": True, "verdict": "LF"}


# ------------------------------------------------------------------------------------------- a killed recorder
def test_a_killed_monitor_leaves_a_recording_readable_up_to_its_last_chunk(to_kill, live_run):
    from mcap.exceptions import EndOfFile, RecordLengthLimitExceeded
    from mcap.reader import NonSeekingReader

    proc, rec = to_kill
    port = _port_of(proc, [])
    client = GoodClient(port)
    client.subscribe([EVENTS_TOPIC])  # the replay starts
    counts = []
    deadline = time.monotonic() + 60
    while len(counts) < 2 or counts[-1] <= counts[0]:  # read it twice while it grows
        assert proc.poll() is None, proc.stderr.read()
        assert time.monotonic() < deadline
        if rec.exists():
            msgs, finished = read_live_mcap(rec)
            assert not finished
            if msgs:
                counts.append(len(msgs))
        time.sleep(0.3)
    proc.send_signal(signal.SIGKILL)
    proc.wait(10)
    client._stack.close()
    msgs, finished = read_live_mcap(rec)
    assert not finished and len(msgs) >= counts[-1]
    topics = {t for t, _, _ in msgs}
    assert {EVIDENCE_TOPIC, JOINTS_TOPIC, DIAGNOSTICS_TOPIC, EVENTS_TOPIC} <= topics
    ev = [json.loads(d) for t, _, d in msgs if t == EVIDENCE_TOPIC]
    assert [round(b["time_ms"] - a["time_ms"], 3) for a, b in zip(ev, ev[1:])] == [33.333] * (len(ev) - 1)
    # mcap's own reader reads the same messages, up to the chunk the kill cut (whose length the writer had
    # not yet filled in: the reader stops there)
    n = 0
    with open(rec, "rb") as fh:
        try:
            for _schema, _channel, _message in NonSeekingReader(fh).iter_messages(log_time_order=False):
                n += 1
        except (EndOfFile, RecordLengthLimitExceeded):
            pass
    assert n == len(msgs)


# ------------------------------------------------------------------------------------------- small parts
def test_the_layout_plots_what_the_server_publishes(capsys, live_run):
    assert main(["layout"]) == 0
    lay = json.loads(capsys.readouterr().out)
    kinds = {k.split("!")[0] for k in lay["configById"]}
    assert {"Plot", "DiagnosticSummary", "DiagnosticStatusPanel"} <= kinds
    ev = json.loads(live_run["good"].got[EVIDENCE_TOPIC][-1][1])
    # the statistic is the Diagnoser's own (it rose on the way to the run's fault verdict; it read the rules'
    # test, 0 throughout, under the evidence arbiter until 2026-12-24)
    assert max(json.loads(m[1])["statistic"] for m in live_run["good"].got[EVIDENCE_TOPIC]) > 0.0
    paths = [p["value"] for c in lay["configById"].values() for p in c.get("paths", [])]
    assert len(paths) >= 12
    for p in paths:  # every plotted path is a number in the messages the server sends
        topic, _, field = p.partition(".")
        assert topic == EVIDENCE_TOPIC
        v = ev
        for k in field.split("."):
            v = v[k]
        assert isinstance(v, (int, float)) and not isinstance(v, bool), p  # a JSON number (0 is printed 0)
    assert all(p in paths for p in (f"{EVIDENCE_TOPIC}.limbs.{lb}.evidence" for lb in ("LF", "RF", "LB", "RB")))
    assert lay["configById"]["DiagnosticSummary!diag"]["topicToRender"] == DIAGNOSTICS_TOPIC
    assert main(["layout", "--viewer"]) == 0
    assert "foxglove.sdk.v1" in capsys.readouterr().out


def test_ros2_without_rclpy_is_a_clear_usage_error(capsys, tiny_model, lf_bag):
    import importlib.util

    if importlib.util.find_spec("rclpy") is not None:
        pytest.skip("rclpy is importable here: the message for its absence cannot be shown")
    assert main(["monitor", str(tiny_model), "--bag", str(lf_bag), "--ros2"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("limbwatch: error: --ros2 needs ROS 2") and "rclpy" in err and "setup.bash" in err


def test_bad_live_options_are_usage_errors(capsys, tiny_model, lf_bag, tmp_path):
    assert parse_address(None) == ("127.0.0.1", 8765) and parse_address("0.0.0.0:9000") == ("0.0.0.0", 9000)
    assert parse_address("9001") == ("127.0.0.1", 9001)
    taken = socket.socket()
    taken.bind(("127.0.0.1", 0))
    taken.listen()
    busy = taken.getsockname()[1]
    (tmp_path / "a_folder.mcap").mkdir()
    for argv, words in ((["--foxglove", "localhost:99999"], "not [HOST:]PORT"),
                        (["--bag", str(lf_bag), "--foxglove", f"127.0.0.1:{busy}"], "cannot start the WebSocket"),
                        (["--bag", str(lf_bag), "--record-mcap", str(tmp_path / "a_folder.mcap")],
                         "cannot write the recording"),
                        (["-", "--realtime"], "--realtime replays a --bag"),
                        (["--wait-clients", "1", "--bag", str(lf_bag)], "--wait-clients needs --foxglove")):
        assert main(["monitor", str(tiny_model), *argv]) == 2, argv
        assert words in capsys.readouterr().err
    taken.close()


def test_realtime_replay_holds_each_record_until_its_time_on_the_clock_passed_in():
    from limbwatch.limbs import Limb
    from limbwatch.logs import Record
    from limbwatch.stream.clock import ManualClock
    from limbwatch.stream.sources import Link

    clock = ManualClock()
    recs = [Record(Limb.LF, 1000.0 + 100.0 * k, (0.0, 0.0, 0.0, 0.0)) for k in range(5)]
    after = [Record(Limb.LF, 10.0 + 100.0 * k, (0.0, 0.0, 0.0, 0.0)) for k in range(2)]  # a controller reset
    seen = [round(clock.now(), 6) for _ in RealtimeSource([Link("connected"), *recs, *after], clock)]
    assert seen == [0.0, 0.0, 0.1, 0.2, 0.3, 0.4, 0.4, 0.5]  # the reset re-anchors: no wait for the jump
    clock2 = ManualClock()
    assert [round(clock2.now(), 6) for _ in RealtimeSource(recs, clock2, speed=2.0)][-1] == 0.2


def test_the_evidence_read_after_the_tick_is_the_ticks_own_whether_or_not_after_is_called(tiny_model):
    """``on_tick`` leaves the scorer's evidence to be read later: by ``after()`` in the monitor's loop, else just
    before the scorer's next change (the monitor's ``before_scorer`` hook). Either way each message holds its own
    tick's numbers: the same bytes as a publisher that reads everything at the tick (no sink: no server)."""
    from limbwatch.detect._synthetic import synthetic_trial
    from limbwatch.limbs import Condition
    from limbwatch.stream import ManualClock, Monitor, MonitorConfig
    from limbwatch.stream.assembler import AssemblerConfig
    from limbwatch.stream.live import LivePublisher
    from limbwatch.workflow.model import Model

    ticks = list(synthetic_trial(Condition.RF, seed=77, duration_s=6.0, fault_time_s=3.0).grid().ticks())
    d = Model.load(tiny_model).diagnoser

    def run(mode: str) -> list:
        pub = LivePublisher(clock=ManualClock(), publish_hz=30.0)
        m = Monitor(d, clock=ManualClock(), config=MonitorConfig(assembler=AssemblerConfig(rate_hz=60.0)))
        pub.attach(m)
        got = []
        pub._ev_log = lambda data, ns: got.append(("ev", ns, data))
        pub._jt_log = lambda data, ns: got.append(("jt", ns, data))
        if mode == "at the tick":  # the reference: read inside on_tick, before anything else can change
            hook = pub.on_tick

            def eager(tick, a, events):
                hook(tick, a, events)
                pub._take_due()
            m.on_tick = eager
        for k, tk in enumerate(ticks):
            if mode == "reset midway" and k == len(ticks) // 2:
                m.reset()  # a reset changes the scorer: the tick before it is read first
            m.update_one(tk)
            if mode == "after each tick":
                pub.after()
        pub.close()
        return got

    want = run("at the tick")
    assert len(want) == 2 * len(ticks) // 2 and len({m[2] for m in want}) > len(ticks) // 4
    assert run("after each tick") == want
    assert run("never after") == want
    got = run("reset midway")
    assert got[:len(ticks) // 2] == want[:len(ticks) // 2]
