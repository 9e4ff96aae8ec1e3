"""Training configuration, split by concern into nested frozen dataclasses, and named
presets stored as nested TOML files in the repository's `train/` folder.

`TrainConfig` holds one config per concern: `run` (`RunConfig`: name, seed, schedule,
checkpoints, logging), `task` (`quadjax.task.env.EnvConfig` itself: failures, goals, wind,
start distribution, reward constants), `vehicle` (`VehicleConfig`: parameter preset and its
randomisation), `sac` (`SACConfig`), `refine` (`RefineConfig`: refinement through the
simulator after SAC; `iterations = 0` is none) and `eval` (`EvalConfig`: the evaluations
between chunks). Each validates its own fields (`validate()` raises ValueError naming the
field by its dotted path, `sac.num_envs`); `TrainConfig.validate()` runs them all and the
checks across concerns.

`load_preset(name)` returns a `TrainConfig`; `config.replace(**{"sac.num_envs": 512})` (or
`config.with_overrides({...})`) overrides fields by dotted path; derived values are
properties, never written back. `save`/`load` write and read a run's nested `config.json`;
`load` and `from_dict` also read the flat config.json of runs made before the split
(`LEGACY_FIELDS` maps each old flat name to its dotted path) and the names of fields renamed
since (`RENAMED_FIELDS`).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import tomllib
from collections.abc import Callable, Mapping
from importlib import resources
from pathlib import Path
from typing import Any, Literal, get_args

from quadjax.sim import randomization
from quadjax.sim.params import PRESETS as PARAM_PRESETS
from quadjax.sim.trajectories import TRAJECTORY_NAMES
from quadjax.task.env import EnvConfig

__all__ = ["TrainConfig", "RunConfig", "VehicleConfig", "SACConfig", "RefineConfig", "EvalConfig",
           "TRAIN_TASK", "LEGACY_FIELDS", "RENAMED_FIELDS", "flat_to_dotted", "load_preset", "list_presets",
           "preset_dir", "DEFAULT_PRESET"]

DEFAULT_PRESET = "paper_hover"
PopulationSplit = Literal["envs", "members"]
"""How a population uses several devices (run.population_split)."""
POPULATION_SPLITS = get_args(PopulationSplit)


class _Check:
    """`need(cond, field, rule)` raising ValueError("PREFIX.field rule, got VALUE")."""

    def __init__(self, config: Any, prefix: str) -> None:
        self.config, self.prefix = config, prefix

    def __call__(self, cond: bool, field: str, rule: str) -> None:
        if not cond:
            raise ValueError(f"{self.prefix}.{field} {rule}, got {getattr(self.config, field)!r}")

    def ints(self, fields: tuple[str, ...], low: int) -> None:
        for f in fields:
            v = getattr(self.config, f)
            self(isinstance(v, int) and not isinstance(v, bool) and v >= low, f, f"must be an integer >= {low}")

    def positive(self, fields: tuple[str, ...]) -> None:
        for f in fields:
            v = getattr(self.config, f)
            self(_is_number(v) and math.isfinite(v) and v > 0, f, "must be finite and > 0")


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """The run: its name and seed, where it writes, its length in vectorised env steps (one
    step of every parallel env), and what it keeps."""

    name: str = "paper_hover"
    """Preset or run name (used in the run directory name)."""
    seed: int = 0
    """Seed of every random draw; the same seed and config give the same run on CPU."""
    run_root: str = "runs"
    """Folder under which each run gets its own directory."""
    init_from: str | None = None
    """Warm start: a checkpoint or networks file, or a run directory (its best evaluation's
    networks, best_networks.msgpack: one learner, also of a population), whose networks and
    entropy temperature start this run (optimisers, buffer and envs start fresh); None: random init."""
    total_steps: int = 27_000
    """Vectorised env steps in the run (env transitions = this * sac.num_envs), rounded up to
    whole chunks of chunk_steps."""
    chunk_steps: int = 250
    """Vectorised env steps per jitted chunk; host code runs between chunks."""
    checkpoint_every: int = 4
    """Chunks between checkpoints (the last chunk always checkpoints)."""
    tensorboard: bool = True
    """Also write TensorBoard event files."""
    policy_snapshots: bool = True
    """Besides policy.npz (the latest), keep policies/STEPS.npz at every checkpoint."""
    num_seeds: int = 1
    """Seeds trained together in one program (a population, vmapped): member i is seeded with
    seed + i, and every evaluation keeps the best member's policy (fewest crashes, then lowest
    worst-seed rmse). Every member costs a full run's compute; on hardware with room to
    spare (a GPU) they run side by side in the same program (not measured here yet). The default
    preset trains 2, one per CPU device (population_split "members", cpu_devices 2)."""
    population_split: PopulationSplit = "envs"
    """How a population uses several devices: "envs" shares every member's envs, replay buffer and
    batch out between the devices (data parallel, as a single run does); "members" gives each
    device whole members (num_seeds a multiple of the devices) that train with no communication,
    each computing what its seed alone on one device would, to float32 rounding (so over a long
    run their courses can part): on a 2-core CPU, `--run.num-seeds 2 --run.cpu-devices 2
    --run.population-split members` (the default preset's) trains two seeds side by side, one core each."""
    cpu_devices: int = 1
    """XLA CPU devices the command splits the machine into (`jax_num_cpu_devices`), for the
    trainer's data parallelism: the envs, replay buffer and batch are shared out between them
    and the gradients averaged (sac.num_envs and sac.batch_size must divide evenly). Only the
    CPU is split (a GPU run ignores it); set by `python -m quadjax.train` before JAX starts,
    and kept in config.json so that `--resume` splits it the same way. With a population split
    by members, each device trains whole members instead. Measured on a 2-core CPU:
    benchmarks/RESULTS.md, train_speed (two members) and train_speed_two_devices (one seed)."""

    @property
    def num_chunks(self) -> int:
        """Jitted chunks in the run (total_steps rounded up to whole chunks)."""
        return math.ceil(self.total_steps / self.chunk_steps)

    def validate(self) -> RunConfig:
        """Check these fields; returns self."""
        need = _Check(self, "run")
        need(isinstance(self.name, str) and bool(self.name), "name", "must be a non-empty string")
        need(isinstance(self.seed, int) and not isinstance(self.seed, bool), "seed", "must be an integer")
        need(self.init_from is None or isinstance(self.init_from, str), "init_from", "must be a path or None")
        need.ints(("total_steps", "chunk_steps", "checkpoint_every"), 1)
        need.ints(("num_seeds", "cpu_devices"), 1)
        need(self.population_split in POPULATION_SPLITS, "population_split", f"must be one of {POPULATION_SPLITS}")
        need(self.num_seeds == 1 or self.init_from is None, "init_from",
             "cannot warm-start a population (run.num_seeds > 1): train one seed from it "
             "(--run.num-seeds 1; the default preset trains two)")
        for f in ("tensorboard", "policy_snapshots"):
            need(isinstance(getattr(self, f), bool), f, "must be true or false")
        return self


TRAIN_TASK = EnvConfig(tilt_deg=(0.0, 8.0))
"""The training task's defaults: `EnvConfig`'s, with initial tilts up to 8 deg (wider than the
evaluation seeds' 1.25-5, for robustness)."""


@dataclasses.dataclass(frozen=True)
class VehicleConfig:
    """The vehicle: its parameter preset, and whether and how every episode draws it afresh."""

    preset: str = "paper"
    """Vehicle parameter preset (SPEC section 2): "paper" or "paper_strict"."""
    randomize: bool = False
    """Draw the vehicle of every training episode from `quadjax.sim.randomization.randomize_params`
    (mass, inertia, kT, kQ x U(0.8, 1.2), motor tau x U(0.7, 1.3), k_yaw x U(0.5, 2));
    the evaluations between chunks draw it the same way."""
    corner_fraction: float = 0.0
    """With `randomize`: the share of vehicles drawn at a corner of the randomisation
    box instead (`randomize_params`' corner_fraction), to train on the corners scenario's vehicles."""
    corner_high: tuple[float, ...] = ()
    """With `corner_fraction`: for a corner vehicle, the probability that each factor sits at
    the high end of its range, in `randomization.PARAM_SCALE_RANGES` order (mass, inertia,
    k_thrust, k_torque, motor_tau, k_yaw); () is 1/2 for each."""
    corner_spread: float = 0.0
    """With `corner_fraction`: a corner vehicle's factors lie uniformly within this share of
    their range from their end (`randomize_params`' corner_spread; 0: exactly at the corner; at most
    0.5, where the bands of the two ends meet)."""
    focus: tuple[str, ...] = ()
    """With `randomize`: vehicles to draw on purpose, as the scenario report labels them
    (`randomization.parse_vehicle_label`, e.g. "mass0.8_inertia1.2_kT0.8_kQ1.2_tau0.7_kyaw0.5"),
    each as likely, for a share `focus_fraction` of the vehicles: the corners a policy still fails."""
    focus_fraction: float = 0.0
    """With `focus`: the share of vehicles drawn from it instead (`randomize_params`' focus_fraction)."""

    def randomizer(self) -> Callable[[Any, Any], Any] | None:
        """The vehicle randomiser (`QuadrotorEnv(randomize_params=...)`), or None without `randomize`."""
        if not self.randomize:
            return None
        focus = None
        if self.focus:
            rows = [randomization.parse_vehicle_label(label) for label in self.focus]
            focus = tuple(tuple(row[name] for name in randomization.PARAM_SCALE_RANGES) for row in rows)
        return functools.partial(randomization.randomize_params, corner_fraction=self.corner_fraction,
                                 corner_high=dict(zip(randomization.PARAM_SCALE_RANGES, self.corner_high)),
                                 corner_spread=self.corner_spread, focus=focus,
                                 focus_fraction=self.focus_fraction)

    def validate(self) -> VehicleConfig:
        """Check these fields; returns self."""
        need = _Check(self, "vehicle")
        need(self.preset in PARAM_PRESETS, "preset", f"must be one of {sorted(PARAM_PRESETS)}")
        need(isinstance(self.randomize, bool), "randomize", "must be true or false")
        need(0.0 <= self.corner_fraction <= 1.0, "corner_fraction", "must be in [0, 1]")
        need(len(self.corner_high) in (0, len(randomization.PARAM_SCALE_RANGES))
             and all(0.0 <= p <= 1.0 for p in self.corner_high), "corner_high",
             f"must be empty or {len(randomization.PARAM_SCALE_RANGES)} probabilities in [0, 1] "
             f"(one per field of {', '.join(randomization.PARAM_SCALE_RANGES)})")
        need(self.randomize or self.corner_fraction == 0.0, "corner_fraction", "needs vehicle.randomize = true")
        need(self.corner_fraction > 0.0 or not self.corner_high, "corner_high",
             "has no effect with vehicle.corner_fraction = 0")
        need(0.0 <= self.corner_spread <= 0.5, "corner_spread",
             "must be in [0, 0.5] (above, the bands at the two ends of a range overlap)")
        need(self.corner_fraction > 0.0 or self.corner_spread == 0.0, "corner_spread",
             "has no effect with vehicle.corner_fraction = 0")
        need(0.0 <= self.focus_fraction <= 1.0, "focus_fraction", "must be in [0, 1]")
        need(self.randomize or self.focus_fraction == 0.0, "focus_fraction", "needs vehicle.randomize = true")
        need(self.focus_fraction == 0.0 or bool(self.focus), "focus_fraction",
             "draws from vehicle.focus, which is empty")
        need(self.focus_fraction > 0.0 or not self.focus, "focus", "has no effect with vehicle.focus_fraction = 0")
        for label in self.focus:
            try:
                randomization.parse_vehicle_label(label)
            except ValueError as err:
                need(False, "focus", f"has a label it cannot read ({err})")
        return self


@dataclasses.dataclass(frozen=True)
class SACConfig:
    """Soft actor-critic: parallel envs, replay, networks, optimisers and the entropy temperature."""

    num_envs: int = 256
    """Parallel environments stepped together."""
    updates_per_step: int = 16
    """Gradient updates per vectorised env step (update-to-data ratio = this / num_envs)."""
    batch_size: int = 256
    """Transitions per gradient update."""
    buffer_size: int = 1_048_576
    """Replay capacity (a multiple of num_envs)."""
    learning_starts: int = 20
    """Vectorised env steps of data before updates begin: random actions, or the
    loaded policy's own actions when warm-started (run.init_from), so that its critic
    does not first fit a few thousand transitions and drag the policy down."""
    actor_hidden: tuple[int, ...] = (64, 64)
    """Actor hidden layer widths (two ReLU layers in the paper)."""
    critic_hidden: tuple[int, ...] = (64, 64, 64)
    """Critic hidden layer widths (three ReLU layers in the paper)."""
    actor_lr: float = 1e-3
    """Adam learning rate of the actor."""
    critic_lr: float = 1e-3
    """Adam learning rate of the critics."""
    lr_end_fraction: float = 1.0
    """Actor and critic learning rates decay linearly over the run's updates to this
    fraction of their initial values (1: constant)."""
    alpha_lr: float = 1e-3
    """Adam learning rate of log(alpha)."""
    gamma: float = 0.99
    """Discount."""
    tau: float = 0.05
    """Polyak step of the target critics (the paper's 0.05)."""
    init_alpha: float = 0.1
    """Initial entropy temperature."""
    target_entropy: float | None = None
    """Entropy target; None: -(number of action dimensions) = -4."""
    init_log_std: float = -1.5
    """Initial log std of the policy (small, so early flights stay near hover)."""
    random_action_prob: float = 0.001
    """Probability of a uniformly random action per env step (the paper's 0.001)."""
    reward_scale: float = 1.0
    """Rewards are multiplied by this before learning."""
    grad_clip: float | None = None
    """Global gradient-norm clip; None: off."""
    actor_average: float = 0.0
    """Decay per update of the exponential moving average of the actor's weights
    that is evaluated and exported (0: off, export the latest actor). Averaging
    damps the update-to-update jitter of the deterministic policy."""
    obs_error_scale: float = 1.0
    """Goal error (m) that the networks see as 1 (observation normalisation)."""
    obs_velocity_scale: float = 1.0
    """Velocity (m/s) that the networks see as 1 (observation normalisation)."""
    n_step: int = 1
    """Steps of reward summed into each replayed transition before bootstrapping (n-step returns,
    cut where an episode ends; 1: one-step SAC). Longer returns carry the crash penalty back
    sooner, at the cost of some off-policy bias."""
    critic_layer_norm: bool = False
    """LayerNorm after each hidden layer of the critics (`quadjax.policy.networks.Critic`)."""
    actor_update_every: int = 1
    """Critic updates per actor and temperature update (2: the actor learns half as often,
    on a critic that has moved on; TD3's delayed policy update). The logged actor_loss counts
    the updates without an actor step as 0."""

    @property
    def resolved_target_entropy(self) -> float:
        """SAC's entropy target: target_entropy, or -4 (minus the action size) when None."""
        return -4.0 if self.target_entropy is None else float(self.target_entropy)

    def validate(self) -> SACConfig:
        """Check these fields; returns self."""
        need = _Check(self, "sac")
        need.ints(("num_envs", "updates_per_step", "batch_size", "buffer_size"), 1)
        need.ints(("learning_starts",), 0)
        need(self.buffer_size % self.num_envs == 0, "buffer_size",
             f"must be a multiple of sac.num_envs ({self.num_envs})")
        need(self.buffer_size >= self.num_envs * 2, "buffer_size", "must hold at least two env steps")
        for f in ("actor_hidden", "critic_hidden"):
            widths = getattr(self, f)
            need(len(widths) >= 1 and all(isinstance(w, int) and w >= 1 for w in widths), f,
                 "must be one or more positive widths")
        need.positive(("actor_lr", "critic_lr", "alpha_lr", "init_alpha", "reward_scale", "obs_error_scale",
                       "obs_velocity_scale"))
        need(0.0 < self.lr_end_fraction <= 1.0, "lr_end_fraction", "must be in (0, 1]")
        need(0.0 < self.gamma < 1.0, "gamma", "must be in (0, 1)")
        need(0.0 < self.tau <= 1.0, "tau", "must be in (0, 1]")
        need(self.target_entropy is None or (_is_number(self.target_entropy) and math.isfinite(self.target_entropy)),
             "target_entropy", "must be finite or None")
        need(_is_number(self.init_log_std) and math.isfinite(self.init_log_std), "init_log_std", "must be finite")
        need(0.0 <= self.random_action_prob <= 1.0, "random_action_prob", "must be in [0, 1]")
        need(self.grad_clip is None or self.grad_clip > 0, "grad_clip", "must be > 0 or None")
        need(0.0 <= self.actor_average < 1.0, "actor_average", "must be in [0, 1)")
        need.ints(("n_step", "actor_update_every"), 1)
        need(isinstance(self.critic_layer_norm, bool), "critic_layer_norm", "must be true or false")
        return self


@dataclasses.dataclass(frozen=True)
class RefineConfig:
    """Refinement through the differentiable simulator after SAC (`quadjax.agents.refine`)."""

    iterations: int = 0
    """Gradient steps of the refinement after SAC (0: none), rounded up to whole `chunk`s. Starts
    from the best evaluated actor and writes refined_policy.npz (the best of its evaluations)."""
    envs: int = 128
    """Vehicles flown in parallel per refinement step."""
    horizon: int = 100
    """Steps (0.01 s each) back-propagated through per refinement step."""
    episode_length: int = 2000
    """Episode length (steps) of the refinement flights (they continue across steps)."""
    random_phases: bool = False
    """Start each continuing flight at its own point of its episode: at the start, flight i is
    flown (by the starting policy) for a number of steps drawn uniformly from 0 to
    `episode_length` - 1. With false every flight starts at step 0 together, so the flights end
    their episodes together and every evaluated iterate was last updated at the same phase."""
    lr: float = 1e-4
    """Adam learning rate of the refinement."""
    grad_clip: float = 1.0
    """Global gradient-norm clip of the refinement."""
    huber: float = 0.25
    """Goal error (m) beyond which the refinement loss grows linearly instead of quadratically."""
    smoothness: float = 1.0
    """Weight (m^2 per PWM^2) of the squared PWM change per step in the refinement loss."""
    clip_gradient: float = 0.0
    """Derivative the PWM clip passes where it clips, in the refinement's gradients only
    (`EnvConfig.pwm_clip_gradient`; the flights are unchanged). With 0, a rotor the policy
    holds at PWM 0 gets no gradient, so refinement can never learn to use it again."""
    transient_envs: int = 0
    """Fresh failures flown per refinement step besides the continuing flights (0: none): each
    flies from a new failure for `transient_horizon` steps and adds its mean squared goal
    error (no Huber cap) to the loss. The continuing flights spend most of their time in the long
    hover, so a policy that diverges in the spin-up after the failure for a few starts keeps
    crashing there unless the transient is weighted on its own."""
    transient_horizon: int = 300
    """Steps (0.01 s each) of each fresh-failure flight of the refinement."""
    transient_weight: float = 1.0
    """Weight of the fresh-failure term in the refinement loss. Its uncapped squared error is
    large in the spin-up; a weight below 1 keeps it from outweighing the long hover's precision."""
    relative_floor: float = 0.0
    """0: the continuing flights' term of the refinement loss is the plain mean over vehicles. > 0
    (m^2): each vehicle's mean cost c over the window is weighted by 1 / (floor + c) (the weights
    scaled to mean 1 and not differentiated: the gradient of the mean of log(floor + c), at the
    plain mean's size), so vehicles pull by their error relative to their own: one hovering 2 cm
    off weighs as much as one 20 cm off, and a corner that cannot be flown, far off, no more. The
    fresh-failure term keeps the plain mean, so its worst flights still weigh in proportion."""
    chunk: int = 25
    """Refinement steps per jitted call."""
    eval_every: int = 4
    """Refinement chunks between evaluations (the same seeds each time)."""
    keep_evaluated: bool = False
    """Also export every evaluated iterate, as `refine_policies/iteration_N.npz` in the run directory:
    to pick among them by another measure than the evaluation's (a scenario report, say)."""

    def validate(self) -> RefineConfig:
        """Check these fields; returns self."""
        need = _Check(self, "refine")
        need.ints(("envs", "horizon", "transient_horizon", "episode_length", "chunk", "eval_every"), 1)
        need.ints(("iterations", "transient_envs"), 0)
        need.positive(("lr", "grad_clip", "huber", "transient_weight"))
        need(0.0 <= self.clip_gradient <= 1.0, "clip_gradient", "must be in [0, 1]")
        need(_is_number(self.relative_floor) and math.isfinite(self.relative_floor) and self.relative_floor >= 0,
             "relative_floor", "must be finite and >= 0 (0: the plain mean)")
        need(_is_number(self.smoothness) and math.isfinite(self.smoothness) and self.smoothness >= 0, "smoothness",
             "must be finite and >= 0")
        need(isinstance(self.keep_evaluated, bool), "keep_evaluated", "must be true or false")
        need(isinstance(self.random_phases, bool), "random_phases", "must be true or false")
        return self


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    """The evaluations between chunks: deterministic policy, SPEC hover seeds and metric."""

    every: int = 4
    """Chunks between evaluations; 0: never."""
    seeds: int = 32
    """Seeds per evaluation (SPEC section 5 starts, one flight each), as `quadjax.eval --seeds`."""
    trajectory: str = "hover"
    """Goal of the evaluation flights (a SPEC maneuver or "random": unseen random
    paths, for tracking presets); best_policy.npz is chosen by these flights."""
    duration: float = 40.0
    """Length of each evaluation flight (s), as `quadjax.eval --duration`; rmse over t >= 5 s,
    as the hover check."""
    pass_rmse: float = 0.1
    """An evaluation passes with no crash and a worst-seed rmse at most this (m): the hover
    check's rule (`quadjax.rollout.evaluation.hover_check`)."""
    stop_on_pass: bool = False
    """Train until it passes: SAC stops at its first passing evaluation (or at run.total_steps),
    and the refinement after it at its first passing evaluation (or at refine.iterations)."""
    confirm: int = 0
    """With stop_on_pass: a passing evaluation flies its policy again on this many more sets of
    `seeds` new starts, and stops the run only if it passes all of them (its figures are those of
    every start flown, `eval_starts`); a pass on few starts can be luck. 0: no second look."""

    def validate(self) -> EvalConfig:
        """Check these fields; returns self."""
        need = _Check(self, "eval")
        need.ints(("every", "confirm"), 0)
        need.ints(("seeds",), 1)
        need(self.trajectory in TRAJECTORY_NAMES, "trajectory", f"must be one of {list(TRAJECTORY_NAMES)}")
        need(_is_number(self.duration) and math.isfinite(self.duration) and self.duration > 5.0, "duration",
             "must be > 5 (s)")
        need.positive(("pass_rmse",))
        need(isinstance(self.stop_on_pass, bool), "stop_on_pass", "must be true or false")
        return self


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Everything a training run needs, one config per concern. Times are in vectorised env
    steps (one step of every parallel env) unless a field's docstring says otherwise
    (`eval.duration`: seconds)."""

    run: RunConfig = dataclasses.field(default_factory=RunConfig)
    """The run: name, seed, output folder, warm start, length, checkpoints and logging."""
    task: EnvConfig = dataclasses.field(default_factory=lambda: TRAIN_TASK)
    """The training task (`quadjax.task.env.EnvConfig`): failures, goals, wind, the state at the
    failure and the reward's constants."""
    vehicle: VehicleConfig = dataclasses.field(default_factory=VehicleConfig)
    """The vehicle's parameter preset and its randomisation."""
    sac: SACConfig = dataclasses.field(default_factory=SACConfig)
    """Soft actor-critic."""
    refine: RefineConfig = dataclasses.field(default_factory=RefineConfig)
    """Refinement through the differentiable simulator after SAC (refine.iterations = 0: none)."""
    eval: EvalConfig = dataclasses.field(default_factory=EvalConfig)
    """The evaluations between chunks (they choose best_policy.npz)."""

    # -- derived ----------------------------------------------------------------
    @property
    def num_chunks(self) -> int:
        """Jitted chunks in the run (run.total_steps rounded up to whole chunks)."""
        return self.run.num_chunks

    def policy_metadata(self) -> dict[str, Any]:
        """What a policy exported from this run says of its training (its file's `meta_*` entries):
        the preset, the seed, and the rotors whose failure it was trained on ("1", "1,2,3,4"; "none")."""
        rotors = ",".join(str(r) for r in self.task.failed_rotors) or "none"
        return {"train_preset": self.run.name, "seed": self.run.seed, "failed_rotors": rotors}

    # -- overrides ----------------------------------------------------------------
    def replace(self, **changes: Any) -> TrainConfig:
        """A copy with fields changed: `replace(**{"sac.num_envs": 512})` by dotted path, or a whole
        concern, `replace(sac=SACConfig(...))` (unknown names raise ValueError)."""
        return self.with_overrides(changes)

    def with_overrides(self, changes: Mapping[str, Any]) -> TrainConfig:
        """A copy with the fields named by dotted path ("sac.num_envs", "task.failed_rotors")
        set; a bare group name ("sac") takes a whole sub-config. Lists become tuples (TOML, JSON).
        Unknown names raise ValueError; an old flat name is pointed to its dotted path."""
        whole: dict[str, Any] = {}
        fields: dict[str, dict[str, Any]] = {}
        for key, value in changes.items():
            group, dot, name = key.partition(".")
            cls = _GROUPS.get(group)
            if cls is None or (dot and name not in cls.__dataclass_fields__):
                now = RENAMED_FIELDS.get(key, LEGACY_FIELDS.get(key))
                hint = f"; it is now {now!r}" if now else ""
                known = ", ".join(cls.__dataclass_fields__) if cls is not None else ", ".join(_GROUPS)
                raise ValueError(f"unknown TrainConfig field {key!r}{hint} "
                                 f"({group if cls is not None else 'TrainConfig'} has: {known})")
            if not dot:
                if not isinstance(value, cls):
                    raise ValueError(f"TrainConfig.{group} must be a {cls.__name__}, got {type(value).__name__}")
                whole[group] = value
            else:
                fields.setdefault(group, {})[name] = _coerce(cls, name, value)
        for group, values in fields.items():
            try:
                whole[group] = dataclasses.replace(whole.get(group, getattr(self, group)), **values)
            except ValueError as err:  # EnvConfig checks its fields as it is built
                raise ValueError(str(err).replace("EnvConfig.", "task.")) from None
        return dataclasses.replace(self, **whole)

    # -- checks ---------------------------------------------------------------------
    def validate(self, num_devices: int = 1, num_processes: int = 1) -> TrainConfig:
        """Check every value before anything is compiled (each concern's own fields, then the
        rules across them, for `num_devices` devices over `num_processes` processes); returns self."""
        for group, cls in _GROUPS.items():
            if not isinstance(getattr(self, group), cls):
                raise ValueError(f"TrainConfig.{group} must be a {cls.__name__}, got {getattr(self, group)!r}")
            if cls is not EnvConfig:  # EnvConfig checks its fields as it is built
                try:
                    getattr(self, group).validate()
                except TypeError as err:  # a value of the wrong type (a string for a number, say)
                    raise ValueError(f"{group}: a field has a value of the wrong type ({err}): "
                                     f"{getattr(self, group)!r}") from None
        length = self.task.episode_length
        if not (isinstance(length, int) and length >= 1):
            raise ValueError(f"task.episode_length must be an integer >= 1 for training, got {length!r}")
        # SPEC section 4: a crash must cost at least the worst discounted future of staying in the
        # air, worst_step / (1 - gamma) <= worst_step * (1 + crash_penalty_steps).
        steps, gamma = self.task.crash_penalty_steps, self.sac.gamma
        if (steps + 1) * (1.0 - gamma) < 1.0 - 1e-9:
            raise ValueError(f"task.crash_penalty_steps must be >= 1 / (1 - sac.gamma) - 1 = {1 / (1 - gamma) - 1:.6g} "
                             f"(so a crash costs more than staying airborne; ceil(1 / (1 - gamma)) = "
                             f"{math.ceil(1 / (1 - gamma))} as before), got {steps!r}")
        if self.splits_members:
            if num_processes > 1:  # a member's parameters must be on the process that writes them
                raise ValueError("run.population_split = 'members' trains in one process; with several processes "
                                 "train one seed (--run.num-seeds 1 --run.cpu-devices 1: the default preset trains "
                                 "two) or split the population's envs (--run.population-split envs)")
            if self.run.num_seeds % num_devices:
                raise ValueError(f"run.num_seeds must be a multiple of the {num_devices} devices with "
                                 f"run.population_split = 'members', got {self.run.num_seeds!r}")
            return self
        for field, value in (("sac.num_envs", self.sac.num_envs), ("sac.batch_size", self.sac.batch_size),
                             ("eval.seeds", self.eval.seeds)):
            if value % num_devices:
                raise ValueError(f"{field} must be divisible by the {num_devices} devices, got {value!r}")
        return self

    @property
    def splits_members(self) -> bool:
        """A population whose members, not their envs, are shared out between the devices."""
        return self.run.num_seeds > 1 and self.run.population_split == "members"

    # -- files ------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """Every field, nested by concern, as JSON-ready values (config.json)."""
        return {group: dataclasses.asdict(getattr(self, group)) for group in _GROUPS}

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> TrainConfig:
        """The config with these fields set on the defaults: nested ({"sac": {"num_envs": 512}})
        or, from a run made before the split, flat ({"num_envs": 512}: `LEGACY_FIELDS`); a
        renamed field's old name is read as today's (`RENAMED_FIELDS`: {"eval": {"envs": 32}}).
        Unknown names are an error naming the field."""
        unknown = [key for key in values if key not in _GROUPS]
        if unknown and (len(unknown) < len(values) or any(isinstance(values[k], Mapping) for k in unknown)):
            flat = {k: LEGACY_FIELDS[k] for k in unknown if k in LEGACY_FIELDS and not isinstance(values[k], Mapping)}
            hint = f" (old flat names among the groups: {flat})" if flat else ""
            raise ValueError(f"unknown group(s) {unknown}{hint}; a config is nested by concern ({', '.join(_GROUPS)})")
        if unknown:
            return cls().with_overrides(flat_to_dotted(values))
        dotted = {}
        for group, fields in values.items():
            if not isinstance(fields, Mapping):
                raise ValueError(f"TrainConfig.{group} must be a table of {_GROUPS[group].__name__} fields, "
                                 f"got {fields!r}")
            for name, value in fields.items():
                path = RENAMED_FIELDS.get(f"{group}.{name}", f"{group}.{name}")
                if path in dotted:
                    raise ValueError(f"{path} is given twice (once by its old name)")
                dotted[path] = value
        return cls().with_overrides(dotted)

    def save(self, path: str | Path) -> None:
        """Write the config as nested JSON (a run's config.json; `python -m quadjax.train --config` reads it)."""
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> TrainConfig:
        """Read a config written by `save`, or the flat config.json of a run made before the split."""
        try:
            values = json.loads(Path(path).read_text())
        except json.JSONDecodeError as err:
            raise ValueError(f"{path} is not JSON: {err}") from None
        if not isinstance(values, dict):
            raise ValueError(f"{path} holds no config (a JSON object)")
        try:
            return cls.from_dict(values)
        except (TypeError, ValueError) as err:
            raise ValueError(f"{path}: {err}") from None


_GROUPS: dict[str, type] = {"run": RunConfig, "task": EnvConfig, "vehicle": VehicleConfig, "sac": SACConfig,
                            "refine": RefineConfig, "eval": EvalConfig}
"""TrainConfig's concerns: field name -> class."""

LEGACY_FIELDS: dict[str, str] = {
    **{name: f"run.{name}" for name in ("name", "seed", "run_root", "init_from", "total_steps", "chunk_steps",
                                        "checkpoint_every", "tensorboard", "policy_snapshots")},
    **{name: f"task.{name}" for name in ("failed_rotors", "trajectories", "wind_range", "episode_length", "tilt_deg",
                                         "body_rate_max", "velocity_max", "pwm_noise", "reward_distance_scale",
                                         "crash_penalty_steps")},
    "param_preset": "vehicle.preset", "randomize_params": "vehicle.randomize",
    **{f"param_{name}": f"vehicle.{name}" for name in ("corner_fraction", "corner_high", "corner_spread", "focus",
                                                       "focus_fraction")},
    **{name: f"sac.{name}" for name in SACConfig.__dataclass_fields__},
    **{f"refine_{name}": f"refine.{name}" for name in RefineConfig.__dataclass_fields__},
    **{f"eval_{name}": f"eval.{name}" for name in ("every", "trajectory", "pass_rmse", "stop_on_pass", "confirm")},
    "eval_envs": "eval.seeds", "eval_seconds": "eval.duration",
}
"""The flat TrainConfig field names of runs made before the split -> their dotted paths."""

RENAMED_FIELDS: dict[str, str] = {"eval.envs": "eval.seeds", "eval.seconds": "eval.duration"}
"""Fields renamed since the split (old dotted path -> today's): a saved config.json or preset
with an old name is read as the new one, and an override by an old name is pointed to it.
The evaluation's fields took the names `python -m quadjax.eval` gives the same things."""


def flat_to_dotted(values: Mapping[str, Any]) -> dict[str, Any]:
    """An old flat config (config.json of a run made before the split) as dotted overrides.
    Its `crash_penalty_steps = None` meant ceil(1 / (1 - gamma)), that config's gamma."""
    unknown = sorted(set(values) - set(LEGACY_FIELDS))
    if unknown:
        raise ValueError(f"unknown field(s) {unknown} in a flat (pre-split) config; a config is nested by concern "
                         f"({', '.join(_GROUPS)}) or uses the old flat names")
    dotted = {LEGACY_FIELDS[name]: value for name, value in values.items()}
    if dotted.get("task.crash_penalty_steps", 0) is None:
        dotted["task.crash_penalty_steps"] = math.ceil(1.0 / (1.0 - dotted.get("sac.gamma", SACConfig.gamma)))
    return dotted


def _coerce(cls: type, name: str, value: Any) -> Any:
    """Turn list values (TOML, JSON) into the tuples the frozen configs use."""
    if isinstance(value, list) and str(cls.__dataclass_fields__[name].type).startswith("tuple"):
        return tuple(value)
    return value


def preset_dir() -> Path:
    """The folder of the training presets: train/ of the repository, installed as the package
    data quadjax.presets (pyproject maps one to the other)."""
    return Path(str(resources.files("quadjax.presets")))


def list_presets() -> list[str]:
    """Names of the presets in train/."""
    return sorted(p.stem for p in preset_dir().glob("*.toml"))


def load_preset(name: str) -> TrainConfig:
    """The TrainConfig of preset `name` (a file train/NAME.toml, nested by concern: [run],
    [task], [vehicle], [sac], [refine], [eval]), or of a TOML path; run.name defaults to the
    file's name.

    The presets with a pipeline file (train/pipelines/NAME.toml: `robust`, `tracking`) are made
    by their pipeline's stages (`quadjax.runs.pipeline.run_pipeline`, which `python -m
    quadjax.train --preset NAME` runs); their TrainConfig here is the stages' task, and `train`
    of it is plain SAC on that task (train/robust.toml says how far that gets)."""
    path = Path(name)
    if path.suffix != ".toml" or not path.exists():
        path = preset_dir() / f"{name}.toml"
        if not path.exists():
            raise ValueError(f"unknown preset {name!r}; available presets: {list_presets()}")
    values = tomllib.loads(path.read_text())
    if all(key in _GROUPS or isinstance(value, dict) for key, value in values.items()):  # nested (tables)
        values.setdefault("run", {}).setdefault("name", path.stem)
    else:
        values.setdefault("name", path.stem)
    try:
        return TrainConfig.from_dict(values)
    except (TypeError, ValueError) as err:
        raise ValueError(f"preset {path}: {err}") from err
