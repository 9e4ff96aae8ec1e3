"""Training configuration: one frozen dataclass, every field documented, and
named presets stored as TOML files in the repository's `train/` folder.

`load_preset(name)` returns a `TrainConfig`; `config.replace(**fields)`
overrides fields; `validate()` (called by the trainer before compiling)
raises `ValueError` naming the bad field. Derived sizes are computed by
properties, never written back. `parse_field_value(name, text)` reads a field's
value from a command-line string (the training and refinement commands' overrides).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import tomllib
from collections.abc import Callable
from importlib import resources
from pathlib import Path
from typing import Any

from quadjax.sim import randomization
from quadjax.sim.params import PRESETS as PARAM_PRESETS
from quadjax.sim.trajectories import TRAJECTORY_NAMES
from quadjax.task.env import EnvConfig

__all__ = ["TrainConfig", "load_preset", "list_presets", "parse_field_value", "DEFAULT_PRESET"]

DEFAULT_PRESET = "paper_hover"


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Everything a training run needs. Times are in vectorised env steps
    (one step of every parallel env) unless a name says otherwise."""

    # -- run ------------------------------------------------------------------
    name: str = "paper_hover"
    """Preset or run name (used in the run directory name)."""
    seed: int = 0
    """Seed of every random draw; the same seed and config give the same run on CPU."""
    run_root: str = "runs"
    """Folder under which each run gets its own directory."""
    init_from: str | None = None
    """Warm start: a checkpoint file or run directory whose networks and entropy
    temperature start this run (optimisers, buffer and envs start fresh); None: random init."""

    # -- task -----------------------------------------------------------------
    param_preset: str = "paper"
    """Vehicle parameter preset (SPEC section 2): "paper" or "paper_strict"."""
    failed_rotors: tuple[int, ...] = (1,)
    """Rotors (1..4) one of which fails at each reset."""
    trajectories: tuple[str, ...] = ("hover",)
    """Goal trajectories drawn at each reset (SPEC maneuvers, "random" waypoint paths and/or
    "curve": random smooth curves)."""
    wind_range: tuple[float, float] = (0.0, 0.0)
    """Wind level V (m/s) drawn uniformly per episode."""
    episode_length: int = 1000
    """Training episode length in steps (1000 = 10 s, the paper's)."""
    tilt_deg: tuple[float, float] = (0.0, 8.0)
    """Initial tilt range (deg) at the failure; wider than the eval seeds for robustness."""
    body_rate_max: float = 0.25
    """Initial body rates uniform in [-x, x] rad/s."""
    velocity_max: float = 0.125
    """Initial velocity uniform in [-x, x] m/s."""
    pwm_noise: float = 0.0
    """Initial PWM of each live rotor u_h + U(-x, x) (0: exactly at hover, SPEC section 4)."""
    randomize_params: bool = False
    """Draw the vehicle of every training episode from `quadjax.sim.randomization.randomize_params`
    (mass, inertia, kT, kQ x U(0.8, 1.2), motor tau x U(0.7, 1.3), k_yaw x U(0.5, 2));
    the evaluations between chunks draw it the same way."""
    param_corner_fraction: float = 0.0
    """With `randomize_params`: the share of vehicles drawn at a corner of the randomisation
    box instead (`randomize_params`' corner_fraction), to train on the corners scenario's vehicles."""
    param_corner_high: tuple[float, ...] = ()
    """With `param_corner_fraction`: for a corner vehicle, the probability that each factor sits at
    the high end of its range, in `randomization.PARAM_SCALE_RANGES` order (mass, inertia,
    k_thrust, k_torque, motor_tau, k_yaw); () is 1/2 for each."""
    param_corner_spread: float = 0.0
    """With `param_corner_fraction`: a corner vehicle's factors lie uniformly within this share of
    their range from their end (`randomize_params`' corner_spread; 0: exactly at the corner; at most
    0.5, where the bands of the two ends meet)."""
    param_focus: tuple[str, ...] = ()
    """With `randomize_params`: vehicles to draw on purpose, as the scenario report labels them
    (`randomization.parse_vehicle_label`, e.g. "mass0.8_inertia1.2_kT0.8_kQ1.2_tau0.7_kyaw0.5"),
    each as likely, for a share `param_focus_fraction` of the vehicles: the corners a policy still fails."""
    param_focus_fraction: float = 0.0
    """With `param_focus`: the share of vehicles drawn from it instead (`randomize_params`' focus_fraction)."""
    reward_distance_scale: float = 0.2
    """c2 of the training reward -c1 tanh(c2 |e|) - ... (SPEC section 4 and the
    paper: 0.2 /m). Larger values make the reward steeper near the goal (slope
    c1 c2 per metre): a training choice; evaluation metrics do not use the reward."""
    crash_penalty_steps: int | None = None
    """A crash costs the worst step reward times (1 + this), the same at every step (SPEC section 4);
    None: ceil(1 / (1 - gamma)), so a crash costs more than any discounted future of staying airborne."""

    # -- SAC ------------------------------------------------------------------
    obs_error_scale: float = 1.0
    """Goal error (m) that the networks see as 1 (observation normalisation)."""
    obs_velocity_scale: float = 1.0
    """Velocity (m/s) that the networks see as 1 (observation normalisation)."""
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
    loaded policy's own actions when warm-started (init_from), so that its critic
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

    # -- refinement through the differentiable simulator (quadjax.agents.refine) ---------
    refine_iterations: int = 0
    """Gradient steps of the refinement after SAC (0: none). Starts from the best
    evaluated actor and writes refined_policy.npz (the best of its evaluations)."""
    refine_envs: int = 128
    """Vehicles flown in parallel per refinement step."""
    refine_horizon: int = 100
    """Steps (0.01 s each) back-propagated through per refinement step."""
    refine_episode_length: int = 2000
    """Episode length (steps) of the refinement flights (they continue across steps)."""
    refine_lr: float = 1e-4
    """Adam learning rate of the refinement."""
    refine_grad_clip: float = 1.0
    """Global gradient-norm clip of the refinement."""
    refine_huber: float = 0.25
    """Goal error (m) beyond which the refinement loss grows linearly instead of quadratically."""
    refine_smoothness: float = 1.0
    """Weight (m^2 per PWM^2) of the squared PWM change per step in the refinement loss."""
    refine_clip_gradient: float = 0.0
    """Derivative the PWM clip passes where it clips, in the refinement's gradients only
    (`EnvConfig.pwm_clip_gradient`; the flights are unchanged). With 0, a rotor the policy
    holds at PWM 0 gets no gradient, so refinement can never learn to use it again."""
    refine_transient_envs: int = 0
    """Fresh failures flown per refinement step besides the continuing flights (0: none): each
    flies from a new failure for `refine_transient_horizon` steps and adds its mean squared goal
    error (no Huber cap) to the loss. The continuing flights spend most of their time in the long
    hover, so a policy that diverges in the spin-up after the failure for a few starts keeps
    crashing there unless the transient is weighted on its own."""
    refine_transient_horizon: int = 300
    """Steps (0.01 s each) of each fresh-failure flight of the refinement."""
    refine_transient_weight: float = 1.0
    """Weight of the fresh-failure term in the refinement loss. Its uncapped squared error is
    large in the spin-up; a weight below 1 keeps it from outweighing the long hover's precision."""
    refine_relative_floor: float = 0.0
    """0: the continuing flights' term of the refinement loss is the plain mean over vehicles. > 0
    (m^2): each vehicle's mean cost c over the window is weighted by 1 / (floor + c) (the weights
    scaled to mean 1 and not differentiated: the gradient of the mean of log(floor + c), at the
    plain mean's size), so vehicles pull by their error relative to their own: one hovering 2 cm
    off weighs as much as one 20 cm off, and a corner that cannot be flown, far off, no more. The
    fresh-failure term keeps the plain mean, so its worst flights still weigh in proportion."""
    refine_chunk: int = 25
    """Refinement steps per jitted call."""
    refine_eval_every: int = 4
    """Refinement chunks between evaluations (the same seeds each time)."""
    refine_keep_evaluated: bool = False
    """Also export every evaluated iterate, as `refine_policies/iteration_N.npz` in the run directory:
    to pick among them by another measure than the evaluation's (a scenario report, say)."""

    # -- schedule, logging, checkpoints -----------------------------------------
    total_steps: int = 27_000
    """Vectorised env steps in the run (env transitions = this * num_envs), rounded up to
    whole chunks of chunk_steps."""
    chunk_steps: int = 250
    """Vectorised env steps per jitted chunk; host code runs between chunks."""
    checkpoint_every: int = 4
    """Chunks between checkpoints (the last chunk always checkpoints)."""
    eval_every: int = 4
    """Chunks between evaluations; 0: never."""
    eval_envs: int = 32
    """Seeds per evaluation (deterministic policy, SPEC hover seeds and metric)."""
    eval_trajectory: str = "hover"
    """Goal of the evaluation flights (a SPEC maneuver or "random": unseen random
    paths, for tracking presets); best_policy.npz is chosen by these flights."""
    eval_seconds: float = 40.0
    """Length of each evaluation flight (s); rmse over t >= 5 s, as the hover check."""
    tensorboard: bool = True
    """Also write TensorBoard event files."""
    policy_snapshots: bool = True
    """Besides policy.npz (the latest), keep policies/STEPS.npz at every checkpoint."""

    # -- derived ----------------------------------------------------------------
    @property
    def num_chunks(self) -> int:
        """Jitted chunks in the run (total_steps rounded up to whole chunks)."""
        return math.ceil(self.total_steps / self.chunk_steps)

    @property
    def resolved_target_entropy(self) -> float:
        """SAC's entropy target: the field, or -4 (minus the action size) when None."""
        return -4.0 if self.target_entropy is None else float(self.target_entropy)

    @property
    def resolved_crash_penalty_steps(self) -> int:
        """Steps charged on a crash: the field, or ceil(1 / (1 - gamma)) when None."""
        if self.crash_penalty_steps is not None:
            return self.crash_penalty_steps
        return math.ceil(1.0 / (1.0 - self.gamma))

    def params_randomizer(self) -> Callable[[Any, Any], Any] | None:
        """The vehicle randomiser of this task (`QuadrotorEnv(randomize_params=...)`), or None."""
        if not self.randomize_params:
            return None
        focus = None
        if self.param_focus:
            rows = [randomization.parse_vehicle_label(label) for label in self.param_focus]
            focus = tuple(tuple(row[name] for name in randomization.PARAM_SCALE_RANGES) for row in rows)
        return functools.partial(randomization.randomize_params, corner_fraction=self.param_corner_fraction,
                                 corner_high=dict(zip(randomization.PARAM_SCALE_RANGES, self.param_corner_high)),
                                 corner_spread=self.param_corner_spread, focus=focus,
                                 focus_fraction=self.param_focus_fraction)

    def env_config(self, episode_length: int | None = None) -> EnvConfig:
        """The training task as an EnvConfig."""
        return EnvConfig(
            failed_rotors=self.failed_rotors,
            trajectories=self.trajectories,
            wind_range=self.wind_range,
            episode_length=episode_length or self.episode_length,
            tilt_deg=self.tilt_deg,
            body_rate_max=self.body_rate_max,
            velocity_max=self.velocity_max,
            pwm_noise=self.pwm_noise,
            crash_penalty_steps=self.resolved_crash_penalty_steps,
            reward_distance_scale=self.reward_distance_scale,
        )

    def replace(self, **changes: Any) -> TrainConfig:
        """A copy with fields changed (unknown names raise ValueError)."""
        fields = {f.name for f in dataclasses.fields(self)}
        unknown = set(changes) - fields
        if unknown:
            raise ValueError(f"unknown TrainConfig field(s) {sorted(unknown)}")
        return dataclasses.replace(self, **{k: _coerce(k, v) for k, v in changes.items()})

    def validate(self, num_devices: int = 1) -> TrainConfig:
        """Check every value before anything is compiled; returns self."""
        def need(cond: bool, field: str, rule: str) -> None:
            if not cond:
                raise ValueError(f"TrainConfig.{field} {rule}, got {getattr(self, field)!r}")

        need(self.param_preset in PARAM_PRESETS, "param_preset", f"must be one of {sorted(PARAM_PRESETS)}")
        for f in ("num_envs", "updates_per_step", "batch_size", "buffer_size", "total_steps", "chunk_steps",
                  "checkpoint_every", "eval_envs", "episode_length", "refine_envs", "refine_horizon",
                  "refine_transient_horizon", "refine_episode_length", "refine_chunk", "refine_eval_every"):
            need(isinstance(getattr(self, f), int) and getattr(self, f) >= 1, f, "must be an integer >= 1")
        need(self.eval_trajectory in TRAJECTORY_NAMES, "eval_trajectory", f"must be one of {list(TRAJECTORY_NAMES)}")
        need(0.0 < self.lr_end_fraction <= 1.0, "lr_end_fraction", "must be in (0, 1]")
        need(math.isfinite(self.eval_seconds) and self.eval_seconds > 5.0, "eval_seconds", "must be > 5 (s)")
        need(self.learning_starts >= 0, "learning_starts", "must be >= 0")
        for f in ("refine_iterations", "refine_transient_envs"):
            need(isinstance(getattr(self, f), int) and getattr(self, f) >= 0, f, "must be an integer >= 0")
        need(self.eval_every >= 0, "eval_every", "must be >= 0")
        need(self.buffer_size % self.num_envs == 0, "buffer_size", f"must be a multiple of num_envs ({self.num_envs})")
        need(self.buffer_size >= self.num_envs * 2, "buffer_size", "must hold at least two env steps")
        need(self.num_envs % num_devices == 0, "num_envs", f"must be divisible by the {num_devices} devices")
        need(self.batch_size % num_devices == 0, "batch_size", f"must be divisible by the {num_devices} devices")
        need(self.eval_envs % num_devices == 0, "eval_envs", f"must be divisible by the {num_devices} devices")
        for f in ("actor_lr", "critic_lr", "alpha_lr", "init_alpha", "reward_scale", "obs_error_scale",
                  "obs_velocity_scale", "reward_distance_scale", "refine_lr", "refine_grad_clip", "refine_huber"):
            need(math.isfinite(getattr(self, f)) and getattr(self, f) > 0, f, "must be finite and > 0")
        need(0.0 < self.gamma < 1.0, "gamma", "must be in (0, 1)")
        need(0.0 < self.tau <= 1.0, "tau", "must be in (0, 1]")
        need(0.0 <= self.random_action_prob <= 1.0, "random_action_prob", "must be in [0, 1]")
        need(all(w >= 1 for w in self.actor_hidden) and len(self.actor_hidden) >= 1, "actor_hidden",
             "must be one or more positive widths")
        need(all(w >= 1 for w in self.critic_hidden) and len(self.critic_hidden) >= 1, "critic_hidden",
             "must be one or more positive widths")
        need(isinstance(self.randomize_params, bool), "randomize_params", "must be true or false")
        need(0.0 <= self.param_corner_fraction <= 1.0, "param_corner_fraction", "must be in [0, 1]")
        need(len(self.param_corner_high) in (0, len(randomization.PARAM_SCALE_RANGES))
             and all(0.0 <= p <= 1.0 for p in self.param_corner_high), "param_corner_high",
             f"must be empty or {len(randomization.PARAM_SCALE_RANGES)} probabilities in [0, 1] "
             f"(one per field of {', '.join(randomization.PARAM_SCALE_RANGES)})")
        need(0.0 <= self.refine_clip_gradient <= 1.0, "refine_clip_gradient", "must be in [0, 1]")
        need(math.isfinite(self.refine_relative_floor) and self.refine_relative_floor >= 0, "refine_relative_floor",
             "must be finite and >= 0 (0: the plain mean)")
        need(math.isfinite(self.refine_transient_weight) and self.refine_transient_weight > 0,
             "refine_transient_weight", "must be finite and > 0")
        need(self.randomize_params or self.param_corner_fraction == 0.0, "param_corner_fraction",
             "needs randomize_params = true")
        need(self.param_corner_fraction > 0.0 or not self.param_corner_high, "param_corner_high",
             "has no effect with param_corner_fraction = 0")
        need(0.0 <= self.param_corner_spread <= 0.5, "param_corner_spread",
             "must be in [0, 0.5] (above, the bands at the two ends of a range overlap)")
        need(self.param_corner_fraction > 0.0 or self.param_corner_spread == 0.0, "param_corner_spread",
             "has no effect with param_corner_fraction = 0")
        need(0.0 <= self.param_focus_fraction <= 1.0, "param_focus_fraction", "must be in [0, 1]")
        need(self.randomize_params or self.param_focus_fraction == 0.0, "param_focus_fraction",
             "needs randomize_params = true")
        need(self.param_focus_fraction == 0.0 or bool(self.param_focus), "param_focus_fraction",
             "draws from param_focus, which is empty")
        need(self.param_focus_fraction > 0.0 or not self.param_focus, "param_focus",
             "has no effect with param_focus_fraction = 0")
        for label in self.param_focus:
            try:
                randomization.parse_vehicle_label(label)
            except ValueError as err:
                need(False, "param_focus", f"has a label it cannot read ({err})")
        need(math.isfinite(self.refine_smoothness) and self.refine_smoothness >= 0, "refine_smoothness",
             "must be finite and >= 0")
        need(0.0 <= self.actor_average < 1.0, "actor_average", "must be in [0, 1)")
        need(self.grad_clip is None or self.grad_clip > 0, "grad_clip", "must be > 0 or None")
        self.env_config()  # EnvConfig validates the task fields
        return self

    def to_dict(self) -> dict[str, Any]:
        """Every field, as JSON-ready values (config.json)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> TrainConfig:
        """The config with these fields set on the defaults (unknown names are an error)."""
        return cls().replace(**values)

    def save(self, path: str | Path) -> None:
        """Write the config as JSON (a run's config.json)."""
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> TrainConfig:
        """Read a config written by `save`."""
        return cls.from_dict(json.loads(Path(path).read_text()))


def _coerce(name: str, value: Any) -> Any:
    """Turn list values (TOML, JSON) into the tuples the frozen config uses."""
    field_type = str(TrainConfig.__dataclass_fields__[name].type)
    if isinstance(value, list) and field_type.startswith("tuple"):
        return tuple(value)
    return value


def parse_field_value(name: str, text: str) -> Any:
    """The value of TrainConfig field `name` written as the command-line string `text`, read
    by the field's declared type: "none" (where the field may be None), comma- or
    space-separated tuples, booleans as 1/0, true/false, yes/no, on/off; an integer may be
    written as a float ("1e6"). Raises ValueError naming the option (`--name expects ...`)."""
    field = TrainConfig.__dataclass_fields__.get(name)
    if field is None:
        raise ValueError(f"unknown TrainConfig field {name!r}")
    kind = str(field.type)
    if text.lower() == "none" and "None" in kind:
        return None
    if kind.startswith("tuple"):
        items = [x for x in text.replace(",", " ").split() if x]
        if "..." not in kind and len(items) != kind.count(",") + 1:
            raise ValueError(f"--{name} expects {kind.count(',') + 1} comma-separated values ({kind}), got {text!r}")
    try:
        if kind.startswith("tuple"):
            inner = float if "float" in kind else int if "int" in kind else str
            return tuple(inner(x) for x in items)
        if kind.startswith("bool"):
            if text.lower() in ("1", "true", "yes", "on"):
                return True
            if text.lower() in ("0", "false", "no", "off"):
                return False
            raise ValueError(text)
        if kind.startswith("int"):
            return int(float(text)) if float(text).is_integer() else int(text)
        if kind.startswith("float"):
            return float(text)
        return text
    except ValueError:
        raise ValueError(f"--{name} expects {kind}, got {text!r}") from None


def _preset_dir() -> Path:
    # Presets ship as package data (quadjax/presets, mapped from train/ in pyproject).
    return Path(str(resources.files("quadjax.presets")))


def list_presets() -> list[str]:
    """Names of the presets in train/."""
    return sorted(p.stem for p in _preset_dir().glob("*.toml"))


def load_preset(name: str) -> TrainConfig:
    """The TrainConfig of preset `name` (a file train/NAME.toml), or of a TOML path."""
    path = Path(name)
    if path.suffix != ".toml" or not path.exists():
        path = _preset_dir() / f"{name}.toml"
        if not path.exists():
            raise ValueError(f"unknown preset {name!r}; available presets: {list_presets()}")
    values = tomllib.loads(path.read_text())
    values.setdefault("name", path.stem)
    try:
        return TrainConfig.from_dict(values)
    except (TypeError, ValueError) as err:
        raise ValueError(f"preset {path}: {err}") from err
