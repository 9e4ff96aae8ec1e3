"""quadjax against the trainers a user would pick instead, on the same task and the same check.

    python benchmarks/peers.py --budget-minutes 30            # four trainers, 30 min each, + throughput
    python benchmarks/peers.py --budget-minutes 5 --trainers quadjax,sbx --no-write
    python benchmarks/peers.py --throughput-only              # environment throughput table only
    python benchmarks/peers.py --tiny --budget-minutes 0.2    # plumbing only (tiny nets, 2-seed 1 s check)

The task: the default preset's (`train/paper_hover.toml`) training env, `TrainConfig.task`
(rotor 1 fails while hovering, 10 s episodes, the preset's crash penalty and perturbations),
for every trainer. The check: SPEC section 5 `hover`, evaluated exactly as the trainer's
benchmark does: `quadjax.rollout.evaluation.hover_check` on a `quadjax.inference.Policy` (NumPy),
100 seeds, 40 s, no crash and worst-seed rmse <= 0.1 m. Every peer's actor is copied into a
`Policy` (weights, biases, its observation normaliser; deterministic action tanh(mean)), and
the copy is checked against the library's own deterministic action on a few observations.

Trainers, each in its own process (peak memory = that process's maximum resident set, from
`os.wait4`), each with the same wall-clock budget:

1. quadjax: `quadjax.agents.sac.trainer` with the default preset and one seed (the preset trains two
   side by side, one per core; every peer here trains one): SAC, and a checked policy with
   at most REFINE_MAX_CRASHES crashing seeds refined for up to the preset's `refine.iterations` steps
   (`quadjax.agents.refine`, on the clock), checked every `refine.eval_every` chunks and stopped
   at the first iterate that passes, as the default pipeline stops at its first passing evaluation.
2. Brax SAC: `brax.training.agents.sac.train` on `QuadrotorEnv` with
   `wrap_env_fn=quadjax.task.wrappers.wrap_for_training`; settings in BRAX_SAC below.
3. SBX SAC (Stable-Baselines-Jax) through `quadjax.task.gymnasium_env.QuadrotorGymEnv`.
4. Stable-Baselines3 SAC (PyTorch, CPU) through the same Gymnasium env.
   SB3 and SBX see observations normalised by the fixed `quadjax.task.env.observation_normalization`
   (the one the quadjax trainer uses; a Gymnasium ObservationWrapper), which goes into the
   exported Policy, so the check feeds every policy raw observations. Settings in SB3_SAC.

The clock: from the start of the trainer's process (imports and compilation included) to the
first check that passes, minus the time spent in checks (ours, and Brax's own per-epoch
evaluation), as in benchmarks/train_speed.py. A check runs when at least `--check-every-s`
seconds of training have passed since the last one (after a chunk for quadjax, an epoch for
Brax, a step for SB3/SBX). A trainer stops at its first pass or when its training clock
exceeds the budget. Reported per trainer: time to pass (or 'not within budget' with the best
check), env steps and gradient updates used, steady env steps/s and updates/s, peak memory.

The throughput part times one vehicle's control step (0.01 s) in: the NumPy float64
reference (benchmarks/env_throughput.py), MuJoCo `mj_step` on `quadjax.report.mjcf`'s model
(num_substeps RK4 `mj_step`s per control step, the rigid body only: no motor dynamics, drag
or gyroscopic term), MJX (vmapped `mjx.step`, if it imports), quadjax's jitted vmapped
`QuadrotorEnv.step`, and the Gymnasium interfaces (what SB3/SBX step).
Writes the `peers` section of benchmarks/RESULTS.md unless --no-write.
"""

from __future__ import annotations

import time

T0 = time.perf_counter()

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import os  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
from pathlib import Path  # noqa: E402

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
TRAINERS = ("quadjax", "brax", "sbx", "sb3")
LABELS = {"quadjax": "quadjax trainer (default preset)", "brax": "Brax SAC (`brax.training.agents.sac`)",
          "sbx": "SBX SAC (Gymnasium env)", "sb3": "Stable-Baselines3 SAC (PyTorch CPU, Gymnasium env)"}

# Brax's SAC, set up the way Brax's own SAC configurations look (128 parallel envs, a large
# replay buffer prefilled with 8192 random steps, running observation normalisation, its
# default 256x256 networks), with this task's discount.
BRAX_SAC = dict(num_envs=128, batch_size=256, grad_updates_per_step=16, learning_rate=3e-4, discounting=0.99,
                reward_scaling=1.0, tau=0.005, normalize_observations=True, min_replay_size=8192,
                max_replay_size=1_048_576, hidden_layer_sizes=(256, 256), num_eval_envs=16, epoch_steps=125)
"""`epoch_steps`: vectorised steps per Brax epoch (a check can run after each)."""
# SB3's and SBX's SAC defaults (lr 3e-4, batch 256, tau 0.005, one update per env step, automatic
# entropy, 256x256 networks), with RL Zoo's usual 10,000 random warm-up steps.
SB3_SAC = dict(learning_rate=3e-4, buffer_size=1_000_000, learning_starts=10_000, batch_size=256, tau=0.005,
               gamma=0.99, train_freq=1, gradient_steps=1, net_arch=(256, 256))
REFINE_MAX_CRASHES = 3
"""quadjax refines a checked SAC policy with at most this many crashing check seeds (of 100)."""
TINY = dict(brax=dict(num_envs=4, batch_size=16, grad_updates_per_step=1, min_replay_size=16, max_replay_size=4096,
                      hidden_layer_sizes=(8, 8), num_eval_envs=2, epoch_steps=4),
            sb3=dict(learning_starts=20, batch_size=16, buffer_size=10_000, net_arch=(8, 8)),
            # The trainer tests' tiny sizes (tests/test_train.py): under the test suite the quadjax
            # trainer's programs come from its compilation cache.
            quadjax={"sac.num_envs": 8, "run.chunk_steps": 20, "sac.updates_per_step": 2, "sac.batch_size": 16,
                     "sac.buffer_size": 800, "sac.learning_starts": 10, "sac.actor_hidden": (16, 16),
                     "sac.critic_hidden": (16, 16, 16), "task.episode_length": 30, "refine.iterations": 2,
                     "refine.chunk": 1, "refine.envs": 4, "refine.horizon": 5, "refine.transient_envs": 0})


# ============================================================================ worker side
class _Clock:
    """Training clock: process time since start, minus the time spent checking."""

    def __init__(self, spec: dict):
        self.spec, self.excluded, self.last_check, self.out = spec, 0.0, -math.inf, Path(spec["out"])
        self.history: list[dict] = []

    def train_s(self) -> float:
        return time.perf_counter() - T0 - self.excluded

    def due(self) -> bool:
        return self.train_s() - self.last_check >= self.spec["check_every_s"] or self.over()

    def over(self) -> bool:
        return self.train_s() > self.spec["budget_s"]

    def check(self, policy, env_steps: int, updates: int, reference=None) -> bool:
        """Hover check of `policy` (a quadjax.inference.Policy), excluded from the clock; True to stop."""
        import numpy as np

        from quadjax.rollout.evaluation import hover_check

        train_s = self.train_s()
        t = time.perf_counter()
        if reference is not None:  # the NumPy copy must act as the library's own policy
            obs = np.random.default_rng(0).normal(size=(5, 22)).astype(np.float32)
            obs[:, 18:22] = np.abs(obs[:, 18:22]) % 1
            diff = float(np.max(np.abs(policy(obs) - np.asarray(reference(obs), np.float32))))
            if diff > 1e-4:
                raise AssertionError(f"the NumPy copy of the policy differs from the library's by {diff}")
        result = hover_check(policy, seeds=self.spec["seeds"], duration_s=self.spec["check_duration_s"])
        check_s = time.perf_counter() - t
        self.excluded += check_s
        self.last_check = train_s
        row = dict(train_s=train_s, env_steps=int(env_steps), updates=int(updates), check_s=check_s,
                   **{k: result[k] for k in ("crashes", "rmse_mean", "rmse_worst", "passed")})
        self.history.append(row)
        self._write(dict(kind="check", **row))
        print(f"[{self.spec['trainer']}] {train_s:7.1f} s  steps {env_steps:9d}  updates {updates:8d}  crashes "
              f"{result['crashes']:3d}  rmse worst {result['rmse_worst']:.3f}  (check {check_s:.1f} s)", flush=True)
        return bool(result["passed"]) or self.over()

    def exclude(self, seconds: float) -> None:
        self.excluded += seconds

    def _write(self, row: dict) -> None:
        with self.out.open("a") as f:
            f.write(json.dumps(row) + "\n")

    def finish(self, **kw) -> None:
        import resource

        self._write(dict(kind="final", train_s=self.train_s(), excluded_s=self.excluded,
                         self_maxrss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, **kw))


def _task_config(tiny: bool):
    from quadjax.agents.config import load_preset

    # One seed, one learner, as every peer trains (the preset's second seed on the second core is
    # measured by benchmarks/train_speed.py).
    config = load_preset("paper_hover").replace(**{"run.total_steps": 10**9, "eval.every": 0, "run.tensorboard": False,
                                                   "run.num_seeds": 1, "run.cpu_devices": 1})
    return config.with_overrides(TINY["quadjax"]) if tiny else config


def _policy(weights, biases, obs_mean, obs_std, source: str):
    import numpy as np

    from quadjax.inference import Policy
    from quadjax.sim.params import make_params

    p = make_params("paper")
    return Policy(tuple(np.asarray(w, np.float32) for w in weights), tuple(np.asarray(b, np.float32) for b in biases),
                  np.asarray(obs_mean, np.float32), np.asarray(obs_std, np.float32), 0.15, float(p.w_max),
                  float(p.u_hover), "paper", {"meta_source": source})


def _run_quadjax(spec: dict, clock: _Clock) -> None:
    import jax

    from quadjax.agents.refine import refine_params
    from quadjax.agents.sac.trainer import make_trainer
    from quadjax.inference import Policy
    from quadjax.policy.export import export_policy

    config = _task_config(spec["tiny"])
    refiner_cache: dict = {}
    trainer = make_trainer(config)
    state = trainer.init(jax.random.PRNGKey(config.run.seed))
    jax.block_until_ready(state)
    policy_file, chunks, chunk_s = Path(spec["out"]).with_suffix(".npz"), 0, []  # the last policy checked, kept
    while True:
        t = time.perf_counter()
        state, metrics = trainer.chunk(state)
        jax.block_until_ready(metrics)
        chunk_s.append(time.perf_counter() - t)
        chunks += 1
        if clock.due():
            def export(actor):
                return Policy.load(export_policy(
                    policy_file, actor, trainer.obs_mean, trainer.obs_std, action_scale=0.15,
                    w_max=float(trainer.env.params.w_max), u_hover=float(trainer.env.params.u_hover),
                    preset=config.vehicle.preset))

            steps, updates = chunks * config.run.chunk_steps * config.sac.num_envs, int(state.replicated.updates)
            actor = trainer.policy_params(state)  # what the trainer exports (the actor's moving average)
            if clock.check(export(actor), steps, updates):
                break
            # The default pipeline refines SAC's policy through the simulator (on the clock); a policy
            # that crashes from a few starts is worth it (the refinement's fresh failures repair those).
            # As the pipeline stops at its first passing evaluation, the refinement stops at the first
            # iterate that passes the check, judged every refine.eval_every chunks.
            if config.refine.iterations and clock.history[-1]["crashes"] <= REFINE_MAX_CRASHES:
                refine_params(trainer, actor, config.refine.iterations, config.run.seed, refiner_cache,
                              stop=lambda params, s=steps, u=updates: clock.check(export(params), s, u))
                if clock.history[-1]["passed"] or clock.over():
                    break
    steady = chunk_s[1:] or chunk_s
    per_chunk = sum(steady) / len(steady)
    clock.finish(settings=dict(num_envs=config.sac.num_envs, updates_per_step=config.sac.updates_per_step,
                               batch_size=config.sac.batch_size, actor=list(config.sac.actor_hidden),
                               critic=list(config.sac.critic_hidden)),
                 env_steps_s=config.run.chunk_steps * config.sac.num_envs / per_chunk,
                 updates_s=config.run.chunk_steps * config.sac.updates_per_step / per_chunk)


class _Stop(Exception):
    pass


def _run_brax(spec: dict, clock: _Clock) -> None:
    import functools

    import jax
    import numpy as np
    from brax.training import acting
    from brax.training.acme import running_statistics
    from brax.training.agents.sac import networks as sac_networks
    from brax.training.agents.sac import train as sac

    from quadjax.task.env import QuadrotorEnv
    from quadjax.task.wrappers import wrap_for_training

    s = {**BRAX_SAC, **(TINY["brax"] if spec["tiny"] else {})}
    config = _task_config(spec["tiny"])
    env = QuadrotorEnv(config.task)
    epochs = 10**6
    prefill = -(-s["min_replay_size"] // s["num_envs"]) * s["num_envs"]
    num_timesteps = prefill + epochs * s["epoch_steps"] * s["num_envs"]
    seen: dict = {"epochs": [], "t": time.perf_counter(), "metrics": {}}
    original = acting.Evaluator.run_evaluation

    def run_evaluation(self, policy_params, training_metrics, aggregate_episodes=True):
        # Brax calls this before training and after every epoch with the current (normaliser,
        # policy) params. Its evaluation of the untrained policy is skipped: it is off the clock
        # like the others, and its params compile Brax's evaluator a second time.
        if not training_metrics:
            return {}
        t = time.perf_counter()
        out = original(self, policy_params, training_metrics, aggregate_episodes)
        clock.exclude(time.perf_counter() - t)  # Brax's own evaluation is not training time
        seen["epochs"].append(time.perf_counter() - seen["t"])
        seen["metrics"] = {k: float(v) for k, v in {**training_metrics, **out}.items()
                           if k in ("training/critic_loss", "training/actor_loss", "training/alpha",
                                    "eval/episode_reward")}
        steps = prefill + len(seen["epochs"]) * s["epoch_steps"] * s["num_envs"]
        updates = len(seen["epochs"]) * s["epoch_steps"] * s["grad_updates_per_step"]
        if clock.due():
            normalizer, params = policy_params
            layers = params["params"]
            names = sorted(layers, key=lambda n: int(n.split("_")[-1]))
            weights = [np.asarray(layers[n]["kernel"]) for n in names]
            biases = [np.asarray(layers[n]["bias"]) for n in names]
            weights[-1], biases[-1] = weights[-1][:, :4], biases[-1][:4]  # loc half of (loc, scale)
            policy = _policy(weights, biases, normalizer.mean, normalizer.std, "brax")
            act = jax.jit(make_policy(policy_params, deterministic=True))
            reference = lambda o: act(o, jax.random.PRNGKey(0))[0]  # noqa: E731
            if clock.check(policy, steps, updates, reference):
                raise _Stop
        seen["t"] = time.perf_counter()
        return out

    acting.Evaluator.run_evaluation = run_evaluation
    network_factory = functools.partial(sac_networks.make_sac_networks, hidden_layer_sizes=s["hidden_layer_sizes"])
    # The networks Brax's train builds (with its normaliser), for the reference action of the check.
    nets = network_factory(env.observation_size, env.action_size, preprocess_observations_fn=(
        running_statistics.normalize if s["normalize_observations"] else lambda x, _: x))
    make_policy = sac_networks.make_inference_fn(nets)
    try:
        sac.train(environment=env, num_timesteps=num_timesteps, episode_length=config.task.episode_length,
                  wrap_env_fn=wrap_for_training, num_envs=s["num_envs"], num_eval_envs=s["num_eval_envs"],
                  learning_rate=s["learning_rate"], discounting=s["discounting"], seed=config.run.seed,
                  batch_size=s["batch_size"], num_evals=epochs + 1, normalize_observations=s["normalize_observations"],
                  reward_scaling=s["reward_scaling"], tau=s["tau"], min_replay_size=s["min_replay_size"],
                  max_replay_size=s["max_replay_size"], grad_updates_per_step=s["grad_updates_per_step"],
                  deterministic_eval=True, network_factory=network_factory)
    except _Stop:
        pass
    steady = seen["epochs"][1:] or seen["epochs"]
    per_epoch = sum(steady) / max(len(steady), 1)
    clock.finish(settings={k: (list(v) if isinstance(v, tuple) else v) for k, v in s.items()},
                 env_steps_s=s["epoch_steps"] * s["num_envs"] / per_epoch,
                 updates_s=s["epoch_steps"] * s["grad_updates_per_step"] / per_epoch,
                 brax_metrics=seen["metrics"])


def _run_sb3(spec: dict, clock: _Clock, use_sbx: bool) -> None:
    import gymnasium as gym
    import numpy as np

    from quadjax.task.env import observation_normalization
    from quadjax.task.gymnasium_env import QuadrotorGymEnv

    if use_sbx:
        from sbx import SAC
        from stable_baselines3.common.callbacks import BaseCallback
    else:
        import torch
        from stable_baselines3 import SAC
        from stable_baselines3.common.callbacks import BaseCallback

        torch.set_num_threads(os.cpu_count() or 1)
    s = {**SB3_SAC, **(TINY["sb3"] if spec["tiny"] else {})}
    config = _task_config(spec["tiny"])
    mean, std = (np.asarray(a) for a in observation_normalization())

    class Normalized(gym.ObservationWrapper):
        def observation(self, obs):
            return ((obs - mean) / std).astype(np.float32)

    env = Normalized(QuadrotorGymEnv(config.task))
    env.observation_space = gym.spaces.Box(-np.inf, np.inf, (22,), np.float32)
    kwargs = {k: v for k, v in s.items() if k != "net_arch"}
    model = SAC("MlpPolicy", env, policy_kwargs=dict(net_arch=list(s["net_arch"])), seed=config.run.seed, verbose=0,
                device="cpu", **({} if use_sbx else {}), **kwargs)
    times = {"start": None}

    def export():
        if use_sbx:
            layers = model.policy.actor_state.params["params"]
            n = len(s["net_arch"])
            names = [f"Dense_{i}" for i in range(n + 1)]  # hidden layers, then the mean head
            weights = [np.asarray(layers[k]["kernel"]) for k in names]
            biases = [np.asarray(layers[k]["bias"]) for k in names]
        else:
            linear = [m for m in model.actor.latent_pi if hasattr(m, "weight")] + [model.actor.mu]
            weights = [m.weight.detach().cpu().numpy().T for m in linear]
            biases = [m.bias.detach().cpu().numpy() for m in linear]
        return _policy(weights, biases, mean, std, "sbx" if use_sbx else "sb3")

    class Budget(BaseCallback):
        def _on_step(self) -> bool:
            if times["start"] is None and model.num_timesteps >= s["learning_starts"]:
                times["start"] = (time.perf_counter(), model.num_timesteps, clock.excluded)
            if not clock.due():
                return True
            reference = lambda o: model.predict((o - mean) / std, deterministic=True)[0]  # noqa: E731
            return not clock.check(export(), model.num_timesteps, getattr(model, "_n_updates", 0), reference)

    model.learn(total_timesteps=10**12, callback=Budget())
    rates = {}
    if times["start"] is not None:
        t0, n0, ex0 = times["start"]
        dt = time.perf_counter() - t0 - (clock.excluded - ex0)
        rates = dict(env_steps_s=(model.num_timesteps - n0) / dt, updates_s=(model.num_timesteps - n0) / dt
                     * s["gradient_steps"] / s["train_freq"])
    clock.finish(settings={k: (list(v) if isinstance(v, tuple) else v) for k, v in s.items()}, **rates)


def _worker(spec: dict) -> None:
    clock = _Clock(spec)
    name = spec["trainer"]
    if name == "quadjax":
        _run_quadjax(spec, clock)
    elif name == "brax":
        _run_brax(spec, clock)
    elif name in ("sb3", "sbx"):
        _run_sb3(spec, clock, use_sbx=name == "sbx")
    else:
        raise SystemExit(f"unknown trainer {name!r}")


# ============================================================================ parent side
def _collect(name: str, log_dir: Path, returncode: int, wall_s: float, peak_rss_mb: float | None) -> dict:
    """A trainer's result from its check records in log_dir."""
    out = log_dir / f"{name}.jsonl"
    rows = [json.loads(line) for line in out.read_text().splitlines()] if out.exists() else []
    checks = [r for r in rows if r["kind"] == "check"]
    final = next((r for r in rows if r["kind"] == "final"), {})
    result = dict(trainer=name, returncode=returncode, wall_s=wall_s, checks=checks, final=final,
                  peak_rss_mb=peak_rss_mb if peak_rss_mb is not None else final.get("self_maxrss_mb", 0.0),
                  log=str(log_dir / f"{name}.log"))
    result["passed"] = next((c for c in checks if c["passed"]), None)
    result["best"] = min(checks, key=lambda c: (c["crashes"], c["rmse_worst"])) if checks else None
    return result


def run_trainer(name: str, budget_s: float, check_every_s: float, seeds: int, check_duration_s: float, tiny: bool,
                log_dir: Path) -> dict:
    """Run one trainer in its own process; its checks, final figures and peak memory."""
    out = log_dir / f"{name}.jsonl"
    out.unlink(missing_ok=True)
    spec = dict(trainer=name, budget_s=budget_s, check_every_s=check_every_s, seeds=seeds,
                check_duration_s=check_duration_s, tiny=tiny, out=str(out))
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in [str(ROOT), env.get("PYTHONPATH", "")] if p)
    env.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
    t = time.perf_counter()
    with open(log_dir / f"{name}.log", "w") as log:
        proc = subprocess.Popen([sys.executable, __file__, "--worker", json.dumps(spec)], env=env, cwd=ROOT,
                                stdout=log, stderr=subprocess.STDOUT)
        deadline = t + 3 * budget_s + 600  # checks are off the clock; this only guards against a hang
        while True:
            pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
            if pid:
                break
            if time.perf_counter() > deadline:
                proc.kill()
            time.sleep(0.2)
    proc.returncode = os.waitstatus_to_exitcode(status)
    result = _collect(name, log_dir, proc.returncode, time.perf_counter() - t, usage.ru_maxrss / 1024)
    if proc.returncode != 0:
        tail = (log_dir / f"{name}.log").read_text()[-3000:]
        print(f"[{name}] exited with {proc.returncode}; log tail:\n{tail}", file=sys.stderr)
    return result


def throughput(sizes: tuple[int, ...], seconds: float, mjx: bool = True, scan_steps: int = 20_000) -> dict:
    """Control steps per second of one vehicle model in each simulator (see the module docstring).

    `scan_steps`: control steps of all vehicles together in one call of quadjax's jitted scan
    (at least 4 per vehicle), long enough that the call's dispatch does not count."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    sys.path.insert(0, str(HERE))
    import env_throughput

    from quadjax.sim.params import make_params
    from quadjax.task.env import EnvConfig, QuadrotorEnv
    from quadjax.task.gymnasium_env import QuadrotorGymEnv, QuadrotorVectorEnv

    res: dict = {"numpy": env_throughput.numpy_reference_rate(seconds)}
    params = make_params()
    substeps = params.num_substeps

    def timed(fn, unit: int) -> float:
        fn()  # warm-up / compile
        n, t = 0, time.perf_counter()
        while time.perf_counter() - t < seconds:
            fn()
            n += unit
        return n / (time.perf_counter() - t)

    # MuJoCo, one model, a Python loop of mj_step (num_substeps per control step).
    import mujoco

    from quadjax.report import mjcf

    model = mjcf.load_model()
    data = mujoco.MjData(model)
    hover = float(params.mass * params.gravity / 3)
    ctrl = np.array([0.0, hover, hover, hover])

    def mj_control_step():
        data.ctrl[:] = ctrl
        for _ in range(substeps):
            mujoco.mj_step(model, data)
    res["mujoco"] = timed(mj_control_step, 1)

    # MJX in its own process: an XLA abort while compiling it must not take this one down.
    res["mjx"] = {}
    if not mjx:
        res["mjx_error"] = "skipped (--no-mjx)"
    else:
        out = subprocess.run([sys.executable, __file__, "--mjx-worker", json.dumps([list(sizes), seconds])],
                             cwd=ROOT, capture_output=True, text=True, timeout=900)
        line = next((x for x in reversed(out.stdout.splitlines()) if x.startswith("MJX ")), None)
        got = json.loads(line[4:]) if line else {}
        res["mjx"] = {int(k): v for k, v in got.get("rates", {}).items()}
        if "error" in got:
            res["mjx_error"] = got["error"]
        elif out.returncode != 0:
            err = [x for x in out.stderr.splitlines() if "Check failed" in x or "Error" in x][-1:] or ["no output"]
            res["mjx_error"] = f"the MJX process exited with {out.returncode}: {err[0][-200:]}"

    # quadjax: jitted scan of the vmapped full env step (the library as users get it).
    env = QuadrotorEnv(EnvConfig())
    res["quadjax"] = {}
    for n in sizes:
        steps = max(4, scan_steps // n)
        s0 = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), n))
        a = jnp.zeros((n, 4))

        @jax.jit
        def run(s, steps=steps, a=a):
            return jax.lax.scan(lambda s, _: (jax.vmap(env.step)(s, a), None), s, None, length=steps)[0]

        state = {"s": s0}

        def call(run=run, state=state):
            state["s"] = jax.block_until_ready(run(state["s"]))
        res["quadjax"][n] = timed(call, n * steps)

    # The Gymnasium interfaces, one call per control step from Python.
    genv = QuadrotorGymEnv()
    genv.reset(seed=0)
    zero = np.zeros(4, np.float32)

    def gym_step():
        *_, term, trunc, _ = genv.step(zero)
        if term or trunc:
            genv.reset()
    res["gym"] = timed(gym_step, 1)
    res["gym_vector"] = {}
    for n in sizes:
        venv = QuadrotorVectorEnv(n)
        venv.reset(seed=0)
        zeros = np.zeros((n, 4), np.float32)
        res["gym_vector"][n] = timed(lambda venv=venv, zeros=zeros: venv.step(zeros), n)
    return res


def _mjx_worker(sizes: list[int], seconds: float) -> None:
    """MJX rates (vmapped `mjx.step`, num_substeps per control step, T control steps per jitted scan)."""
    import jax
    import jax.numpy as jnp

    from quadjax.report import mjcf
    from quadjax.sim.params import make_params

    params, rates = make_params(), {}
    try:
        from mujoco import mjx

        model = mjcf.load_model()
        mx = mjx.put_model(model)
        hover = float(params.mass * params.gravity / 3)
        ctrl = jnp.asarray([0.0, hover, hover, hover], jnp.float32)
        for n in sizes:
            d = jax.vmap(lambda _: mjx.make_data(mx))(jnp.arange(n))
            d = d.replace(ctrl=jnp.tile(ctrl, (n, 1)))
            steps = max(1, 2000 // n)
            substep = jax.vmap(mjx.step, (None, 0))

            @jax.jit
            def run(d, steps=steps, substep=substep):
                def body(d, _):
                    return jax.lax.fori_loop(0, params.num_substeps, lambda i, d: substep(mx, d), d), None
                return jax.lax.scan(body, d, None, length=steps)[0]

            d = jax.block_until_ready(run(d))
            count, t = 0, time.perf_counter()
            while time.perf_counter() - t < seconds:
                d = jax.block_until_ready(run(d))
                count += n * steps
            rates[n] = count / (time.perf_counter() - t)
            print("MJX " + json.dumps(dict(rates=rates)), flush=True)
    except Exception as err:  # noqa: BLE001 (MJX is optional: report why it did not run)
        print("MJX " + json.dumps(dict(rates=rates, error=f"{type(err).__name__}: {str(err)[:200]}")), flush=True)


def _fmt(x: float | None, digits: int = 0) -> str:
    if x is None:
        return "—"
    return f"{x:,.{digits}f}"


def _single_vehicle_note(tp: dict, n1: int) -> str:
    """Where MuJoCo stands against quadjax for one vehicle stepped one call at a time."""
    scan, gym_rate, mj = tp["quadjax"][n1], tp["gym"], tp["mujoco"]
    text = (f"- One vehicle: MuJoCo `mj_step` runs {mj / scan:.2f}x quadjax's N = {n1} jitted scan and "
            f"{mj / gym_rate:.1f}x the Gymnasium env's Python-driven step.")
    if mj > min(scan, gym_rate):
        text += (" Where MuJoCo is ahead it is a C step of the rigid body alone (no motor dynamics, drag, "
                 "gyroscopic term, wind, observation or reward), against a JAX dispatch per call from Python; "
                 "quadjax's advantage is the batch.")
    return text


def _report(args, results: list[dict], tp: dict | None, load0, load1, seconds: float) -> str:
    sys.path.insert(0, str(HERE))
    from _report import machine_description

    cmd = "python benchmarks/peers.py " + " ".join(sys.argv[1:])
    lines = ["## quadjax against peer trainers (`benchmarks/peers.py`)", "", f"`{cmd.strip()}`", "",
             f"Machine: {machine_description()}. Load average (1 min) {load0[0]:.1f} at the start and {load1[0]:.1f} "
             f"at the end (other jobs share this machine); whole run {seconds / 60:.1f} min.", ""]
    if args.tiny:
        lines += ["**Plumbing run (`--tiny`): tiny networks and batches, a 2-seed short check. These figures "
                  "say nothing about the trainers; they show the script runs end to end.**", ""]
    if results:
        q = next((r for r in results if r["trainer"] == "quadjax"), None)
        q_pass = q["passed"]["train_s"] if q and q["passed"] else None
        q_rates = (q or {}).get("final", {})
        lines += [f"Budget {args.budget_minutes:g} min of training clock per trainer; hover check (SPEC 5 `hover`, "
                  f"{args.seeds} seeds, {args.check_duration_s:g} s, no crash and worst rmse <= 0.1 m, through "
                  f"`quadjax.inference.Policy`) whenever {args.check_every_s:g} s of training had passed since the "
                  "last; check time excluded from the clock (and Brax's own per-epoch evaluation).", "",
                  "| trainer | time to pass (s) | vs quadjax | env steps | gradient updates | env steps/s | "
                  "updates/s | peak memory (MiB) | best check (crashes, worst rmse m) |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for r in results:
            last = r["passed"] or (r["checks"][-1] if r["checks"] else None)
            best = r["best"]
            f = r["final"]
            if r["returncode"] != 0:
                time_cell = f"**failed** (exit {r['returncode']}, see its log)"
            elif r["passed"]:
                time_cell = f"**{r['passed']['train_s']:,.0f}**"
            else:
                time_cell = f"not within {args.budget_minutes:g} min"
            ratio = "1" if r["trainer"] == "quadjax" and q_pass else (
                f"{r['passed']['train_s'] / q_pass:.1f}x slower" if r["passed"] and q_pass else "—")
            rate_ratio = ""
            if r["trainer"] != "quadjax" and f.get("updates_s") and q_rates.get("updates_s"):
                rate_ratio = f" ({q_rates['updates_s'] / f['updates_s']:.1f}x fewer than quadjax)"
            lines.append(
                f"| {LABELS[r['trainer']]} | {time_cell} | {ratio} | {_fmt(last and last['env_steps'])} | "
                f"{_fmt(last and last['updates'])} | {_fmt(f.get('env_steps_s'))} | {_fmt(f.get('updates_s'))}"
                f"{rate_ratio} | {r['peak_rss_mb']:,.0f} | "
                + (f"{best['crashes']}, {best['rmse_worst']:.3f}" if best else "no check ran") + " |")
        lines += ["", "env steps and updates: at the passing check, or at the last check. env steps/s and updates/s: "
                  "steady training rates (quadjax: after the first chunk; Brax: after the first epoch; SB3/SBX: "
                  "after the random warm-up), checks excluded."]
        peers = [r for r in results if r["trainer"] != "quadjax"]
        passed_peers = [r for r in peers if r["passed"]]
        if q_pass and peers:
            fastest = min(passed_peers, key=lambda r: r["passed"]["train_s"]) if passed_peers else None
            sb3 = next((r for r in peers if r["trainer"] == "sb3"), None)
            verdict = []
            if fastest:
                ratio = fastest["passed"]["train_s"] / q_pass
                verdict.append(f"fastest peer ({fastest['trainer']}) took {ratio:.1f}x quadjax's time (target 5x: "
                               f"{'reached' if ratio >= 5 else 'not reached'})")
            else:
                verdict.append(f"no peer passed within {args.budget_minutes:g} min, so each is at least "
                               f"{args.budget_minutes * 60 / q_pass:.1f}x slower than quadjax (target 5x: "
                               f"{'reached' if args.budget_minutes * 60 / q_pass >= 5 else 'undetermined'})")
            if sb3:
                bound = sb3["passed"]["train_s"] / q_pass if sb3["passed"] else args.budget_minutes * 60 / q_pass
                verdict.append(f"SB3 {'took' if sb3['passed'] else 'at least'} {bound:.1f}x (target 50x: "
                               f"{'reached' if bound >= 50 else ('not reached' if sb3['passed'] else 'undetermined')})")
            lines += ["", "Targets: " + "; ".join(verdict) + "."]
        elif not q_pass and results:
            lines += ["", f"quadjax did not pass within {args.budget_minutes:g} min, so the time ratios of the target "
                      "(5x the fastest peer, 50x SB3) cannot be measured in this run."]
        lines += ["", "Settings: quadjax: the default preset (`train/paper_hover.toml`, see `TrainConfig`) with one "
                  "seed. "
                  f"Brax SAC: {BRAX_SAC} (Brax's running observation normaliser, `wrap_for_training`). SB3 and SBX "
                  f"SAC: {SB3_SAC}, observations normalised by quadjax's fixed `observation_normalization`, one "
                  "`QuadrotorGymEnv` (Gymnasium). Every trainer learns on the default preset's training env "
                  "(`TrainConfig.task`)."]
    if tp:
        lines += ["", "### Environment throughput, one vehicle (control steps of 0.01 s per second)", "",
                  "| simulator | " + " | ".join(f"N = {n:,}" for n in args.sizes) + " |",
                  "|---|" + "---|" * len(args.sizes) + ""]
        rest = len(args.sizes) - 1

        def row(label, single=None, batch=None):
            cells = [_fmt(single if single is not None else (batch or {}).get(args.sizes[0]))]
            cells += [_fmt((batch or {}).get(n)) for n in args.sizes[1:]]
            return f"| {label} | " + " | ".join(cells) + " |"
        lines.append(row("NumPy float64 reference (tests/reference.py, one env, Python loop)", tp["numpy"])
                     .replace(" | — " * rest + " |", " |" + " — |" * rest))
        substeps = tp.get("substeps", 2)
        lines.append(row(f"MuJoCo `mj_step` (quadjax/report/mjcf.py model, {substeps} RK4 substeps, Python loop)",
                         tp["mujoco"]))
        lines.append(row("MJX (`jax.vmap(mjx.step)` in a jitted scan)", batch=tp["mjx"]) if tp["mjx"] else
                     f"| MJX | did not run: {tp.get('mjx_error', '')} |" + " |" * rest)
        if tp["mjx"] and tp.get("mjx_error"):
            lines.append(f"| (MJX, the sizes left blank) | did not run: {tp['mjx_error']} |" + " |" * rest)
        lines.append(row("quadjax `QuadrotorEnv.step` (jitted scan of the vmapped step, default flags)",
                         batch=tp["quadjax"]))
        lines.append(row("quadjax `QuadrotorGymEnv.step` (Gymnasium, one Python call per step)", tp["gym"]))
        lines.append(row("quadjax `QuadrotorVectorEnv.step` (Gymnasium vector env, one Python call per batch step)",
                         batch=tp["gym_vector"]))
        big = args.sizes[-1]
        lines += ["", f"- quadjax at N = {big:,} over the NumPy reference: {tp['quadjax'][big] / tp['numpy']:,.0f}x; "
                  f"over MuJoCo `mj_step` (one model): {tp['quadjax'][big] / tp['mujoco']:,.0f}x"
                  + (f"; over MJX at the same N: {tp['quadjax'][big] / tp['mjx'][big]:,.1f}x"
                     if big in tp["mjx"] else "")
                  + ".",
                  _single_vehicle_note(tp, args.sizes[0]),
                  f"- Each figure: best effort over about {args.throughput_seconds:g} s of calls after a warm-up call "
                  "(compile excluded)."]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--budget-minutes", "--budget_minutes", type=float, default=30.0,
                        help="training clock per trainer")
    parser.add_argument("--trainers", default=",".join(TRAINERS), help=f"comma-separated subset of {TRAINERS}")
    parser.add_argument("--check-every-s", "--check_every_s", type=float, default=None,
                        help="training seconds between hover checks (default: budget / 15, at least 30 s; "
                             "--tiny: budget / 2)")
    parser.add_argument("--seeds", type=int, default=100, help="hover check seeds")
    parser.add_argument("--check-duration-s", "--check_duration_s", type=float, default=40.0,
                        help="hover check duration")
    parser.add_argument("--tiny", action="store_true", help="plumbing: tiny nets/batches, 2-seed 1 s checks")
    parser.add_argument("--throughput-only", "--throughput_only", action="store_true")
    parser.add_argument("--no-throughput", "--no_throughput", action="store_true")
    parser.add_argument("--sizes", default="1,4096", help="batch sizes of the throughput table")
    parser.add_argument("--throughput-seconds", "--throughput_seconds", type=float, default=1.0)
    parser.add_argument("--no-mjx", "--no_mjx", action="store_true", help="leave MJX out of the throughput table")
    parser.add_argument("--log-dir", "--log_dir", default=None,
                        help="per-trainer logs, check records and quadjax's last checked policy (default: a temp dir)")
    parser.add_argument("--reuse-logs", "--reuse_logs", action="store_true",
                        help="report the trainers from the records in --log-dir instead of running them")
    parser.add_argument("--no-write", "--no_write", action="store_true", help="print only; leave RESULTS.md alone")
    parser.add_argument("--json", default=None, help="also write the raw results to this file")
    parser.add_argument("--worker", help=argparse.SUPPRESS)
    parser.add_argument("--mjx-worker", "--mjx_worker", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        return _worker(json.loads(args.worker))
    if args.mjx_worker:
        return _mjx_worker(*json.loads(args.mjx_worker))
    if args.tiny:
        args.seeds, args.check_duration_s = min(args.seeds, 2), min(args.check_duration_s, 1.0)
    if args.check_every_s is None:
        # --tiny: one check mid-budget and one at its end (each check is off the clock, so checking
        # after every tiny chunk would stretch the run without end).
        args.check_every_s = args.budget_minutes * 30 if args.tiny else max(30.0, args.budget_minutes * 60 / 15)
    args.sizes = tuple(int(n) for n in args.sizes.split(","))
    names = [] if args.throughput_only else [n.strip() for n in args.trainers.split(",") if n.strip()]
    for n in names:
        if n not in TRAINERS:
            parser.error(f"unknown trainer {n!r}; choose from {TRAINERS}")
    log_dir = Path(args.log_dir or tempfile.mkdtemp(prefix="quadjax_peers_"))
    log_dir.mkdir(parents=True, exist_ok=True)
    load0, t_start = os.getloadavg(), time.perf_counter()
    results = []
    for name in names if args.reuse_logs else []:
        results.append(_collect(name, log_dir, 0, 0.0, None))
    for name in [] if args.reuse_logs else names:
        print(f"== {name}: budget {args.budget_minutes:g} min (logs in {log_dir})", flush=True)
        r = run_trainer(name, args.budget_minutes * 60, args.check_every_s, args.seeds, args.check_duration_s,
                        args.tiny, log_dir)
        results.append(r)
        p = r["passed"]
        print(f"== {name}: " + (f"passed at {p['train_s']:.0f} s" if p else "did not pass")
              + f", peak {r['peak_rss_mb']:.0f} MiB, exit {r['returncode']}", flush=True)
    tp = None
    if not args.no_throughput:
        tp = throughput(args.sizes, args.throughput_seconds, mjx=not args.no_mjx)
        from quadjax.sim.params import make_params

        tp["substeps"] = make_params().num_substeps
        print(json.dumps(tp, indent=1, default=str), flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(dict(results=results, throughput=tp), indent=1, default=str))
    text = _report(args, results, tp, load0, os.getloadavg(), time.perf_counter() - t_start)
    print(text)
    if not args.no_write:
        sys.path.insert(0, str(HERE))
        from _report import write_section

        write_section("peers", text)
    if any(r["returncode"] != 0 for r in results):
        raise SystemExit(1)


if __name__ == "__main__":
    main()
