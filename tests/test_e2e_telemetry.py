"""Telemetry end to end with the real daemon on the loopback driver (issue 4's tests).

One daemon run in this process (the module's ``walk`` fixture) listens for Zenoh on a free
port of 127.0.0.1 and records MCAP into a temporary folder. A second Zenoh session (client
mode, multicast scouting off) subscribes to ``trotd/e2e/*``; commands come through the real
CLI (``python -m daemon.cli cmd|status`` subprocesses) and the session's own queries; a servo
overload is injected in the emulator while the robot walks. The tests then check what the
subscriber got, what the CLI printed, the MCAP log, and the ``.rrd`` of ``trotd replay``. A
second daemon, a subprocess, is SIGKILLed while it walks and records.

Every wait is bounded and waits for an event (a sample, a line, a process), not a delay.
"""

from __future__ import annotations

import asyncio
import contextlib
import io
import itertools
import json
import math
import os
import re
import signal
import sys
import threading
import time
from collections import Counter
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from pathlib import Path

import jsonschema
import pytest
import zenoh
from rerun.chunk import RrdReader

from trotd.daemon.app import Daemon
from trotd.daemon.config import load_config
from trotd.daemon.safety import Mode
from trotd.drivers.dynamixel import protocol as p
from trotd.telemetry import schema
from trotd.telemetry.config import ZenohConfig, zenoh_config
from trotd.telemetry.mcap_log import McapReader
from trotd.telemetry.runinfo import robot_from_metadata
from trotd.telemetry.testing import free_port, wait_matching
from trotd.telemetry.tools import query

ROOT = Path(__file__).resolve().parent.parent
ROBOT = "e2e"
TIMEOUT_S = 15.0
FAULT_SERVO = 5  # front_right.femur
VALIDATORS = {t: jsonschema.Draft202012Validator(s) for t, s in schema.SCHEMAS.items()}


# -- helpers -----------------------------------------------------------------------------


def client_config(port: int) -> zenoh.Config:
    """A second session: a client of the daemon's endpoint, listening nowhere, no multicast.

    A client's open() fails at once when nothing listens, instead of retrying quietly.
    """
    return zenoh_config(
        ZenohConfig(
            mode="client",
            listen=(),
            connect=(f"tcp/127.0.0.1:{port}",),
            multicast_scouting=False,
        )
    )


def liveliness_tokens(session: zenoh.Session, key: str) -> list[str]:
    """The live tokens on ``key`` (blocks until Zenoh has every answer: call it off the loop)."""
    return [str(r.ok.key_expr) for r in session.liveliness().get(key, timeout=5) if r.ok]


def daemon_overrides(port: int, run_dir: Path, robot: str = ROBOT) -> list[str]:
    return [
        f'robot.name="{robot}"',
        f"telemetry.zenoh.listen=['tcp/127.0.0.1:{port}']",
        f"telemetry.mcap.dir='{run_dir}'",
    ]


@dataclass
class Done:
    code: int
    out: str
    err: str

    @property
    def answer(self) -> dict:
        return json.loads(self.out)


async def trotd(*argv: str, timeout_s: float = 30.0) -> Done:
    """The real CLI in a subprocess (the event loop, and the daemon on it, keep running)."""
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "trotd", *argv, cwd=ROOT,
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE,
    )  # fmt: skip
    try:
        async with asyncio.timeout(timeout_s):
            out, err = await proc.communicate()
    finally:
        if proc.returncode is None:
            proc.kill()
            await proc.wait()
    assert proc.returncode is not None  # communicate() returned: the process has exited
    return Done(proc.returncode, out.decode(), err.decode())


def cli(name: str, port: int, robot: str, *words: str) -> list[str]:
    """``trotd cmd|status`` argv for the daemon of ``robot`` listening on ``port``."""
    return [name, "--robot", robot, "--connect", f"tcp/127.0.0.1:{port}", "--timeout", "10", *words]


class Lines(io.StringIO):
    """The daemon's stdout, with an event each time it is written to (on the loop's thread)."""

    def __init__(self) -> None:
        super().__init__()
        self.written = asyncio.Event()

    def write(self, text: str) -> int:
        n = super().write(text)
        self.written.set()
        return n

    async def match(self, pattern: str, task: asyncio.Task, timeout_s: float = TIMEOUT_S) -> str:
        async with asyncio.timeout(timeout_s):
            while (m := re.search(pattern, self.getvalue(), re.M)) is None:
                assert not task.done(), f"the daemon ended: {self.getvalue()}"
                self.written.clear()
                waiter = asyncio.ensure_future(self.written.wait())
                await asyncio.wait({waiter, task}, return_when=asyncio.FIRST_COMPLETED)
                waiter.cancel()
        return m.group(1)


Check = Callable[[dict], bool]


def _any(data: dict) -> bool:
    return True


class Subscriber:
    """Every sample of ``trotd/<robot>/*`` in arrival order: (topic, payload bytes).

    Zenoh's thread appends; the loop is told only while somebody waits for a sample.
    """

    def __init__(self, session: zenoh.Session, robot: str) -> None:
        self.samples: list[tuple[str, bytes]] = []
        self._loop = asyncio.get_running_loop()
        self._arrived = asyncio.Event()
        self._waiting = False
        self._prefix = f"trotd/{robot}/"
        self._cursor = 0
        self._sub = session.declare_subscriber(f"{self._prefix}*", self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:  # a Zenoh thread
        topic = str(sample.key_expr).removeprefix(self._prefix)
        self.samples.append((topic, sample.payload.to_bytes()))
        if self._waiting:
            with contextlib.suppress(RuntimeError):  # the loop is gone: nobody waits
                self._loop.call_soon_threadsafe(self._arrived.set)

    def undeclare(self) -> None:
        self._sub.undeclare()

    def mark(self) -> None:
        """Later waits look only at samples that arrive from now on."""
        self._cursor = len(self.samples)

    async def next(self, topic: str, cond: Check = _any, timeout_s: float = TIMEOUT_S) -> dict:
        """The first sample of ``topic`` after the cursor that satisfies ``cond``."""
        async with asyncio.timeout(timeout_s):
            while True:
                while self._cursor < len(self.samples):
                    t, payload = self.samples[self._cursor]
                    self._cursor += 1
                    if t == topic and cond(data := json.loads(payload)):
                        return data
                self._arrived.clear()
                self._waiting = True
                try:
                    if self._cursor >= len(self.samples):
                        await self._arrived.wait()
                finally:
                    self._waiting = False

    async def count(self, topic: str, n: int, cond: Check = _any) -> list[dict]:
        """The next ``n`` samples of ``topic`` after the cursor (each must satisfy ``cond``)."""
        got = []
        for _ in range(n):
            data = await self.next(topic)
            assert cond(data), data
            got.append(data)
        return got


async def or_none(wait: Awaitable[dict]) -> dict | None:
    """The sample, or None when it did not come in time."""
    try:
        return await wait
    except TimeoutError:
        return None


def by_topic(pairs: list[tuple[str, bytes]]) -> dict[str, list[bytes]]:
    out: dict[str, list[bytes]] = {}
    for topic, payload in pairs:
        out.setdefault(topic, []).append(payload)
    return out


def logged(path: Path) -> tuple[McapReader, list[tuple[str, int, bytes]]]:
    reader = McapReader(path)
    messages = [(m.topic, m.log_time_ns, m.data) for m in reader]
    return reader, messages


def rrd_rows(path: Path) -> Counter[str]:
    reader = RrdReader(path)
    assert len(reader.recordings()) == 1
    assert len(reader.blueprints()) == 1  # the saved layout
    rows: Counter[str] = Counter()
    for chunk in reader.stream():
        if not chunk.is_static:
            rows[chunk.entity_path.lstrip("/")] += chunk.num_rows
    return rows


# -- the walk: one in-process daemon run, observed from outside ------------------------


@dataclass
class Walk:
    port: int
    code: int
    out: str
    log: Path
    samples: list[tuple[str, bytes]]
    connected_ns: int  # daemon stamp once every publisher had matched the subscriber
    alive: list[str]
    status_off: Done
    forward: Done
    pose_before_walk: tuple[float, float]
    after_forward: dict  # world pose and odometry once the 10 cm walk had ended
    refusals: dict[str, Done] = field(default_factory=dict)
    after_refusals: dict = field(default_factory=dict)
    gait_after_refusals: list[dict] = field(default_factory=list)
    status_standing: Done | None = None
    fault: dict | None = None
    fault_mode: str | None = None
    fault_servos: dict | None = None
    estop_log: dict | None = None


def _state(daemon: Daemon) -> dict:
    pose = daemon.backend.world.pose()
    ctl = daemon.controller
    servos = daemon.backend.servos
    assert servos is not None  # the loopback backend's emulated servos
    return {
        "world": (pose.x_m, pose.y_m, pose.yaw_rad),
        "odometry": ctl.gait.odometry.as_tuple(),
        "mode": ctl.mode,
        "queue": len(ctl.queue),
        "motion": ctl.motion_text,
        "goals": [servos.register(i, p.GOAL_POSITION) for i in daemon.servo_map.ids],
    }


async def _at_rest(sub: Subscriber) -> None:
    """Until the servos are still: a joints sample whose 12 present positions (read one servo a
    tick) all equal their goals, then a few more ticks for the emulated world to settle."""
    await sub.next("joints", lambda d: d["present_units"] == d["goal_units"])
    await sub.count("gait", 5)


async def _walk(run_dir: Path) -> Walk:
    port = free_port()
    cfg = load_config(None, daemon_overrides(port, run_dir))
    out = Lines()
    daemon = Daemon(cfg, out=out)
    task = asyncio.create_task(daemon.run(None, None), name="daemon")
    session: zenoh.Session | None = None
    sub: Subscriber | None = None
    cmd = f"trotd/{ROBOT}/cmd"
    try:
        log = Path(await out.match(r"^log: (.+)$", task))
        # The daemon prints log: once its Zenoh session listens and serves.
        session = await asyncio.to_thread(zenoh.open, client_config(port))
        sub = Subscriber(session, ROBOT)
        assert daemon.telemetry is not None
        for topic in schema.TOPICS:
            publisher = daemon.telemetry.publisher(topic)
            assert publisher is not None
            await wait_matching(publisher, TIMEOUT_S)
        connected_ns = daemon.stamp_ns()
        alive = await asyncio.to_thread(liveliness_tokens, session, f"trotd/{ROBOT}/alive")
        status_off = await trotd(*cli("status", port, ROBOT))
        pose = daemon.backend.world.pose()
        # Stand (a query from the second session), then walk with the real CLI.
        answer = await asyncio.to_thread(query, session, cmd, b"stand", TIMEOUT_S)
        assert answer and answer["ok"], answer
        await sub.next("gait", lambda d: d["mode"] == "STANDING" and d["activity"] == "standing")
        sub.mark()
        forward = await trotd(*cli("cmd", port, ROBOT, "forward", "10cm"))
        await sub.next("gait", lambda d: d["mode"] == "WALKING")
        await sub.next("gait", lambda d: d["mode"] == "STANDING" and d["queue"] == 0)
        await _at_rest(sub)
        walk = Walk(
            port, -1, "", log, sub.samples, connected_ns, alive, status_off, forward,
            (pose.x_m, pose.y_m), _state(daemon),
        )  # fmt: skip
        # Refusals: a malformed command, a malformed JSON payload, an unknown JSON key.
        for name, words in {
            "command": ("forward", "10", "parsecs"),
            "json": ('{"cmd": "forward", "distance_m": 0.1',),
            "key": ('{"cmd": "forward", "distance_m": 0.1, "speed_m_s": 0.5}',),
        }.items():
            walk.refusals[name] = await trotd(*cli("cmd", port, ROBOT, *words))
        sub.mark()
        walk.gait_after_refusals = await sub.count("gait", 25)  # half a second of ticks
        await _at_rest(sub)
        walk.after_refusals = _state(daemon)
        walk.status_standing = await trotd(*cli("status", port, ROBOT))
        # A servo overloads while the robot walks: a fault, then an estop (a log line).
        answer = await asyncio.to_thread(
            query, session, cmd, b'{"cmd": "forward", "distance_m": 0.2}', TIMEOUT_S
        )
        assert answer and answer["ok"], answer
        sub.mark()
        await sub.next("gait", lambda d: d["mode"] == "WALKING")
        assert daemon.backend.servos is not None  # the loopback backend's emulated servos
        daemon.backend.servos.raise_error(FAULT_SERVO, p.ERR_OVERLOAD)
        # Waited for with or_none: a missing sample fails its own test, not the whole module.
        walk.fault = await or_none(sub.next("fault", lambda d: d["servo_id"] == FAULT_SERVO))
        if walk.fault is not None:
            walk.fault_mode = (await sub.next("gait"))["mode"]
            walk.fault_servos = await or_none(
                sub.next(
                    "servos", lambda d: d["servos"][FAULT_SERVO - 1]["error_bits"] & p.ERR_OVERLOAD
                )
            )
        answer = await asyncio.to_thread(query, session, cmd, b"estop", TIMEOUT_S)
        assert answer and answer["ok"], answer
        walk.estop_log = await or_none(sub.next("log", lambda d: "estop" in d["message"]))
    finally:
        daemon.request_shutdown()
        try:
            async with asyncio.timeout(60):
                code = await task
        finally:
            # Closed after the daemon: the subscriber sees what the daemon sent as it closed.
            if sub is not None:
                sub.undeclare()
            if session is not None:
                await asyncio.to_thread(session.close)
    walk.code = code
    walk.out = out.getvalue()
    return walk


def _telemetry_threads() -> list[str]:
    return [t.name for t in threading.enumerate() if t.name.startswith("telemetry")]


@pytest.fixture(scope="module")
def walk(tmp_path_factory: pytest.TempPathFactory) -> Walk:
    before = _telemetry_threads()
    result = asyncio.run(_walk(tmp_path_factory.mktemp("walk")))
    assert _telemetry_threads() == before  # the daemon closed its hub
    return result


# -- (a) every topic reaches a second session, and validates ---------------------------


def test_a_second_session_receives_every_topic_and_every_payload_validates(walk: Walk) -> None:
    assert walk.code == 0, walk.out
    assert walk.alive == [f"trotd/{ROBOT}/alive"]
    counts = Counter(topic for topic, _ in walk.samples)
    assert set(counts) == set(schema.TOPICS), counts
    for topic, payload in walk.samples:
        VALIDATORS[topic].validate(json.loads(payload))
    # At the daemon's rates: about 50 Hz for the tick's topics, 10 Hz for the senses.
    assert counts["joints"] > 300 and counts["gait"] > 300 and counts["loop"] > 300
    assert counts["attitude"] > counts["gait"] / 10 and counts["range"] > counts["gait"] / 10
    assert counts["servos"] >= 5


def test_an_overloaded_servo_is_a_fault_on_its_topic_and_in_its_servo_state(walk: Walk) -> None:
    assert walk.fault is not None, "no fault sample for the overloaded servo"
    assert walk.fault["kind"] == "servo" and walk.fault["active"] is True
    assert "overload" in walk.fault["message"].lower()
    assert walk.fault_mode == "FAULT"
    assert walk.fault_servos is not None, "no servos sample with the overload bit"
    servo = walk.fault_servos["servos"][FAULT_SERVO - 1]
    assert servo["id"] == FAULT_SERVO and servo["joint"] == "front_right.femur"
    assert "overload" in [e.lower() for e in servo["error"]]
    assert walk.estop_log is not None, "no log sample for the estop"
    assert walk.estop_log["logger"] == "controller"


# -- (b) commands over Zenoh with the real CLI ----------------------------------------


def test_trotd_cmd_forward_10cm_walks_the_robot_10cm(walk: Walk) -> None:
    assert walk.forward.code == 0, walk.forward.err
    answer = walk.forward.answer
    assert answer["ok"] is True and "forward 10cm" in answer["reply"]
    x0, y0 = walk.pose_before_walk
    x, y, yaw = walk.after_forward["world"]
    assert math.hypot(x - x0 - 0.10, y - y0) < 0.01, walk.after_forward
    ox, oy, _ = walk.after_forward["odometry"]
    assert ox == pytest.approx(0.10, abs=1e-3) and abs(oy) < 1e-3
    assert walk.after_forward["mode"] is Mode.STANDING


@pytest.mark.parametrize(
    ("name", "reason"),
    [
        ("command", "parsecs"),  # names the word it could not take
        ("json", "malformed JSON"),
        ("key", "speed_m_s"),  # names the unknown key
    ],
)
def test_a_bad_command_is_refused_with_a_reason_and_changes_nothing(
    walk: Walk, name: str, reason: str
) -> None:
    done = walk.refusals[name]
    assert done.code == 1, (done.out, done.err)
    answer = done.answer
    assert answer["ok"] is False and reason in answer["error"], answer
    assert set(answer) == {"ok", "error"}
    # Nothing moved: the same world pose, odometry, mode, queue and servo goals.
    assert walk.after_refusals == walk.after_forward
    x, y, yaw = walk.after_forward["odometry"]
    for gait in walk.gait_after_refusals:
        assert gait["mode"] == "STANDING" and gait["queue"] == 0 and gait["motion"] is None
        assert (gait["odom_x_m"], gait["odom_y_m"], gait["odom_yaw_rad"]) == pytest.approx(
            (x, y, yaw), abs=1e-6
        )


def test_refusals_are_recorded_on_the_command_topic(walk: Walk) -> None:
    commands = [json.loads(payload) for t, payload in walk.samples if t == "command"]
    refused = [c for c in commands if not c["ok"]]
    assert len(refused) == 3, commands
    for c, name in zip(refused, ("command", "json", "key"), strict=True):
        assert c["source"] == "zenoh"
        assert c["reply"] == walk.refusals[name].answer["error"]
    accepted = [c["text"] for c in commands if c["ok"]]
    assert accepted[:2] == ["stand", "forward 10cm"]


def test_trotd_status_answers_the_state(walk: Walk) -> None:
    for done, mode in ((walk.status_off, "OFF"), (walk.status_standing, "STANDING")):
        assert done is not None and done.code == 0, done
        answer = done.answer
        assert answer["ok"] is True and answer["mode"] == mode
        assert answer["telemetry"]["log"] == str(walk.log)
        assert answer["telemetry"]["dropped"] == 0
    assert walk.status_standing is not None
    # Each sense's state and the warning said and not yet ended (none: all answer).
    senses = walk.status_standing.answer["senses"]
    assert set(senses) == {"attitude", "range", "button", "link"}
    assert senses["attitude"]["state"] == "ok" and senses["range"]["state"] == "ok"
    assert all(s["warning"] is None for s in senses.values()), senses
    odometry = walk.status_standing.answer["odometry"]
    assert odometry["x_m"] == pytest.approx(walk.after_forward["odometry"][0], abs=1e-4)


# -- (c) the MCAP log holds every topic, and what the subscriber got ----------------------


def test_the_log_holds_every_topic_with_its_schema(walk: Walk) -> None:
    reader, messages = logged(walk.log)
    assert reader.complete, reader.error
    for topic, cls in schema.TOPICS.items():
        name, encoding, data = reader.schemas[topic]
        assert (name, encoding) == (cls.__name__, "jsonschema")
        assert json.loads(data) == schema.SCHEMAS[topic]
    assert {t for t, _, _ in messages} == set(schema.TOPICS)
    assert {m.message_encoding for m in McapReader(walk.log)} == {"json"}
    for topic, _, payload in messages:  # those the subscriber missed too
        VALIDATORS[topic].validate(json.loads(payload))


def test_the_log_knows_the_robot_it_is_of(walk: Walk) -> None:
    reader, _ = logged(walk.log)
    meta = reader.metadata["trotd"]
    assert meta["robot"] == ROBOT
    assert robot_from_metadata(meta) == load_config().robot_geometry()


def test_the_subscriber_got_exactly_what_was_logged_once_it_was_connected(walk: Walk) -> None:
    _, messages = logged(walk.log)
    logged_by_topic: dict[str, list[tuple[int, bytes]]] = {}
    for topic, log_time, payload in messages:
        logged_by_topic.setdefault(topic, []).append((log_time, payload))
    received = by_topic(walk.samples)
    for topic in schema.TOPICS:
        log_list = logged_by_topic[topic]
        got = received.get(topic, [])
        missed = log_list[: len(log_list) - len(got)]
        # What the subscriber got is the log's tail, sample for sample, byte for byte...
        assert [payload for _, payload in log_list[len(missed) :]] == got, topic
        # ...and it missed only what was published before it was connected.
        assert all(log_time < walk.connected_ns for log_time, _ in missed), topic


# -- (e) the .rrd of a real run, read back with Rerun's reader -------------------------


def test_trotd_replay_of_the_run_holds_the_entities_with_the_logs_row_counts(
    walk: Walk, tmp_path: Path
) -> None:
    rrd = tmp_path / "walk.rrd"
    done = asyncio.run(trotd("replay", str(walk.log), "-o", str(rrd)))
    assert done.code == 0, done.err
    _, messages = logged(walk.log)
    n = Counter(topic for topic, _, _ in messages)
    gait = sorted((t, json.loads(d)) for topic, t, d in messages if topic == "gait")
    modes = [g["mode"] for _, g in gait]
    mode_changes = 1 + sum(a != b for a, b in itertools.pairwise(modes))
    expected = {
        "world/robot": n["gait"],
        "world/robot/legs": n["joints"],
        "world/robot/foot_targets": n["feet"],
        "world/robot/range": n["range"],
        "world/robot/wall": n["range"],
        "range/range_m": n["range"],
        "log/command": n["command"],
        "log/fault": n["fault"],
        "log/daemon": n["log"],
        "log/mode": mode_changes,
    }
    for joint_id in schema.JOINT_IDS:
        leg, joint = joint_id.split(".")
        expected[f"joints/{leg}/{joint}"] = n["joints"]
        for name in ("temperature_c", "voltage_v", "load"):
            expected[f"servos/{leg}/{joint}/{name}"] = n["servos"]
    for name in ("bearing_deg", "pitch_deg", "roll_deg"):
        expected[f"attitude/{name}"] = n["attitude"]
    for name in ("period_ms", "jitter_ms", "compute_us", "bus_ms", "overruns", "bus_errors"):
        expected[f"loop/{name}"] = n["loop"]
    for name in ("progress", "phase", "queue", "odom_x_m", "odom_y_m", "odom_yaw_rad"):
        expected[f"gait/{name}"] = n["gait"]
    rows = rrd_rows(rrd)
    assert {e: rows[e] for e in expected} == expected
    assert 0 < rows["world/trail"] <= n["gait"]
    assert mode_changes >= 4  # OFF, STANDING, WALKING, STANDING, WALKING, FAULT
    assert all(n[t] > 0 for t in schema.TOPICS)


# -- (d) SIGKILL while recording -------------------------------------------------------


async def _walk_and_kill(run_dir: Path) -> tuple[Path, int, list[tuple[str, bytes]], str]:
    port = free_port()
    robot = "killed"
    args = [f"--set={o}" for o in daemon_overrides(port, run_dir, robot)]
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "trotd", "run", *args, "--script", "stand; forward 50cm",
        cwd=ROOT, stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE,
    )  # fmt: skip
    session: zenoh.Session | None = None
    sub: Subscriber | None = None
    out: list[str] = []
    try:
        assert proc.stdout is not None and proc.stderr is not None  # both PIPE
        async with asyncio.timeout(TIMEOUT_S):
            while not (line := (await proc.stdout.readline()).decode()).startswith("log: "):
                assert line, f"the daemon ended: {''.join(out)}{await proc.stderr.read()!r}"
                out.append(line)
        log = Path(line.removeprefix("log: ").strip())
        session = await asyncio.to_thread(zenoh.open, client_config(port))
        sub = Subscriber(session, robot)
        # Walking for a second (50 ticks) and more: the log has had flushes to lose.
        await sub.next("gait", lambda d: d["mode"] == "WALKING", timeout_s=30)
        await sub.count("gait", 50, lambda d: d["mode"] == "WALKING")
        kill_ns = time.time_ns()
        os.kill(proc.pid, signal.SIGKILL)
        async with asyncio.timeout(TIMEOUT_S):
            await proc.wait()
    finally:
        if proc.returncode is None:
            proc.kill()
            await proc.wait()
        if sub is not None:
            sub.undeclare()
        if session is not None:
            await asyncio.to_thread(session.close)
    assert proc.returncode == -signal.SIGKILL
    return log, kill_ns, list(sub.samples), "".join(out)


def test_a_sigkilled_daemon_leaves_a_log_that_reads_and_replays(tmp_path: Path) -> None:
    log, kill_ns, samples, _ = asyncio.run(_walk_and_kill(tmp_path / "runs"))
    reader, messages = logged(log)
    assert not reader.complete and reader.error  # never finished, read up to its last flush
    assert set(reader.schemas) == set(schema.TOPICS)
    last_ns = max(t for _, t, _ in messages)
    missing_s = (kill_ns - last_ns) / 1e9
    # The flush period itself (at most a second lost) is checked on a fake clock in
    # test_telemetry_mcap.py; here the writer thread shares a loaded 2-core machine with the
    # test, so the wall-time bound is generous: the log ends near the kill, not at the start.
    assert 0 < missing_s <= 5.0, f"{missing_s:.3f} s missing at the end"
    # Everything logged was published, in order: the log is a prefix of what was sent.
    received = by_topic(samples)
    for topic, payloads in by_topic([(t, d) for t, _, d in messages]).items():
        got = received.get(topic, [])
        if got:
            start = payloads.index(got[0]) if got[0] in payloads else len(payloads)
            assert payloads[start:] == got[: len(payloads) - start], topic
    rrd = tmp_path / "killed.rrd"
    done = asyncio.run(trotd("replay", str(log), "-o", str(rrd)))
    assert done.code == 0, done.err
    assert "ends early" in done.err
    rows = rrd_rows(rrd)
    n = Counter(t for t, _, _ in messages)
    assert rows["joints/front_left/coxa"] == n["joints"] > 50
    assert rows["world/robot"] == n["gait"]
