"""Instructions per tick of the control tick's pure parts, counted by callgrind.

Wall times on a shared machine are noisy; the number of instructions the CPU executes for
the same inputs is not (the same command run twice gives the same totals to the
instruction). The memory layout still shows a little: the same code imported from another
path, or measured by an edited copy of this script, moves a whole tick by up to ~0.3 %
(0.4k) and a part by a few tens. Compare two versions in one run of one script
(``--against``). Issue 10's tick work was judged by this count; this script is that
method, kept.

Method. A Controller is built as ``bench/bench_tick.py`` ``hot()`` builds it (the default
config, ``stand`` for 100 ticks, then ``forward 500cm``; 60 walking ticks to warm up), and
the bus state is one the bus task leaves mid-walk (present positions and healthy tracking
for each servo). Then N walking ticks (``--ticks``, default 200) run as ``Daemon._tick``
runs them (``tracking_fault``, then ``tick`` with the tick's senses), and every call the
tick makes to ``trot.step``, ``kinematics.inverse`` and the goal units (``GoalUnits``) is
recorded with its arguments and its result. Each part is then replayed over its N recorded
inputs inside one ``functools.reduce`` call: callgrind counts only inside ``functools_reduce``
(``--collect-atstart=no --toggle-collect=functools_reduce``) and writes one dump after each
(``--dump-after=functools_reduce``), so each dump is one part. A reduce over a function that
returns its input (the baseline) is subtracted, and the rest divided by N. The whole
``Controller.tick`` is replayed on a twin controller built the same way, over the recorded
(now, senses) of each tick, so it gives the very outputs recorded (tests check it). The
"compass, range" variant feeds the tick as ``tests/test_tick_golden.py`` does (a CMPS11
reading at 10 Hz, an HC-SR04 reading every 60 ms, a wall 8 m ahead, obstacle stop at
0.10 m, heading hold on). The garbage collector is off inside the counted calls (its
collections fall where the allocations before put them, not where the part is); Python 3.11
specialises its bytecode after a few runs, so every replay function runs over its inputs
three times first, uncounted.

Parts: the whole ``Controller.tick`` (plain walking, with the senses, and standing: stood
up, no motion, the same number of ticks replayed on a twin as well), inside the walking one
``trot.step``, ``kinematics.inverse``, ``GoalUnits.__call__`` (joint angles to AX-12A
goals), ``GaitState.odometry`` (one read, of the state ``trot.step`` returned); and what
``Daemon._tick`` calls besides: ``Controller.tracking_fault`` and ``records.tick_snapshot``
(with the 1 Hz servos record on the ticks it is due, as the daemon does). Not counted: the
senses' snapshot, the post to the bus task, the telemetry hand-over, the event loop and the
timer; see ``bench/bench_tick.py`` for the wall time of the whole tick.

    .venv/bin/python bench/bench_instructions.py [--ticks 200] [--json] [--source DIR]
                                                 [--against DIR]

``--source DIR`` measures another version of the code: DIR is a checkout's top (for example
``git archive 7353383 | tar -x -C /tmp/before``); its daemon/, drivers/, gait/ and
telemetry/ are imported as ``trotd.*`` (a package tree of links put first on PYTHONPATH).
``--against DIR`` measures DIR's code too and prints it as a "before" column beside this
one (twice the time: ~30 s).
Without valgrind on the PATH it says so in one line and exits 0. Needs a Python with its
symbols (``functools_reduce`` must be visible to callgrind): it checks that every part got
its dump.
"""

from __future__ import annotations

import argparse
import functools
import gc
import json
import math
import os
import random
import re
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
MARKER = "functools_reduce"  # CPython's C function behind functools.reduce
DEFAULT_TICKS = 200
STAND_TICKS = 100
WARM_TICKS = 60
WARM_RUNS = 3
WALL_M = 8.0
PLAIN = "Controller.tick, walking"
SENSED = "Controller.tick, walking, compass + range, heading hold"
STANDING = "Controller.tick, standing"
# (row label, part name) in the table's order; the parts run in the order parts() lists.
ROWS = [
    ("`Controller.tick`, walking", PLAIN),
    ("`Controller.tick`, walking, compass + range, heading hold", SENSED),
    ("`Controller.tick`, standing (no motion)", STANDING),
    ("  inside the walking tick: `trot.step`", "trot.step"),
    ("  inside it: `kinematics.inverse` (4 legs)", "kinematics.inverse"),
    ("  inside it: `GoalUnits.__call__` (12 goals)", "GoalUnits.__call__"),
    ("  inside it: `GaitState.odometry` (one read)", "GaitState.odometry"),
    ("  the controller's own work (the walking tick less those four)", "controller rest"),
    ("`Controller.tracking_fault` (healthy walk)", "Controller.tracking_fault"),
    ("`records.tick_snapshot` (servos record 1 tick in 50)", "records.tick_snapshot"),
    ("`Daemon._tick`'s pure calls: tracking_fault + tick + snapshot", "pure tick"),
]


def valgrind_command(out_file: str, argv: Sequence[str]) -> list[str]:
    """The callgrind command line that counts inside each functools.reduce call and writes a
    dump after each (valgrind's manual, callgrind: --collect-atstart, --toggle-collect,
    --dump-after; %p in the file name is the process id)."""
    return ["valgrind", "--tool=callgrind", "--collect-atstart=no",
            f"--toggle-collect={MARKER}", f"--dump-after={MARKER}",
            f"--callgrind-out-file={out_file}", *argv]


_TOTAL = re.compile(r"^(?:summary|totals):\s+(\d+)", re.M)


def dump_total(text: str) -> int:
    """Instructions (Ir) of one callgrind dump: its ``summary:`` line (or ``totals:``; the
    callgrind format's header, valgrind docs "Callgrind Format Specification")."""
    events = re.search(r"^events:\s+(\S+)", text, re.M)
    if events is None or events.group(1) != "Ir":
        raise ValueError("not a callgrind dump of Ir (no 'events: Ir' line)")
    m = _TOTAL.search(text)
    if m is None:
        raise ValueError("no summary: or totals: line in the callgrind dump")
    return int(m.group(1))


def read_dumps(out_dir: Path, pid: int) -> list[int]:
    """The totals of callgrind.<pid>'s numbered dumps (``cg.<pid>.1``, ``.2``, ...) in order;
    the final dump (no number, written at exit) is left out: it counts nothing while
    collection is off, and is checked to be empty."""
    numbered: list[tuple[int, int]] = []
    for p in out_dir.glob(f"cg.{pid}.*"):
        suffix = p.name.rsplit(".", 1)[1]
        if suffix.isdigit():
            numbered.append((int(suffix), dump_total(p.read_text())))
    last = out_dir / f"cg.{pid}"
    if last.exists() and dump_total(last.read_text()) != 0:
        raise ValueError(f"{last}: instructions counted outside the reduce calls")
    return [t for _, t in sorted(numbered)]


# --- the harness (the child, under callgrind; imports trotd only here) ----------------------
@dataclass
class Part:
    """One row: ``fn(acc, x)`` returns ``target``'s result for the recorded input ``x``;
    ``target`` is the function it names (the test checks it is the one called)."""

    name: str
    fn: Callable[[Any, Any], Any]
    inputs: list[Any]
    target: Callable[..., Any] | None
    expected: list[Any] = field(default_factory=list)  # what the walking controller got


@dataclass
class Walk:
    """N recorded walking ticks: the inputs of each tick and of each call it made."""

    ctl: Any  # the controller that walked them
    twin: Any  # a controller built the same way, at the state the recorded ticks start from
    bus: Any  # the BusState both see
    ticks: list[tuple[int, Any]] = field(default_factory=list)  # (now_ns, senses)
    outs: list[Any] = field(default_factory=list)  # each tick's TickOutput
    lags: list[Any] = field(default_factory=list)  # tracking_fault before each tick
    steps: list[tuple[Any, float, Any]] = field(default_factory=list)  # (state, dt_s, result)
    inverses: list[tuple[Any, Any, Any]] = field(default_factory=list)  # (feet, robot, angles)
    goals: list[tuple[Any, Any]] = field(default_factory=list)  # (angles, goals)


class _Senses:
    """The senses a tick gets, as tests/test_tick_golden.py makes them: a CMPS11 reading at
    10 Hz (the body drifting 3 deg a metre, 0.3 deg noise, tenths of a degree) and an HC-SR04
    reading every 60 ms (a wall WALL_M ahead, 2 mm noise, 3 mm steps); or none (plain)."""

    def __init__(self, ctl: Any, sensed: bool, inputs: type, none: Any) -> None:
        self.ctl, self.sensed, self.inputs, self.none = ctl, sensed, inputs, none
        self.rng = random.Random(7)
        self.compass = (0.0, 0)
        self.sonar = (WALL_M, 0)

    def __call__(self, t: int) -> Any:
        if not self.sensed:
            return self.none  # what Senses.snapshot gives with no sensor
        odom = self.ctl.gait.odometry
        if t % 100_000_000 == 0:
            deg = math.degrees(odom.yaw_rad + math.radians(3.0) * odom.x_m)
            self.compass = (math.radians(round(deg + self.rng.gauss(0.0, 0.3), 1)), t)
        if t % 60_000_000 == 0:
            r = WALL_M - odom.x_m + self.rng.gauss(0.0, 0.002)
            self.sonar = (round(r / 0.003) * 0.003, t)
        return self.inputs(range_m=self.sonar[0], range_age_s=(t - self.sonar[1]) / 1e9,
                           range_stamp_ns=self.sonar[1], yaw_rad=self.compass[0],
                           yaw_stamp_ns=self.compass[1])


def _bus(servo_ids: Sequence[int]) -> Any:
    """A bus state as the bus task leaves it mid-walk: every servo read, online, near its
    goal (tracking within the bound, the healthy walk's case)."""
    from trotd.daemon.bus_task import BusState, ServoHealth
    from trotd.drivers.dynamixel.servobus import ServoReading

    bus = BusState(present_units={i: 512 for i in servo_ids}, torque_on=True)
    for i in servo_ids:
        bus.health[i] = ServoHealth(reading=ServoReading(
            id=i, position_units=512, speed_units=40, load_units=1024 + 90, voltage_units=118,
            temperature_c=38, error=0, stamp_ns=0))
        bus.tracking[i] = (3, 0, False)
    return bus


def _controller(sensed: bool, bus: Any,
                walking: bool = True) -> tuple[Any, int, int, _Senses]:
    """A controller walking ``forward 500cm`` (or standing) after WARM_TICKS, the time of its
    last tick, the period and its senses. Deterministic: built twice, the same state."""
    from trotd.daemon import controller as c
    from trotd.daemon import grammar as g
    from trotd.daemon.config import load_config

    cfg = load_config()
    ctl = c.Controller(cfg.robot_geometry(), cfg.gait_params(), cfg.servo_map(), dt_s=0.02,
                       obstacle_stop_m=0.10 if sensed else None,
                       heading_gain_per_s=1.0 if sensed else None)
    ctl.present = ctl.sit_angles
    ctl.bus = bus
    senses = _Senses(ctl, sensed, c.SenseInputs, getattr(c, "NO_SENSES", c.SenseInputs()))
    now = 0
    assert ctl.submit(g.parse("stand"), now).ok
    for _ in range(STAND_TICKS):
        now += cfg.period_ns
        ctl.tick(now, senses(now))
    if walking:
        assert ctl.submit(g.parse("forward 500cm"), now).ok
    for _ in range(WARM_TICKS):
        now += cfg.period_ns
        ctl.tracking_fault(now)
        ctl.tick(now, senses(now))
    assert ctl.mode is (c.Mode.WALKING if walking else c.Mode.STANDING), ctl.mode
    return ctl, now, cfg.period_ns, senses


def _ticks(walk: Walk, n: int, now: int, period: int, senses: Any) -> None:
    """N ticks of ``walk.ctl`` as Daemon._tick runs them (the tracking check, then the tick),
    each one's (now, senses), tracking answer and output kept."""
    ctl = walk.ctl
    for _ in range(n):
        now += period
        s = senses(now)
        walk.lags.append(ctl.tracking_fault(now))
        walk.ticks.append((now, s))
        walk.outs.append(ctl.tick(now, s))


def record_standing(n: int) -> Walk:
    """N standing ticks (stood up, no motion) as Daemon._tick runs them: their (now, senses)
    and outputs, and the twin to replay them on."""
    from trotd.daemon import controller as c
    from trotd.daemon.config import load_config

    bus = _bus(load_config().servo_map().ids)
    ctl, now, period, senses = _controller(False, bus, walking=False)
    walk = Walk(ctl=ctl, twin=_controller(False, bus, walking=False)[0], bus=bus)
    _ticks(walk, n, now, period, senses)
    assert ctl.mode is c.Mode.STANDING and all(o.goals for o in walk.outs), "not standing"
    return walk


def record(n: int, sensed: bool) -> Walk:
    """N walking ticks as Daemon._tick runs them, every call of the parts recorded."""
    from trotd.daemon import controller as c
    from trotd.daemon.config import load_config
    from trotd.gait import kinematics, trot
    from trotd.gait.geometry import RobotGeometry

    bus = _bus(load_config().servo_map().ids)
    # Two builds: the walker, and the twin the whole tick's replay runs on.
    ctl, now, period, senses = _controller(sensed, bus)
    twin = _controller(sensed, bus)[0]
    walk = Walk(ctl=ctl, twin=twin, bus=bus)
    step, inverse = trot.step, kinematics.inverse
    goal_units = ctl._goal_units

    def rec_step(state: trot.GaitState,
                 dt_s: float) -> tuple[trot.GaitState, trot.FootTargets, trot.SwingFlags]:
        r = step(state, dt_s)
        walk.steps.append((state, dt_s, r))
        return r

    def rec_inverse(feet_body_m: kinematics.FootTargets,
                    robot: RobotGeometry) -> kinematics.JointAngles:
        r = inverse(feet_body_m, robot)
        walk.inverses.append((feet_body_m, robot, r))
        return r

    class RecGoals:  # the controller checks .servo_map, then calls it
        servo_map = goal_units.servo_map

        def __call__(self, angles: Any) -> Any:
            r = goal_units(angles)
            walk.goals.append((angles, r))
            return r

    trot.step, kinematics.inverse = rec_step, rec_inverse  # the controller calls them so
    ctl._goal_units = RecGoals()
    try:
        _ticks(walk, n, now, period, senses)
    finally:
        trot.step, kinematics.inverse = step, inverse
        ctl._goal_units = goal_units
    assert ctl.mode is c.Mode.WALKING and all(o.goals for o in walk.outs), "not walking"
    assert len(walk.steps) == len(walk.inverses) == len(walk.goals) == n
    assert all(st.half is not None for st, _, _ in walk.steps), "a tick not walking"
    return walk


def parts(plain: Walk, sensed: Walk | None, standing: Walk | None = None) -> list[Part]:
    """The replay of each part over its recorded inputs (the plain walk's; the sensed walk
    and the standing ticks for the whole tick only), the baseline first."""
    from trotd.daemon import controller as c
    from trotd.daemon import records
    from trotd.daemon.clock import LoopStats
    from trotd.gait import kinematics, trot

    step, inverse = trot.step, kinematics.inverse
    dt_s = plain.ctl.dt_s
    robot = plain.ctl.robot
    goal_units = plain.ctl._goal_units
    assert isinstance(goal_units, c.GoalUnits)
    odometry = type(plain.steps[0][2][0]).odometry
    track = plain.ctl.tracking_fault
    snapshot = records.tick_snapshot
    bus = plain.bus
    smap = plain.ctl.servo_map
    table = records.PresentAngles(smap)
    period_ns = round(plain.ctl.dt_s * 1e9)
    every = 50  # Daemon._servos_every: round(control.rate_hz), the 1 Hz servos record
    bus.present_units.update(plain.outs[-1].goals)
    bus.goal_units.update(plain.outs[-1].goals)

    def nothing(_: Any, x: Any) -> Any:
        return x

    def do_step(_: Any, s: Any) -> Any:
        return step(s, dt_s)

    def do_inverse(_: Any, f: Any) -> Any:
        return inverse(f, robot)

    def do_goals(_: Any, a: Any) -> Any:
        return goal_units(a)

    def do_odometry(_: Any, s: Any) -> Any:
        return s.odometry

    def do_track(_: Any, now: int) -> Any:
        return track(now)

    def do_snapshot(_: Any, x: Any) -> Any:
        now, out, stats, due = x
        return snapshot(now, out, stats, bus, smap, period_ns=period_ns, dropped=0,
                        servos_due=due, table=table, present=None)

    def ticker(ctl: Any) -> Callable[[Any, Any], Any]:
        tick = ctl.tick

        def do_tick(_: Any, x: Any) -> Any:
            now, s = x
            return tick(now, s)
        return do_tick

    k0 = STAND_TICKS + WARM_TICKS
    snaps = [(now, out, LoopStats(ticks=k0 + i, last_period_ns=period_ns,
                                  last_compute_ns=40_000), (k0 + i) % every == 0)
             for i, ((now, _), out) in enumerate(zip(plain.ticks, plain.outs, strict=True))]
    out = [
        Part("baseline", nothing, plain.ticks, None, plain.ticks),
        Part(PLAIN, ticker(plain.twin), plain.ticks, c.Controller.tick, plain.outs),
    ]
    if sensed is not None:
        out.append(Part(SENSED, ticker(sensed.twin), sensed.ticks, c.Controller.tick,
                        sensed.outs))
    if standing is not None:
        out.append(Part(STANDING, ticker(standing.twin), standing.ticks, c.Controller.tick,
                        standing.outs))
    out += [
        Part("trot.step", do_step, [s for s, _, _ in plain.steps], step,
             [r for _, _, r in plain.steps]),
        Part("kinematics.inverse", do_inverse, [f for f, _, _ in plain.inverses], inverse,
             [a for _, _, a in plain.inverses]),
        Part("GoalUnits.__call__", do_goals, [a for a, _ in plain.goals],
             type(goal_units).__call__, [g for _, g in plain.goals]),
        Part("GaitState.odometry", do_odometry, [r[0] for _, _, r in plain.steps],
             odometry.fget, [o.odometry for o in plain.outs]),
        Part("Controller.tracking_fault", do_track, [now for now, _ in plain.ticks],
             c.Controller.tracking_fault, plain.lags),
        Part("records.tick_snapshot", do_snapshot, snaps, snapshot, []),
    ]
    return out


def measure(n: int, sensed: bool = True) -> dict[str, Any]:
    """Record, warm every replay up, then one reduce per part (counted under callgrind).
    Returns the parts' names in the order of their dumps, and what was measured."""
    import trotd.daemon
    import trotd.gait

    plain = record(n, sensed=False)
    walked = record(n, sensed=True) if sensed else None
    todo = parts(plain, walked, record_standing(n))
    for p in todo:
        if p.name.startswith("Controller.tick"):
            continue  # the twin's ticks are the recorded ones: run once, counted
        for _ in range(WARM_RUNS):
            for x in p.inputs:
                p.fn(None, x)
    gc.collect()
    gc.disable()
    try:
        for p in todo:
            functools.reduce(p.fn, p.inputs, None)
    finally:
        gc.enable()
    return {"parts": [p.name for p in todo], "ticks": n,
            "daemon": str(Path(trotd.daemon.__file__).resolve().parent),
            "gait": str(Path(trotd.gait.__file__).resolve().parent)}


# --- the parent: runs the child under callgrind, reads the dumps ---------------------------
def _tree(source: Path, tmp: Path) -> Path:
    """A package tree ``trotd/`` whose subpackages are source's top-level folders (as the
    editable install maps them), for PYTHONPATH."""
    pkg = tmp / "trotd"
    pkg.mkdir(parents=True)
    root = source / "packaging" / "trotd" / "__init__.py"
    (pkg / "__init__.py").write_text(root.read_text() if root.exists() else "")
    for name in ("daemon", "drivers", "gait", "telemetry"):
        if not (source / name).is_dir():
            raise SystemExit(f"bench_instructions: {source} has no {name}/")
        (pkg / name).symlink_to((source / name).resolve())
    return tmp


def counts(totals: Sequence[int], names: Sequence[str], n: int) -> dict[str, float]:
    """Instructions per tick of each part: (its dump - the baseline's) / n, and the derived
    rows (the controller's own work, the daemon tick's pure calls)."""
    if len(totals) != len(names):
        raise SystemExit(f"bench_instructions: {len(totals)} callgrind dumps for {len(names)} "
                         f"parts (is {MARKER} called elsewhere, or not visible to callgrind?)")
    base = totals[0]
    per = {name: (t - base) / n for name, t in zip(names, totals, strict=True)}
    per["baseline"] = base / n
    inner = ("trot.step", "kinematics.inverse", "GoalUnits.__call__", "GaitState.odometry")
    per["controller rest"] = per[PLAIN] - sum(per[k] for k in inner)
    per["pure tick"] = (per["Controller.tracking_fault"] + per[PLAIN]
                        + per["records.tick_snapshot"])
    return per


def run(n: int, source: Path | None) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="bench_instructions.") as tmp_s:
        tmp = Path(tmp_s)
        env = {**os.environ, "PYTHONHASHSEED": "0", "OPENBLAS_NUM_THREADS": "1"}
        if source is not None:
            env["PYTHONPATH"] = str(_tree(source.resolve(), tmp / "tree"))
        out_dir = tmp / "out"
        out_dir.mkdir()
        cmd = valgrind_command(str(out_dir / "cg.%p"),
                               [sys.executable, str(Path(__file__).resolve()), "--child",
                                "--ticks", str(n)])
        r = subprocess.run(cmd, cwd=HERE.parent, env=env, capture_output=True, text=True)
        if r.returncode:
            raise SystemExit(f"bench_instructions: the child failed (exit {r.returncode}):\n"
                             f"{r.stderr[-3000:]}")
        child = json.loads(r.stdout.strip().splitlines()[-1])
        pids = {int(p.name.split(".")[1]) for p in out_dir.glob("cg.*")}
        if len(pids) != 1:
            raise SystemExit(f"bench_instructions: callgrind dumps of {len(pids)} processes")
        totals = read_dumps(out_dir, pids.pop())
    per = counts(totals, child["parts"], n)
    return {"ticks": n, "daemon": child["daemon"], "gait": child["gait"],
            "instructions_per_tick": {k: round(v) for k, v in per.items()},
            "raw": dict(zip(child["parts"], totals, strict=True))}


def table(res: dict[str, Any], before: dict[str, Any] | None = None) -> str:
    """The markdown table; with ``before`` (another version's result) a column for it and
    the change."""
    per = res["instructions_per_tick"]
    head = (f"callgrind, instructions per tick ({res['ticks']} ticks; the baseline's "
            f"{per['baseline']} subtracted; code: {Path(res['daemon']).parent})")
    if before is None:
        lines = [head, "", "| part | instructions per tick |", "|---|---:|"]
        lines += [f"| {label} | {per[key] / 1000:.1f}k |" for label, key in ROWS if key in per]
        return "\n".join(lines)
    old = before["instructions_per_tick"]
    lines = [head, f"before: {Path(before['daemon']).parent}", "",
             "| part | before | after | change |", "|---|---:|---:|---:|"]
    for label, key in ROWS:
        if key in per and key in old:
            a, b = old[key], per[key]
            change = f"{(b - a) / a * 100:+.0f} %" if a else ""
            lines.append(f"| {label} | {a / 1000:.1f}k | {b / 1000:.1f}k | {change} |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--ticks", type=int, default=DEFAULT_TICKS, help="walking ticks replayed")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--source", type=Path, help="a checkout's top: measure its code")
    ap.add_argument("--against", type=Path, metavar="DIR",
                    help="also measure the checkout at DIR, as the 'before' column")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.ticks < 1:
        ap.error("--ticks must be at least 1")
    if a.child:
        print(json.dumps(measure(a.ticks)))
        return 0
    if shutil.which("valgrind") is None:
        print("bench_instructions: valgrind is not on the PATH: no instruction counts "
              "(apt install valgrind)")
        return 0
    res = run(a.ticks, a.source)
    before = run(a.ticks, a.against) if a.against is not None else None
    if a.json:
        print(json.dumps(res if before is None else {"before": before, "after": res}, indent=2))
    else:
        print(table(res, before))
    return 0


if __name__ == "__main__":
    sys.exit(main())
