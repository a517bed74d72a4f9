"""Start-up cost of the command line, measured as whole processes.

Run:  python benchmarks/bench_cli.py [-n 10] [--out benchmarks/results/cli.txt] [--no-importtime]

Each command runs once to warm up (file cache, numba's on-disk cache), then N times; the
best wall time of the N is reported (the least disturbed by other load), with the median,
as a ratio to `python -c pass` and as seconds over it, measured in the same run.  CPU is
the child's least user + system time of the N (less sensitive to other load than the wall
time).  Peak RSS is the child's own maximum resident set (os.wait4's rusage: per process,
and without a /usr/bin/time wrapper in the timed path; /usr/bin/time -v reports the same
number).  Targets (issue 13): --help and --version within 0.15 s of `python -c pass`; a
warm `simulate --preset paper-case-1` whole process <= 0.6 s.

Reference rows: "numba floor" is a process that imports numpy and numba and calls one
cached njit function (what any run of a cached kernel pays before its own work); "with
.pyc" runs simulate with bytecode caching on (PYTHONDONTWRITEBYTECODE unset, the .pyc in a
temporary PYTHONPYCACHEPREFIX), as an installed package runs: with
PYTHONDONTWRITEBYTECODE=1 every rheobatch module is compiled from source in every run.

The import-time section (python -X importtime) lists what each command imports, by
top-level package: where start-up time goes.
"""
from __future__ import annotations

import argparse
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
HELP_BUDGET_S = 0.15  # over `python -c pass`
SIMULATE_BUDGET_S = 0.6  # whole process


def rheobatch_exe() -> list[str]:
    """The console script of this interpreter's environment (what a user types), else -m."""
    exe = Path(sys.executable).with_name("rheobatch")
    if exe.exists():
        return [str(exe)]
    found = shutil.which("rheobatch")
    return [found] if found else [sys.executable, "-m", "rheobatch"]


def run_once(argv: list[str], env: dict | None = None) -> tuple[float, float, float, int]:
    """(wall seconds, CPU seconds (user + system), peak RSS in MiB, exit code) of one process."""
    t0 = time.perf_counter()
    p = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    if hasattr(os, "wait4"):
        _, status, ru = os.wait4(p.pid, 0)
        wall = time.perf_counter() - t0
        p.returncode = os.waitstatus_to_exitcode(status)
        rss = ru.ru_maxrss / (1024 if sys.platform != "darwin" else 1024 * 1024)
        return wall, ru.ru_utime + ru.ru_stime, rss, p.returncode
    import resource  # pragma: no cover - no wait4: RUSAGE_CHILDREN's maximum over all children so far
    p.wait()
    wall = time.perf_counter() - t0
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, float("nan"), ru.ru_maxrss / 1024, p.returncode


def measure(name: str, make_argv, n: int, env: dict | None = None) -> dict:
    """make_argv(i) -> argv of run i (i = -1 is the warm-up), so each run can get a new --out."""
    run_once(make_argv(-1), env)
    walls, cpus, rss, codes = [], [], [], set()
    for i in range(n):
        w, cpu, r, c = run_once(make_argv(i), env)
        walls.append(w)
        cpus.append(cpu)
        rss.append(r)
        codes.add(c)
    return {"name": name, "argv": make_argv(0), "best": min(walls), "median": statistics.median(walls),
            "cpu": min(cpus), "rss": max(rss), "codes": sorted(codes)}


NUMBA_FLOOR = """import numba
@numba.njit(cache=True, nogil=True, error_model="numpy")
def f(x):
    return x + 1.0
"""


def import_profile(argv: list[str], top: int = 12) -> tuple[list[tuple[str, float, int]], float]:
    """([(top-level package, seconds, modules)], total seconds) of the imports of a run under
    python -X importtime.  Each module's own time (without the modules it imports) goes to its
    top-level package, so the numbers add up and nothing is counted twice."""
    r = subprocess.run(argv, capture_output=True, text=True, check=False)  # a failing run still shows its imports
    cost: dict[str, list] = {}
    for line in r.stderr.splitlines():
        if not line.startswith("import time:") or line.count("|") != 2:
            continue
        own, _, name = line[len("import time:"):].split("|")
        try:
            own_us = int(own)
        except ValueError:
            continue  # the header line
        pkg = name.strip().split(".")[0]
        c = cost.setdefault(pkg, [0.0, 0])
        c[0] += own_us / 1e6
        c[1] += 1
    total = sum(c[0] for c in cost.values())
    ranked = sorted(((k, v[0], v[1]) for k, v in cost.items()), key=lambda kv: -kv[1])
    return ranked[:top], total


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-n", type=int, default=10, help="timed runs per command (after one warm-up)")
    ap.add_argument("--out", type=Path, default=HERE / "results" / "cli.txt")
    ap.add_argument("--no-importtime", action="store_true", help="skip the python -X importtime section")
    a = ap.parse_args()
    rb = rheobatch_exe()
    py = [sys.executable]
    load0 = os.getloadavg() if hasattr(os, "getloadavg") else None
    with tempfile.TemporaryDirectory(prefix="bench-cli-") as tmp:
        tmp = Path(tmp)
        sim = tmp / "sim"  # the folder identify reads (written by the warm-up of simulate below)

        def simulate_argv(i, prefix="sim"):
            return [*rb, "simulate", "--preset", "paper-case-1", "--out",
                    str(sim if i < 0 and prefix == "sim" else tmp / f"{prefix}{i}"), "--quiet"]

        rows = [measure("python -c pass", lambda i: [*py, "-c", "pass"], a.n)]
        floor = tmp / "floor"
        floor.mkdir()
        (floor / "floor_kernel.py").write_text(NUMBA_FLOOR)  # its numba cache is written by the warm-up
        rows.append(measure("numba floor: import numba + 1st cached call",
                            lambda i: [*py, "-c", f"import sys; sys.path.insert(0, {str(floor)!r}); "
                                       "import numpy, floor_kernel; floor_kernel.f(1.0)"], a.n))
        for name, args in [("rheobatch", []), ("rheobatch --help", ["--help"]),
                           ("rheobatch --version", ["--version"]), ("rheobatch simulate --help", ["simulate", "--help"])]:
            rows.append(measure(name, lambda i, args=args: [*rb, *args], a.n))
        rows.append(measure("rheobatch simulate --preset paper-case-1 --out DIR --quiet", simulate_argv, a.n))
        pyc_env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
        pyc_env["PYTHONPYCACHEPREFIX"] = str(tmp / "pyc")  # the warm-up writes every module's .pyc there
        rows.append(measure("  the same, with .pyc (as installed)", lambda i: simulate_argv(i, "pyc-sim"), a.n,
                            pyc_env))
        rows.append(measure("rheobatch identify DIR", lambda i: [*rb, "identify", str(sim)], a.n))
        profiles = {}
        if not a.no_importtime:
            pyrb = [*py, "-X", "importtime", "-m", "rheobatch"]
            profiles["rheobatch --help"] = import_profile([*pyrb, "--help"])
            profiles["rheobatch simulate --preset paper-case-1"] = import_profile(
                [*pyrb, "simulate", "--preset", "paper-case-1", "--out", str(tmp / "sim-prof"), "--quiet"])
            profiles["rheobatch identify DIR"] = import_profile([*pyrb, "identify", str(sim)])
    load1 = os.getloadavg() if hasattr(os, "getloadavg") else None

    base = rows[0]["best"]
    load = f", load average {load0[0]:.2f} before, {load1[0]:.2f} after" if load0 else ""
    lines = [(f"# rheobatch CLI start-up: whole processes, best of {a.n} after a warm-up "
              f"(python benchmarks/bench_cli.py -n {a.n})"),
             (f"# {platform.python_implementation()} {platform.python_version()}, {platform.machine()}, "
              f"{os.cpu_count()} CPUs{load}; PYTHONDONTWRITEBYTECODE={os.environ.get('PYTHONDONTWRITEBYTECODE', '')!r} "
              "(the .pyc row unsets it)"),
             (f"# {'command':<58} {'best [s]':>9} {'median [s]':>11} {'ratio':>6} {'+ [s]':>7} {'CPU [s]':>8} "
              f"{'RSS [MiB]':>9}  exit  target")]
    for r in rows:
        over = r["best"] - base
        target = ""
        if r["name"] in ("rheobatch --help", "rheobatch --version"):
            target = f"+{HELP_BUDGET_S:g} s: {'met' if over <= HELP_BUDGET_S else 'MISSED'}"
        elif r["name"].startswith("rheobatch simulate --preset") or r["name"].startswith("  the same"):
            target = f"<= {SIMULATE_BUDGET_S:g} s: {'met' if r['best'] <= SIMULATE_BUDGET_S else 'MISSED'}"
        lines.append(f"  {r['name']:<58} {r['best']:>9.3f} {r['median']:>11.3f} {r['best'] / base:>6.1f} "
                     f"{over:>7.3f} {r['cpu']:>8.3f} {r['rss']:>9.1f}  {','.join(map(str, r['codes'])):>4}  {target}")
    for name, (prof, total) in profiles.items():
        lines.append("")
        lines.append(f"# imports of `{name}`: {total:.3f} s in all (python -X importtime; each module's own time, "
                     "summed per top-level package; importtime itself adds overhead)")
        lines += [f"  {mod:<40} {t:>7.3f} s  {n:>4} modules" for mod, t, n in prof]
    text = "\n".join(lines) + "\n"
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(text)
    print(text, end="")
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
