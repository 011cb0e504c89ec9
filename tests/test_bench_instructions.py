"""bench/bench_instructions.py: its replays run the functions they name on the inputs the
walking controller gave them, its parser reads real callgrind dumps, and without valgrind it
says so and passes (``make bench`` on a machine without it)."""

from __future__ import annotations

import importlib.util
import os
import shutil
import subprocess
import sys
import types
from pathlib import Path
from typing import Any

import pytest

from trotd.daemon import records
from trotd.daemon.bus_task import BusState
from trotd.daemon.controller import Controller, TickOutput
from trotd.daemon.safety import Mode
from trotd.gait import kinematics, trot
from trotd.telemetry.schema import JointsRecord, ServosRecord

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "bench" / "bench_instructions.py"
N = 12


def _load() -> types.ModuleType:
    spec = importlib.util.spec_from_file_location("bench_instructions", SCRIPT)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("bench_instructions", mod)  # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


bi = _load()


@pytest.fixture
def todo() -> dict[str, Any]:
    plain = bi.record(N, sensed=False)
    sensed = bi.record(N, sensed=True)
    return {p.name: p for p in bi.parts(plain, sensed, bi.record_standing(N))}


def _calls(fn: Any, *args: Any) -> tuple[Any, list[types.CodeType]]:
    """fn(*args), and the code of each Python function fn itself called (depth 1 only)."""
    seen: list[types.CodeType] = []
    depth = 0

    def prof(frame: types.FrameType, event: str, _: Any) -> None:
        nonlocal depth
        if event == "call":
            depth += 1
            if depth == 2:
                seen.append(frame.f_code)
        elif event == "return":
            depth -= 1

    sys.setprofile(prof)
    try:
        r = fn(*args)
    finally:
        sys.setprofile(None)
    return r, seen


def test_the_parts_are_those_named_and_the_recording_is_a_walk(todo: dict[str, Any]) -> None:
    assert list(todo) == ["baseline", bi.PLAIN, bi.SENSED, bi.STANDING, "trot.step",
                          "kinematics.inverse",
                          "GoalUnits.__call__", "GaitState.odometry",
                          "Controller.tracking_fault", "records.tick_snapshot"]
    for p in todo.values():
        assert len(p.inputs) == N, p.name
    # Every recorded tick walked mid-stride, and the recorders are gone again.
    assert all(s.half is not None for s in todo["trot.step"].inputs)
    assert all(isinstance(o, TickOutput) and o.goals for o in todo[bi.PLAIN].expected)
    assert trot.step is todo["trot.step"].target
    assert kinematics.inverse is todo["kinematics.inverse"].target
    # The sensed walk had its senses: a compass and a range reading every tick.
    assert all(s.yaw_rad is not None and s.range_m is not None
               for _, s in todo[bi.SENSED].inputs)
    assert all(s.range_m is None and s.yaw_rad is None for _, s in todo[bi.PLAIN].inputs)
    # Standing: goals every tick, the same ones, no motion.
    stood = todo[bi.STANDING].expected
    assert all(o.mode is Mode.STANDING and o.motion is None and o.goals == stood[0].goals
               for o in stood)


def test_each_replay_calls_exactly_the_function_it_names(todo: dict[str, Any]) -> None:
    for p in todo.values():
        _, seen = _calls(p.fn, None, p.inputs[0])
        if p.target is None:  # the baseline calls nothing
            assert seen == [], seen
        else:
            assert seen == [p.target.__code__], (p.name, seen)


def test_each_replay_gives_what_the_walking_controller_got(todo: dict[str, Any]) -> None:
    for p in todo.values():
        if not p.expected or p.target is None:
            continue
        got = [p.fn(None, x) for x in p.inputs]
        assert got == p.expected, p.name
    # (The whole tick: the twin walked the recorded (now, senses) to the same outputs, bit
    # for bit, goals and odometry floats, in both walks.)
    # The odometry read is that of the state trot.step returned, as the tick shows it.
    odo = todo["GaitState.odometry"]
    steps = todo["trot.step"]
    assert [r[0] for r in steps.expected] == odo.inputs


def test_the_tracking_replay_sees_the_bus_the_controller_sees(todo: dict[str, Any]) -> None:
    p = todo["Controller.tracking_fault"]
    assert p.expected == [None] * N  # a healthy walk
    ctl = p.fn.__closure__[0].cell_contents.__self__
    assert isinstance(ctl, Controller)
    now = p.inputs[-1]
    sid = ctl.servo_map.ids[4]
    assert isinstance(ctl.bus, BusState)
    ctl.bus.tracking[sid] = (200, now - 2_000_000_000, False)  # far off and not moving, 2 s
    lag = p.fn(None, now)
    assert lag is not None and lag[1] == sid and lag == ctl.tracking_fault(now)


def test_the_snapshot_replay_is_the_daemons_call(todo: dict[str, Any]) -> None:
    p = todo["records.tick_snapshot"]
    outs = todo[bi.PLAIN].expected
    ids = todo[bi.PLAIN].fn.__closure__[0].cell_contents.__self__.servo_map.ids
    for x, out in zip(p.inputs, outs, strict=True):
        snap = p.fn(None, x)
        assert snap[1] is out  # the tick's own output
        recs = records.snapshot_records(snap)
        joints = recs[0]
        assert isinstance(joints, JointsRecord)
        assert joints.goal_units == [out.goals[i] for i in ids] and joints.stamp_ns == x[0]
        assert not any(isinstance(r, ServosRecord) for r in recs)  # not due in these ticks
    # On a tick it is due (1 in 50), the servos record is built from the bus's health.
    now, out, stats, _ = p.inputs[0]
    recs = records.snapshot_records(p.fn(None, (now, out, stats, True)))
    (servos,) = [r for r in recs if isinstance(r, ServosRecord)]
    assert [s.id for s in servos.servos] == list(ids) and all(s.online for s in servos.servos)
    assert sum(x[3] for x in bi.parts(bi.record(51, sensed=False), None)[-1].inputs) == 1


def test_counts_subtract_the_baseline_and_divide() -> None:
    names = ["baseline", bi.PLAIN, bi.SENSED, "trot.step", "kinematics.inverse",
             "GoalUnits.__call__", "GaitState.odometry", "Controller.tracking_fault",
             "records.tick_snapshot"]
    totals = [1000, 21000, 25000, 5000, 6000, 4000, 2000, 1400, 2600]
    per = bi.counts(totals, names, 10)
    assert per["baseline"] == 100
    assert per[bi.PLAIN] == 2000 and per["trot.step"] == 400
    assert per["controller rest"] == 2000 - (400 + 500 + 300 + 100)
    assert per["pure tick"] == 40 + 2000 + 160
    with pytest.raises(SystemExit, match="8 callgrind dumps for 9 parts"):
        bi.counts(totals[:-1], names, 10)


def test_dump_total_reads_the_summary_and_refuses_other_files() -> None:
    text = "# callgrind format\nversion: 1\nevents: Ir\nsummary: 12345\n\nfn=(1) f\n0 7\n"
    assert bi.dump_total(text) == 12345
    assert bi.dump_total(text.replace("summary", "totals")) == 12345
    with pytest.raises(ValueError, match="events: Ir"):
        bi.dump_total("events: Dr\nsummary: 3\n")
    with pytest.raises(ValueError, match="summary"):
        bi.dump_total("events: Ir\n")


@pytest.mark.skipif(shutil.which("valgrind") is None,
                    reason="valgrind is not installed: no real callgrind dump to parse")
def test_the_parser_reads_real_callgrind_dumps(tmp_path: Path) -> None:
    # Two reduce calls over 1000 and 3000 items: two dumps, the second about 3 times the
    # first (the same function per item), nothing counted outside them.
    code = ("import functools\n"
            "f = lambda a, x: a + x\n"
            "for _ in range(3): [f(0, i) for i in range(3000)]\n"
            "functools.reduce(f, range(1000), 0)\n"
            "functools.reduce(f, range(3000), 0)\n")
    cmd = bi.valgrind_command(str(tmp_path / "cg.%p"), [sys.executable, "-c", code])
    r = subprocess.run(cmd, capture_output=True, text=True, check=False)
    assert r.returncode == 0, r.stderr[-2000:]
    pids = {int(p.name.split(".")[1]) for p in tmp_path.glob("cg.*")}
    assert len(pids) == 1
    small, large = bi.read_dumps(tmp_path, pids.pop())
    assert small > 1000 * 10
    assert 2.5 < large / small < 3.5


def test_without_valgrind_it_says_so_and_passes(tmp_path: Path) -> None:
    env = {**os.environ, "PATH": str(tmp_path)}  # an empty directory: no valgrind on it
    r = subprocess.run([sys.executable, str(SCRIPT)], capture_output=True, text=True,
                       env=env, cwd=ROOT, check=False)
    assert r.returncode == 0, r.stderr
    assert r.stdout.splitlines() == [
        "bench_instructions: valgrind is not on the PATH: no instruction counts "
        "(apt install valgrind)"]
    assert r.stderr == ""
