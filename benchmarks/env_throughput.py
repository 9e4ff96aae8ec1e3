"""Environment steps per second of the full `QuadrotorEnv.step` against the batch size.

    python benchmarks/env_throughput.py                  # N = 1 ... 65,536, both configurations
    python benchmarks/env_throughput.py --quick          # fewer sizes, shorter timings
    python benchmarks/env_throughput.py --baseline REF   # also time the library at git REF(s)

What is timed: one jitted `lax.scan` over T steps of the vmapped full env step (RK4
dynamics at the default substeps, observation, reward, goal, wind, crash checks), with
every rotor failure, mixed trajectories ("hover", "circle_xy", "saddle", "random") and
gusts up to 2 m/s, and a cheap action that changes every step. T is calibrated so one
call runs >= 1 s (0.25 s with --quick); compile time (lower + compile) is reported apart;
each figure is the best of a few calls, each inside `block_until_ready`.

Two configurations, each in its own process (XLA reads its flags once per process):

* default: the library as a user gets it: `jax.vmap(env.step)` over the leading batch
  axis (Brax's layout), stock XLA flags.
* tuned: the same `env.step`, run the way this machine runs it fastest. Set here, for
  this benchmark only (the library does not depend on any of it):
  - XLA flags `--xla_cpu_use_multi_output_fusion` (a backend extra option): XLA:CPU's
    default fusion duplicates the whole RK4 stage chain into each of the 21 state
    outputs (about 5.5x the arithmetic); multi-output fusion computes each value once;
    and `--xla_cpu_prefer_vector_width=512` (AVX-512).
  - one XLA CPU device per core (`--xla_force_host_platform_device_count`), the batch
    split across them with `shard_map`: XLA:CPU runs a multi-output fusion on one thread.
  - batch axis last (`vmap(..., in_axes=-1, out_axes=-1)`): every state component and
    observation entry is a contiguous row.
  - the batch in chunks of 2,048 envs (`lax.map` over chunks inside the scan over T, so
    all envs still advance in lockstep, as a learner needs): a chunk's working set
    stays in the core's L2 cache.
  - `lax.scan(..., unroll=4)` over T (measured in the ablation; in the compiled program the
    copies of the carried batch drop from 19 per step to 46 per 4 steps).

Also measured: the auto-reset wrapper's cost, where the time goes (rk4_step alone and
the env step at 2, 4 and 8 substeps), an ablation of the tuned configuration, and the
NumPy float64 reference of tests/reference.py for one env (`step_rk4` at the library's
substeps plus the wind, goal, observation and reward in NumPy). Results go to the
`env_throughput` section of benchmarks/RESULTS.md.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
SIZES = (1, 16, 256, 4096, 16384, 65536)
QUICK_SIZES = (1, 256, 16384)
CHUNK = 2048
UNROLL = 4
MOF = "--xla_backend_extra_options=xla_cpu_use_multi_output_fusion"
VEC512 = "--xla_cpu_prefer_vector_width=512"
TARGET_RATE, TARGET_RATIO = 10_000_000, 1000
# Substep counts of the breakdown (a rolled loop each; at 1 XLA drops the loop and fuses differently).
BREAKDOWN_SUBSTEPS = (2, 4, 8)

# name -> (XLA flags, runner options); "devices": None means one per core.
CONFIGS = {
    "default": ((), dict(last=False, devices=1, chunk=0, chunk_outer=False, unroll=1)),
    "tuned": ((MOF, VEC512), dict(last=True, devices=None, chunk=CHUNK, chunk_outer=False, unroll=UNROLL)),
}
# Ablation of the tuned configuration: one change each (label, flags, runner options).
ABLATION = [
    ("tuned", (MOF, VEC512), {}),
    ("scan unroll=1", (MOF, VEC512), dict(unroll=1)),
    ("scan unroll=8", (MOF, VEC512), dict(unroll=8)),
    ("stock XLA flags", (), {}),
    ("without multi-output fusion", (VEC512,), {}),
    ("without 512-bit vectors", (MOF,), {}),
    ("batch axis first (Brax layout)", (MOF, VEC512), dict(last=False)),
    ("no chunks (whole batch per op)", (MOF, VEC512), dict(chunk=0)),
    ("chunks of 1,024", (MOF, VEC512), dict(chunk=1024)),
    ("chunks of 8,192", (MOF, VEC512), dict(chunk=8192)),
    ("chunks updated in place (fori_loop)", (MOF, VEC512), dict(inplace=True)),
    ("chunk loop outside the T loop", (MOF, VEC512), dict(chunk_outer=True)),
    ("one device (one core)", (MOF, VEC512), dict(devices=1)),
]


# ----------------------------------------------------------------------------- worker
def _worker(spec: dict) -> None:
    """Runs inside a subprocess whose XLA_FLAGS the parent set; prints RESULT lines."""
    import jax
    import jax.numpy as jnp
    import numpy as np
    from jax.sharding import Mesh, NamedSharding
    from jax.sharding import PartitionSpec as P

    from quadjax.sim import dynamics, trajectories
    from quadjax.sim.params import make_params
    from quadjax.task.env import EnvConfig, QuadrotorEnv
    from quadjax.task.wrappers import wrap_for_training

    opts = dict(spec["runner"])
    if opts.get("devices") is None:
        opts["devices"] = jax.device_count()
    target_s, repeats = spec["target_s"], spec["repeats"]
    config = EnvConfig(failed_rotors=(1, 2, 3, 4), trajectories=("hover", "circle_xy", "saddle", "random"),
                       wind_range=(0.0, 2.0))

    def emit(**kw):
        print("RESULT " + json.dumps(kw), flush=True)

    def action(env_state):
        # Cheap, per env and per step (the step counter differs after resets); zero mean,
        # so the PWMs wander around hover rather than saturate.
        k = env_state.step + jnp.arange(4, dtype=jnp.int32)
        return 0.02 * ((k % 5) - 2).astype(jnp.float32)

    def build(step_one, batch, n, steps, o):
        """Jitted scan of `steps` vmapped `step_one` calls on `batch` (leading axis n)."""
        last = o["last"]
        devices = o["devices"] if n % o["devices"] == 0 else 1
        local_n = n // devices
        chunk = o["chunk"] if o["chunk"] and local_n > o["chunk"] and local_n % o["chunk"] == 0 else 0
        ax = -1 if last else 0
        vstep = jax.vmap(step_one, in_axes=ax, out_axes=ax)

        def scan(fn, x):
            return jax.lax.scan(lambda c, _: (fn(c), None), x, None, length=steps, unroll=o["unroll"])[0]

        def local(x):
            if not chunk:
                return scan(vstep, x)
            k = local_n // chunk
            if last:  # (..., n) -> (k, ..., chunk)
                split = lambda a: jnp.moveaxis(a.reshape(a.shape[:-1] + (k, chunk)), -2, 0)  # noqa: E731
                merge = lambda a: jnp.moveaxis(a, 0, -2).reshape(a.shape[1:-1] + (local_n,))  # noqa: E731
            else:
                split = lambda a: a.reshape((k, chunk) + a.shape[1:])  # noqa: E731
                merge = lambda a: a.reshape((local_n,) + a.shape[2:])  # noqa: E731
            xs = jax.tree.map(split, x)
            if o["chunk_outer"]:
                xs = jax.lax.map(lambda c: scan(vstep, c), xs)
            elif o.get("inplace"):
                def chunks(xs):
                    def body(i, xs):
                        c = vstep(jax.tree.map(lambda a: jax.lax.dynamic_index_in_dim(a, i, 0, False), xs))
                        return jax.tree.map(lambda a, v: jax.lax.dynamic_update_index_in_dim(a, v, i, 0), xs, c)
                    return jax.lax.fori_loop(0, k, body, xs)
                xs = scan(chunks, xs)
            else:
                xs = scan(lambda c: jax.lax.map(vstep, c), xs)
            return jax.tree.map(merge, xs)

        x = jax.tree.map(lambda a: jnp.moveaxis(a, 0, -1), batch) if last else batch
        if devices > 1:
            mesh = Mesh(np.array(jax.devices()[:devices]), ("d",))
            specs = jax.tree.map(lambda a: P(*([None] * (a.ndim - 1) + ["d"])) if last else P("d"), x)
            x = jax.device_put(x, jax.tree.map(lambda p: NamedSharding(mesh, p), specs))
            fn = jax.jit(jax.shard_map(local, mesh=mesh, in_specs=(specs,), out_specs=specs))
        else:
            fn = jax.jit(local)
        jax.block_until_ready(x)
        t0 = time.perf_counter()
        compiled = fn.lower(x).compile()
        return compiled, x, time.perf_counter() - t0, dict(devices=devices, chunk=chunk)

    def run_best(compiled, x, reps):
        jax.block_until_ready(compiled(x))  # warm-up call (first-run allocations)
        best = math.inf
        for _ in range(reps):
            t0 = time.perf_counter()
            jax.block_until_ready(compiled(x))
            best = min(best, time.perf_counter() - t0)
        return best

    def measure(step_one, batch, n, o, steps=None, target=target_s, reps=repeats):
        """Calibrate T (unless given) so one call takes >= target seconds, then time it."""
        if steps is None:
            probe = max(4, min(256, 4096 // n))
            compiled, x, _, _ = build(step_one, batch, n, probe, o)
            t = run_best(compiled, x, 1)
            steps = max(probe, math.ceil(1.1 * target * probe / t))
        for _ in range(3):  # the probe includes call overhead: grow T until one call reaches the target
            compiled, x, compile_s, info = build(step_one, batch, n, steps, o)
            t = run_best(compiled, x, reps)
            if t >= 0.9 * target:
                break
            steps = math.ceil(steps * 1.1 * target / t)
        return dict(n=n, steps=steps, compile_s=compile_s, run_s=t, rate=n * steps / t, **info)

    def env_stepper(env):
        return lambda s: env.step(s, action(s.pipeline_state))

    def env_batch(env, n):
        return jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), n))

    env = QuadrotorEnv(config)
    for task in spec["tasks"]:
        kind = task["kind"]
        if kind == "table":
            for n in task["sizes"]:
                emit(task="table", **measure(env_stepper(env), env_batch(env, n), n, opts))
        elif kind == "ablation":
            o = {**opts, **task["override"]}
            n = task["n"]
            emit(task="ablation", label=task["label"], **measure(env_stepper(env), env_batch(env, n), n, o))
        elif kind == "wrapper":
            n = task["n"]
            plain = measure(env_stepper(env), env_batch(env, n), n, opts)
            auto = wrap_for_training(env).env  # the AutoResetWrapper that VmapWrapper vmaps
            batch = jax.jit(jax.vmap(auto.reset))(jax.random.split(jax.random.PRNGKey(0), n))
            wrapped = measure(lambda s, auto=auto: auto.step(s, action(s.pipeline_state)), batch, n, opts)
            emit(task="wrapper", plain=plain, wrapped=wrapped)
        elif kind == "breakdown":
            n = task["n"]
            for substeps in BREAKDOWN_SUBSTEPS:
                params = make_params(num_substeps=substeps)
                e = QuadrotorEnv(config, params)
                full = measure(env_stepper(e), env_batch(e, n), n, opts)
                # rk4_step alone, on the same states and per-env inputs, held fixed.
                s0 = env_batch(e, n)
                inputs = (s0.pipeline_state.quad, s0.pipeline_state.pwm * params.w_max,
                          jax.vmap(trajectories.wind_velocity)(s0.info["wind_level"], s0.info["wind_direction"],
                                                               jnp.zeros(n)),
                          s0.info["alive"])

                def rk4_only(c, params=params):
                    quad, w_cmd, wind, alive = c
                    return dynamics.rk4_step(params, quad, w_cmd, wind, alive), w_cmd, wind, alive

                rk4 = measure(rk4_only, inputs, n, opts)
                emit(task="breakdown", substeps=substeps, full=full, rk4=rk4)


# ----------------------------------------------------------------------------- parent
def _spawn(flags: tuple[str, ...], spec: dict, library: str | None = None) -> list[dict]:
    env = dict(os.environ)
    env["XLA_FLAGS"] = " ".join([env.get("XLA_FLAGS", ""), *flags]).strip()
    if spec["runner"].get("devices") is None:
        env["XLA_FLAGS"] += f" --xla_force_host_platform_device_count={os.cpu_count()}"
    env["PYTHONPATH"] = os.pathsep.join(p for p in [library or str(ROOT), env.get("PYTHONPATH", "")] if p)
    out = subprocess.run([sys.executable, __file__, "--worker", json.dumps(spec)], env=env, cwd=ROOT,
                         capture_output=True, text=True)
    results = [json.loads(line[7:]) for line in out.stdout.splitlines() if line.startswith("RESULT ")]
    if out.returncode != 0:
        sys.stderr.write(out.stderr[-4000:])
        raise SystemExit(f"worker failed ({out.returncode}): {spec['tasks']}")
    return results


def numpy_reference_rate(seconds: float) -> float:
    """One env in NumPy float64: tests/reference.py step_rk4 at the library's substeps, plus the
    gust, a circle goal, the observation and the reward, as the env step computes them."""
    import numpy as np

    sys.path.insert(0, str(ROOT / "tests"))
    import reference as ref

    from quadjax.sim.params import make_params

    P = ref.paper_params()
    substeps = make_params().num_substeps
    alive = np.array([0.0, 1.0, 1.0, 1.0])
    x, u = ref.hover(P, alive), np.full(4, 0.5811) * alive
    direction = np.array([0.6, 0.8, 0.0])
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        t = 0.01 * n
        u_new = np.clip(u + 0.15 * 0.02 * ((n + np.arange(4)) % 5 - 2), 0, 1) * alive
        gust = 1.5 * np.sin(0.7 * t) + 1.1 * np.sin(1.2 * t - 1.3) + 0.8 * np.sin(2.3 * t - 2.0)
        wind = max(0.0, 1.0 + 0.25 * gust) * direction
        x = ref.step_rk4(x, u_new * P["w_max"], wind, alive, P, substeps=substeps)
        a = 2 * math.pi / 20 * max(t + 0.01 - 5.0, 0.0)
        goal = np.array([math.sin(a), 1 - math.cos(a), 0.0])
        err = goal - x[0:3]
        obs = np.concatenate([err, ref.rotation(x[3:7]).ravel(), x[7:10], x[10:13], u_new]).astype(np.float32)
        _ = -10 * np.tanh(0.2 * np.linalg.norm(err)) - np.abs(u_new - u).sum() / 10, obs, np.isfinite(x).all()
        u, n = u_new, n + 1
    return n / (time.perf_counter() - t0)


def _extract(ref: str) -> str:
    """The quadjax package at git `ref`, extracted into a temporary directory."""
    d = tempfile.mkdtemp(prefix="quadjax_" + ref.replace("/", "_") + "_")
    archive = subprocess.run(["git", "archive", ref, "quadjax"], cwd=ROOT, capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", d], input=archive, check=True)
    return d


def _fmt_rate(r: float) -> str:
    return f"{r / 1e6:,.2f} M" if r >= 1e6 else f"{r / 1e3:,.1f} k"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="sizes 1, 256, 16,384; 0.25 s timings; no ablation")
    parser.add_argument("--no-write", "--no_write", action="store_true", help="print only, leave RESULTS.md alone")
    parser.add_argument("--baseline", action="append", default=[], metavar="REF",
                        help="also time the library at this git ref at the largest N (repeatable)")
    parser.add_argument("--worker", help=argparse.SUPPRESS)
    parser.add_argument("--ablation-only", "--ablation_only", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        return _worker(json.loads(args.worker))

    sizes = QUICK_SIZES if args.quick else SIZES
    big = sizes[-1]
    target_s, repeats = (0.25, 2) if args.quick else (1.0, 3)
    common = dict(target_s=target_s, repeats=repeats)
    load0 = os.getloadavg()
    t_start = time.perf_counter()
    res: dict = {}
    for name, (flags, runner) in ({} if args.ablation_only else CONFIGS).items():
        tasks = [dict(kind="table", sizes=list(sizes)), dict(kind="wrapper", n=min(big, 16384)),
                 dict(kind="breakdown", n=big)]
        out = _spawn(flags, dict(runner=runner, tasks=tasks, **common))
        res[name] = out
        for r in out:
            if r["task"] == "table":
                print(f"{name:8s} N={r['n']:6d} T={r['steps']:6d} compile {r['compile_s']:5.1f} s "
                      f"run {r['run_s']:5.2f} s {r['rate']:14,.0f} env steps/s", flush=True)
    ablation = []
    if not args.quick:
        for label, flags, override in ABLATION:
            runner = {**CONFIGS["tuned"][1], **override}
            out = _spawn(flags, dict(runner=runner, tasks=[dict(kind="ablation", label=label, n=big, override={})],
                                     **common))
            ablation += out
            print(f"ablation {label:34s} {out[0]['rate']:14,.0f} env steps/s", flush=True)
    baselines = []
    for ref in args.baseline:
        lib = _extract(ref)
        rev = subprocess.run(["git", "rev-parse", "--short", ref], cwd=ROOT, capture_output=True, text=True).stdout
        row = {"ref": ref, "rev": rev.strip()}
        for name, (flags, runner) in CONFIGS.items():
            out = _spawn(flags, dict(runner=runner, tasks=[dict(kind="table", sizes=[big])], **common), library=lib)
            row[name] = out[0]
        baselines.append(row)
        print(f"baseline {ref} ({row['rev']}): default {row['default']['rate']:,.0f}, "
              f"tuned {row['tuned']['rate']:,.0f} env steps/s", flush=True)
    if args.ablation_only:
        return
    np_rate = numpy_reference_rate(2.0 if args.quick else 5.0)
    print(f"NumPy reference, one env: {np_rate:,.0f} steps/s", flush=True)
    load1 = os.getloadavg()
    text = _report(args, sizes, res, ablation, baselines, np_rate, load0, load1, time.perf_counter() - t_start)
    print(text)
    if not args.no_write:
        sys.path.insert(0, str(HERE))
        from _report import write_section

        write_section("env_throughput", text)


def _report(args, sizes, res, ablation, baselines, np_rate, load0, load1, seconds) -> str:
    sys.path.insert(0, str(HERE))
    from _report import machine_description

    from quadjax.sim.params import make_params

    big = sizes[-1]
    table = {name: {r["n"]: r for r in out if r["task"] == "table"} for name, out in res.items()}
    cmd = "python benchmarks/env_throughput.py" + (" --quick" if args.quick else "")
    cmd += "".join(f" --baseline {b}" for b in args.baseline)
    ndev = max(r["devices"] for r in table["tuned"].values())
    lines = [
        "## Environment throughput (`benchmarks/env_throughput.py`)", "",
        f"`{cmd}`", "",
        f"Machine: {machine_description()}. Load average (1 min) {load0[0]:.1f} at the start and "
        f"{load1[0]:.1f} at the end: the machine is shared, so other processes took part of the cores "
        f"during these timings (whole run {seconds / 60:.0f} min).", "",
        "Full `QuadrotorEnv.step`: RK4 dynamics at the default "
        f"{make_params().num_substeps} substeps, observation, reward, goal, gusts, crash checks; any rotor "
        "failed, trajectories hover/circle_xy/saddle/random, wind up to 2 m/s, an action that changes every "
        "step. One jitted `lax.scan` over T steps of the vmapped step, T chosen so one call runs "
        f">= {'0.25' if args.quick else '1'} s; best of {2 if args.quick else 3} calls; compile = lower + "
        "compile of that program.", "",
        "* **default**: `jax.vmap(env.step)` over the leading axis (Brax layout), stock XLA flags.",
        f"* **tuned**: the same step with XLA multi-output fusion and 512-bit vectors, {ndev} XLA CPU "
        "devices (one per core, batch split by `shard_map`), batch axis last, and the batch in chunks of "
        f"{CHUNK:,} envs mapped inside the scan over T (all envs still advance together), the scan "
        f"unrolled {UNROLL}x. Flags are set by this script for its worker processes only; the library "
        "does not depend on them.", "",
        "| N | default T | compile (s) | run (s) | **env steps/s** | tuned T | compile (s) | run (s) | "
        "**env steps/s** |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for n in sizes:
        d, t = table["default"][n], table["tuned"][n]
        lines.append(f"| {n:,} | {d['steps']:,} | {d['compile_s']:.1f} | {d['run_s']:.2f} | {d['rate']:,.0f} | "
                     f"{t['steps']:,} | {t['compile_s']:.1f} | {t['run_s']:.2f} | {t['rate']:,.0f} |")
    best_d, best_t = table["default"][big]["rate"], table["tuned"][big]["rate"]
    lines += [
        "",
        f"- NumPy float64 reference, one env (`tests/reference.py` `step_rk4` at {make_params().num_substeps} "
        f"substeps plus gust, goal, observation and reward in NumPy): **{np_rate:,.0f} steps/s**.",
        f"- Ratio at N = {big:,} over the NumPy single env: default **{best_d / np_rate:,.0f}x**, tuned "
        f"**{best_t / np_rate:,.0f}x** (target {TARGET_RATIO:,}x: "
        f"{'met' if max(best_d, best_t) >= TARGET_RATIO * np_rate else 'not met'}).",
        f"- Target {TARGET_RATE / 1e6:.0f} M env steps/s at N = {big:,}: default {_fmt_rate(best_d)}, tuned "
        f"{_fmt_rate(best_t)}: **{'reached' if best_t >= TARGET_RATE else 'not reached'}**"
        + ("" if best_t >= TARGET_RATE else f" ({best_t / TARGET_RATE:.0%} of it)") + ".",
    ]
    for name in res:
        w = next(r for r in res[name] if r["task"] == "wrapper")
        lines.append(f"- Auto-reset wrapper (`wrap_for_training`, a fresh `reset` drawn for every env at every "
                     f"step and selected where done), {name}, N = {w['plain']['n']:,}: plain step "
                     f"{w['plain']['rate']:,.0f}, wrapped {w['wrapped']['rate']:,.0f} env steps/s: the wrapper "
                     f"costs {w['plain']['rate'] / w['wrapped']['rate']:.1f}x the step "
                     f"({1e9 / w['wrapped']['rate'] - 1e9 / w['plain']['rate']:,.0f} ns more per env step).")
    lines += ["", f"Where the time goes at N = {big:,} (nanoseconds per env step, all cores together; `rk4_step` "
              "alone is vmapped over the same states with the command, wind and rotor mask held):", "",
              "| substeps | default: env step | rk4_step alone | rest of the step | tuned: env step | "
              "rk4_step alone | rest of the step |", "|---|---|---|---|---|---|---|"]
    per = {}
    for name in res:
        rows = sorted((r for r in res[name] if r["task"] == "breakdown"), key=lambda r: r["substeps"])
        per[name] = [(r["substeps"], 1e9 / r["full"]["rate"], 1e9 / r["rk4"]["rate"]) for r in rows]
    for i, (k, _, _) in enumerate(per["default"]):
        cells = []
        for name in res:
            _, full, rk4 = per[name][i]
            cells += [f"{full:.1f}", f"{rk4:.1f}", f"{full - rk4:.1f}"]
        lines.append(f"| {k} | " + " | ".join(cells) + " |")
    lines.append("")
    for name in res:
        ks = [k for k, _, _ in per[name]]
        for col, label in ((1, "env step"), (2, "rk4_step")):
            ys = [row[col] for row in per[name]]
            slope, icpt = _fit(ks, ys)
            lines.append(f"- {name}, {label}: {slope:.1f} ns per substep + {icpt:.1f} ns per step "
                         f"(least squares over {', '.join(map(str, BREAKDOWN_SUBSTEPS))} substeps).")
        default_k = make_params().num_substeps
        _, full, rk4 = next(row for row in per[name] if row[0] == default_k)
        lines.append(f"- {name}: at {default_k} substeps the dynamics are {rk4 / full:.0%} of the env step.")
    if ablation:
        base = next(a for a in ablation if a["label"] == "tuned")["rate"]
        lines += ["", f"Ablation of the tuned configuration at N = {big:,} (one change at a time):", "",
                  "| variant | env steps/s | vs tuned |", "|---|---|---|"]
        for a in ablation:
            lines.append(f"| {a['label']} | {a['rate']:,.0f} | {a['rate'] / base:.2f} |")
    if baselines:
        lines += ["", f"Library versions at N = {big:,} (same script, `--baseline REF` extracts `quadjax/` at "
                  "REF):", "", "| library | default env steps/s | tuned env steps/s |", "|---|---|---|"]
        for b in baselines:
            lines.append(f"| `{b['ref']}` ({b['rev']}) | {b['default']['rate']:,.0f} | {b['tuned']['rate']:,.0f} |")
        lines.append(f"| this checkout | {best_d:,.0f} | {best_t:,.0f} |")
    lines += ["", NOTES]
    return "\n".join(lines)


def _fit(xs, ys):
    n = len(xs)
    mx, my = sum(xs) / n, sum(ys) / n
    slope = sum((x - mx) * (y - my) for x, y in zip(xs, ys, strict=True)) / sum((x - mx) ** 2 for x in xs)
    return slope, my - slope * mx


NOTES = """What was tried (library changes keep the env's results identical: bitwise for the first two,
checked on 64-env rollouts of 130 to 2,100 steps with auto-resets, float32 and x64; the third moves
sin/cos by at most one float32 ulp):

- Env step on scalar components (`dynamics.rk4_components`, `trajectories.goal_components`): the state
  is unpacked and packed once per step instead of around each call, and no (3,) vector is stacked per
  goal branch or gathered from the waypoints. Bitwise identical. Its effect is in the baseline table.
- Finiteness as `|x| < inf`: XLA:CPU's `is-finite` over the 21 components did not vectorise and took
  about a quarter of the non-dynamics time in a profile. Bitwise identical.
- Vectorisable float32 sin/cos for the gusts and circle goals: XLA:CPU lowers `sin`/`cos` to one scalar
  libm call per element, 5 to 7 ns each at these arguments, six per step. Cody-Waite reduction and
  the Cephes polynomials, max error 7.7e-8 (libm 3.3e-8), float64 unchanged.
- XLA multi-output fusion, one device per core, batch axis last, chunks of 2,048: see the ablation.
- Tried and dropped: optimization barriers (XLA:CPU removes them before fusion: no effect); RK4 stages
  in a rolled loop (more fusions, slower); the state as one (21, N) array (slower with multi-output
  fusion); YNNPACK element-wise fusion (one op per kernel, 2.5x slower); hoisting the loops into single
  kernels (`xla_cpu_small_while_loop_byte_threshold`: slower, and far slower with chunks of 16 to 128
  envs). Not used: `--xla_cpu_enable_fast_math` (it changes results).
- Not changed: `reset` (the auto-reset wrapper's cost) is dominated by about 19 threefry hashes per env
  (each a rolled while loop on XLA:CPU) and scalar libm calls (`pow` for the cube root, `sin`/`cos` of
  the wind heading); keeping the random draws identical leaves little to take out. A wrapper that resets
  only finished slots, or from a pool of pre-drawn episodes, would avoid most of it."""


if __name__ == "__main__":
    main()
