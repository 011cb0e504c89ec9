"""`make bench`: every benchmark in bench/, one after another, each printing its own table.

Run one alone with `.venv/bin/python bench/bench_<name>.py` (each takes --help), or some of
them with `.venv/bin/python bench/run_all.py bus daemon`. The figures in the README's
performance table come from this command on a 2-core machine like CI's; bench_bus runs the
ROBOTIS DynamixelSDK beside trotd's bus on the same emulator and prints the ratio;
bench_instructions counts the tick's instructions under callgrind (deterministic, where the
wall times of a shared machine are not; it says so and passes without valgrind).
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ORDER = ["bench_gait.py", "bench_tick.py", "bench_instructions.py", "bench_bus.py",
         "bench_daemon.py", "bench_telemetry.py", "bench_faults.py", "bench_servo.py",
         "bench_sim.py", "bench_start.py"]
# Extra runs of a benchmark, after its default one: issue 10's loop period error under a
# flood of 1000 cmd queries a second, with the rate limit off and on.
EXTRA = {"bench_daemon.py": [["--seconds", "30", "--telemetry", "on", "--flood", "1000",
                              "--limit", "both"]]}


def main(argv: list[str]) -> int:
    wanted = {f"bench_{a.removeprefix('bench_').removesuffix('.py')}.py" for a in argv}
    unknown = wanted - set(ORDER)
    if unknown:
        print(f"run_all: no such benchmark: {', '.join(sorted(unknown))}", file=sys.stderr)
        return 2
    failed = []
    for name in ORDER:
        if wanted and name not in wanted:
            continue
        path = HERE / name
        if not path.exists():
            continue
        for args in [[], *EXTRA.get(name, [])]:
            title = " ".join([name, *args])
            print(f"\n## {title}\n", flush=True)
            t0 = time.monotonic()
            r = subprocess.run([sys.executable, str(path), *args], cwd=HERE.parent)
            print(f"({title}: {time.monotonic() - t0:.0f} s, exit {r.returncode})", flush=True)
            if r.returncode:
                failed.append(title)
    if failed:
        print(f"failed: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
