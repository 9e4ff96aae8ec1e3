"""The test suite's time on a fresh clone: the README's test command, as CI runs it.

    python benchmarks/suite_time.py [--runs N]

Each run clones the committed HEAD into a temporary directory (with the shared contract beside
it, as beside this checkout), runs `.ci/run` there with CI=true (a new virtual environment, the
install, then pytest) and records the install's and pytest's wall time and the CPU time of all
it ran. The target is the whole command in at most 600 s on this project's 2-core machine.

The suite is mostly XLA compiles, and the machines of one kind differ in speed from hour to hour
by more than most changes to the suite save. So before and after each run a probe times one
such compile: a small trainer's `init` and first `chunk`, in a fresh process without a
compilation cache, at the tests' optimisation level. It sees the machine around the run, not
during it: two runs with the same probes can still differ (the CPU seconds show by how much).
Prints a table and the machine; writes the `suite_time` section of benchmarks/RESULTS.md.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TARGET_S = 600.0
"""The README's test command on a fresh clone, install included (issue 25)."""

PROBE = """
import json, time
import jax
from quadjax.agents.config import load_preset
from quadjax.agents.sac.trainer import make_trainer
overrides = {"sac.num_envs": 8, "sac.buffer_size": 800, "run.chunk_steps": 20, "sac.batch_size": 16,
             "sac.learning_starts": 10, "sac.actor_hidden": (16, 16), "sac.critic_hidden": (16, 16, 16),
             "task.episode_length": 30, "eval.every": 0, "run.num_seeds": 1, "run.cpu_devices": 1}
trainer = make_trainer(load_preset("paper_hover").with_overrides(overrides))
t = time.perf_counter()
state = trainer.init(jax.random.PRNGKey(0))
state, metrics = trainer.chunk(state)
jax.block_until_ready(metrics)
print("PROBE " + json.dumps(time.perf_counter() - t))
"""
"""A small trainer's init and first chunk, traced and compiled: the kind of work the suite is made of."""

SUMMARY = re.compile(r"^=*\s*(?P<counts>(?:\d+ \w+,? ?)+) in (?P<seconds>[\d.]+)s\b", re.M)


def pytest_summary(output: str) -> tuple[dict[str, int], float]:
    """The counts ({"passed": 368, "skipped": 2}) and seconds of pytest's last summary line in `output`.

    Raises ValueError when `output` holds no such line (pytest did not get to the end)."""
    found = list(SUMMARY.finditer(output))
    if not found:
        raise ValueError("no pytest summary line ('N passed ... in S s') in the output")
    last = found[-1]
    counts = {word: int(n) for n, word in re.findall(r"(\d+) (\w+)", last["counts"])}
    return counts, float(last["seconds"])


def probe_seconds() -> float:
    """The probe's seconds in a fresh process: no compilation cache, the tests' XLA optimisation level."""
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "XLA_FLAGS": "--xla_backend_optimization_level=0"}
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    out = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True, text=True, check=True)
    return json.loads(next(line[6:] for line in out.stdout.splitlines() if line.startswith("PROBE ")))


def clean_head() -> str:
    """The commit a fresh clone gets, with a warning when the working tree holds changes it will not have."""
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                            check=True).stdout.strip()
    dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT, capture_output=True,
                           text=True, check=True).stdout.strip()
    if dirty:
        print(f"warning: uncommitted changes are not measured; the clone is of {commit}", file=sys.stderr)
    return commit


def fresh_clone_run(log: Path) -> dict:
    """Clone HEAD, run its `.ci/run`, and return the figures: wall, install and pytest seconds, CPU seconds,
    the test counts, the exit status (the clone's output, with pytest's 30 slowest tests, goes to `log`)."""
    with tempfile.TemporaryDirectory(prefix="quadjax-suite-") as tmp:
        clone = Path(tmp) / ROOT.name
        subprocess.run(["git", "clone", "-q", str(ROOT), str(clone)], check=True)
        shared = ROOT.parent / "shared"
        if shared.is_dir():  # tests compare docs/SPEC.md with the shared contract beside the checkout
            (Path(tmp) / "shared").symlink_to(shared)
        env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV", "JAX_COMPILATION_CACHE_DIR")}
        env["CI"] = "true"
        # The slowest tests in the log, to compare runs by (it changes only what pytest prints).
        env["PYTEST_ADDOPTS"] = (env.get("PYTEST_ADDOPTS", "") + " --durations=30").strip()
        if sys.prefix != sys.base_prefix:  # run from a virtual environment: the clone's python3 is the system's
            env["PATH"] = os.pathsep.join(p for p in env.get("PATH", "").split(os.pathsep)
                                          if not p.startswith(sys.prefix))
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        start = time.perf_counter()
        with log.open("w") as out:
            returncode = subprocess.run(["bash", ".ci/run"], cwd=clone, env=env, stdout=out,
                                        stderr=subprocess.STDOUT).returncode
        wall = time.perf_counter() - start
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
    counts, pytest_s = pytest_summary(log.read_text())
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return dict(returncode=returncode, wall_s=wall, pytest_s=pytest_s, install_s=wall - pytest_s, cpu_s=cpu,
                counts=counts)


def table_row(run: dict) -> str:
    """One run as a row of the section's table."""
    counts = ", ".join(f"{n} {word}" for word, n in run["counts"].items())
    verdict = "yes" if run["returncode"] == 0 and run["wall_s"] <= TARGET_S else "no"
    if run["returncode"] != 0:
        verdict += f" (exit {run['returncode']})"
    return (f"| {run['date']} | {run['commit']} | {run['install_s']:.0f} | {run['pytest_s']:.1f} | "
            f"{run['wall_s']:.0f} | {run['cpu_s']:.0f} | {counts} | {run['probe_before_s']:.1f}, "
            f"{run['probe_after_s']:.1f} | {verdict} |")


def report(runs: list[dict], machine: str) -> str:
    """The `suite_time` section: the runs, and their median and worst when there are several."""
    lines = ["## Test suite on a fresh clone (`benchmarks/suite_time.py`)", "",
             f"Machine: {machine}",
             f"The README's test command (`.ci/run`: a new virtual environment, the install, pytest) on a fresh "
             f"clone; target: the whole command in at most {TARGET_S:.0f} s. CPU: user and system seconds of "
             "everything it ran. Probe: a small trainer's first compile in a fresh process, before and after "
             "the run (the machine's speed around it, not during it).", "",
             "| date (UTC) | commit | install (s) | pytest (s) | whole command (s) | CPU (s) | tests | probe (s) "
             "| within target |",
             "|---|---|---|---|---|---|---|---|---|", *map(table_row, runs)]
    if len(runs) > 1:
        walls = [r["wall_s"] for r in runs]
        lines += ["", f"Whole command over {len(runs)} runs: median {statistics.median(walls):.0f} s, "
                      f"worst {max(walls):.0f} s."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=1, help="fresh clones to run, one after another")
    args = parser.parse_args(argv)
    if args.runs < 1:
        parser.error(f"--runs must be >= 1, got {args.runs}")
    sys.path.insert(0, str(Path(__file__).parent))
    from _report import machine_description, write_section

    machine, commit, runs = machine_description(), clean_head(), []
    load = os.getloadavg()[0]
    if load > 0.5:
        print(f"warning: load average {load:.2f} before the first run: other work shares the CPU", file=sys.stderr)
    for i in range(args.runs):
        log = Path(tempfile.gettempdir()) / f"quadjax-suite-{commit}-{i}.log"
        date, probe_before = datetime.now(UTC).strftime("%Y-%m-%d %H:%M"), probe_seconds()
        run = fresh_clone_run(log)
        run.update(date=date, commit=commit, probe_before_s=probe_before, probe_after_s=probe_seconds())
        runs.append(run)
        print(table_row(run), f"(log: {log})", flush=True)
    text = report(runs, machine)
    print(text)
    write_section("suite_time", text)
    return 0 if all(r["returncode"] == 0 for r in runs) else 1


if __name__ == "__main__":
    sys.exit(main())
