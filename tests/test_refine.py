"""Refinement through the differentiable simulator (quadjax.agents.refine)."""

import csv
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pins
import pytest

from quadjax.agents.config import load_preset
from quadjax.agents.refine import RefineSettings, actor_params_from_policy, make_refiner, refine_params
from quadjax.agents.sac.trainer import make_trainer
from quadjax.cli.refine import main
from quadjax.policy.networks import deterministic_action
from quadjax.policy.runtime import Policy
from quadjax.runs.training import TrainingDiverged, _is_better, refine_run

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "policies" / "paper_hover.npz"

# Compiling a refiner's programs dominates this file (XLA's CPU compiler). The numeric settings
# (`RefineSettings`) are values the programs take, but the sizes and the PWM clip's gradient are
# constants of them: the tests of the paper_hover task therefore share one trainer and one
# refiner per distinct STRUCTURE (`Hover.refiner`), given each config's settings. SMALL is the
# refinement they start from, FRESH adds fresh-failure flights, and WEIGHTED is the plain-error
# fresh-failure refiner (no smoothness term, a transient weight other than 1) both the
# transient-weight and the relative-floor tests read.
SMALL = {"refine.envs": 4, "refine.horizon": 10, "refine.chunk": 2, "refine.transient_envs": 0, "run.num_seeds": 1}
FRESH = {"refine.transient_envs": 4, "refine.transient_horizon": 30}
WEIGHTED = {"refine.huber": 0.01, **FRESH, "refine.smoothness": 0.0, "refine.transient_weight": 0.25}
STRUCTURE = ("envs", "horizon", "chunk", "transient_envs", "transient_horizon", "clip_gradient", "episode_length",
             "random_phases")
"""The refine fields that are constants of a refiner's programs."""


class Hover:
    """The paper_hover task with a small refinement (SMALL) and the shipped policy as actor parameters."""

    def __init__(self):
        self.config = load_preset("paper_hover").with_overrides(SMALL)
        self.trainer = trainer = make_trainer(self.config)
        self.policy = Policy.load(SHIPPED)
        self.actor = actor_params_from_policy(self.policy, self.config.sac.init_log_std)
        self.act = lambda p, obs: deterministic_action(trainer.actor, p, obs, trainer.obs_mean,  # noqa: E731
                                                       trainer.obs_std)
        self._refiners: dict = {}

    def refiner(self, **changes):
        """`make_refiner` for the config with `changes` (dotted overrides): built once per STRUCTURE,
        with the changed config's numeric settings."""
        config = self.config.replace(**changes) if changes else self.config
        structure = tuple(getattr(config.refine, name) for name in STRUCTURE)
        if structure not in self._refiners:
            self._refiners[structure] = make_refiner(config, self.trainer.env, self.act)
        return self._refiners[structure].with_settings(RefineSettings.of(config))


@pytest.fixture(scope="module")
def hover() -> Hover:
    return Hover()


def _scalars(terms: dict) -> dict:
    """`Refiner.loss_terms` less its per-vehicle costs, as floats."""
    return {k: float(v) for k, v in terms.items() if k != "vehicle_costs"}


def test_an_exported_policy_becomes_actor_parameters_with_the_same_actions(hover):
    obs = np.random.default_rng(0).normal(size=(16, 22)).astype(np.float32) * 0.3
    obs[:, 18:22] = 0.55
    np.testing.assert_allclose(np.asarray(hover.act(hover.actor, jnp.asarray(obs))), hover.policy(obs), atol=1e-5)


def test_the_refinement_gradient_descends_its_loss(hover):
    actor, refiner = hover.actor, hover.refiner()
    state = refiner.init(actor, jax.random.PRNGKey(0))
    loss, grads = refiner.loss_and_grad(actor, state.env_state)
    norm = jnp.sqrt(sum(jnp.sum(g * g) for g in jax.tree.leaves(grads)))
    assert float(norm) > 0
    stepped = jax.tree.map(lambda p, g: p - 1e-3 * g / norm, actor, grads)
    worse = jax.tree.map(lambda p, g: p + 1e-3 * g / norm, actor, grads)
    lower, higher = refiner.loss_and_grad(stepped, state.env_state)[0], refiner.loss_and_grad(worse, state.env_state)[0]
    assert float(lower) < float(loss) < float(higher)


def test_fresh_failure_flights_add_their_uncapped_squared_error_to_the_loss(hover):
    """The transient term: fresh failures, plain squared error (the Huber cap leaves it alone),
    added to the loss; and its gradient still descends the whole loss."""
    actor, key, terms, refiners = hover.actor, jax.random.PRNGKey(3), {}, {}
    # The continuing flights at the start (`init` resets refine.envs flights: the Huber cap and the
    # fresh-failure settings play no part in it).
    env_state = hover.refiner().init(actor, jax.random.PRNGKey(0)).env_state
    for huber in (0.01, 1.0):
        refiners[huber] = hover.refiner(**{"refine.huber": huber, **FRESH})
        terms[huber] = _scalars(refiners[huber].loss_terms(actor, env_state, key))
    small, large = terms[0.01], terms[1.0]
    assert small["transient_squared_error"] > 0
    np.testing.assert_allclose(small["transient_squared_error"], large["transient_squared_error"], rtol=1e-5)
    assert small["squared_error"] != large["squared_error"]  # while the continuing flights' term does depend on the cap
    # The loss holds both terms (plus the small smoothness penalty, the same in both refiners).
    for t in (small, large):
        assert t["loss"] >= t["squared_error"] + t["transient_squared_error"] - 1e-6
    # ... so the two losses differ by the continuing term alone (to float32 rounding of the loss: a few ulp)
    np.testing.assert_allclose(large["loss"] - small["loss"], large["squared_error"] - small["squared_error"],
                               rtol=0, atol=1e-6 * large["loss"])

    # refine_transient_weight scales the fresh-failure term (no smoothness term: the loss is the two errors).
    weighted = hover.refiner(**WEIGHTED)
    w = _scalars(weighted.loss_terms(actor, env_state, key))
    np.testing.assert_allclose(w["transient_squared_error"], small["transient_squared_error"], rtol=1e-5)
    np.testing.assert_allclose(w["loss"], w["squared_error"] + 0.25 * w["transient_squared_error"], rtol=1e-5)

    refiner = refiners[0.01]
    loss, grads = refiner.loss_and_grad(actor, env_state, key)
    np.testing.assert_allclose(float(loss), small["loss"], rtol=1e-5)
    norm = jnp.sqrt(sum(jnp.sum(g * g) for g in jax.tree.leaves(grads)))
    stepped = jax.tree.map(lambda p, g: p - 1e-3 * g / norm, actor, grads)
    assert float(refiner.loss_terms(stepped, env_state, key)["loss"]) < float(loss)


def test_refine_relative_floor_weights_each_vehicle_by_its_own_cost(hover):
    """With refine_relative_floor the continuing flights' term is the vehicles' window costs c_i
    weighted by 1 / (floor + c_i), the weights scaled to mean 1: the plain mean as the floor grows
    large, and a gradient (descending the loss) unlike the plain one; the fresh-failure term is
    left plain."""
    actor, base, plain = hover.actor, hover.config, hover.refiner()
    env_state = plain.chunk(plain.init(actor, jax.random.PRNGKey(1)))[0].env_state
    terms = plain.loss_terms(actor, env_state)
    costs = np.asarray(terms["vehicle_costs"], np.float64)
    assert costs.shape == (4,) and np.ptp(costs) > 0.1 * costs.max()  # the vehicles differ
    np.testing.assert_allclose(float(terms["loss"]), costs.mean(), rtol=1e-5)
    floor = 1e-4
    relative = hover.refiner(**{"refine.relative_floor": floor})
    # The loss (the value `loss_and_grad` differentiates) is the weighted mean of the plain refiner's costs.
    loss, grads = relative.loss_and_grad(actor, env_state)
    w = 1.0 / (floor + costs)
    np.testing.assert_allclose(float(loss), np.sum(w * costs) / np.sum(w), rtol=1e-5)
    # Settings are values of the programs: a refiner built for the floor's config gives the same loss.
    built = make_refiner(base.replace(**{"refine.relative_floor": floor}), hover.trainer.env, hover.act)
    assert built.settings == relative.settings
    assert float(built.loss_terms(actor, env_state)["loss"]) == float(relative.loss_terms(actor, env_state)["loss"])
    huge = hover.refiner(**{"refine.relative_floor": 1e6})
    np.testing.assert_allclose(float(huge.loss_terms(actor, env_state)["loss"]), costs.mean(), rtol=1e-5)

    _, plain_grads = plain.loss_and_grad(actor, env_state)
    flat = lambda g: np.concatenate([np.ravel(x) for x in jax.tree.leaves(g)])  # noqa: E731
    cosine = flat(grads) @ flat(plain_grads) / (np.linalg.norm(flat(grads)) * np.linalg.norm(flat(plain_grads)))
    assert cosine < 0.999
    norm = jnp.sqrt(sum(jnp.sum(g * g) for g in jax.tree.leaves(grads)))
    stepped = jax.tree.map(lambda p, g: p - 1e-3 * g / norm, actor, grads)
    assert float(relative.loss_and_grad(stepped, env_state)[0]) < float(loss)

    # The fresh-failure term is the plain mean (times refine.transient_weight), with or without the floor.
    transient_weight = WEIGHTED["refine.transient_weight"]
    fresh = {floor_: hover.refiner(**WEIGHTED, **{"refine.relative_floor": floor_}).loss_terms(
                 actor, env_state, jax.random.PRNGKey(3)) for floor_ in (0.0, floor)}
    for t in fresh.values():
        c = np.asarray(t["vehicle_costs"], np.float64)
        w = 1.0 / (floor + c) if t is fresh[floor] else np.ones_like(c)
        np.testing.assert_allclose(float(t["loss"]), np.sum(w * c) / np.sum(w) + transient_weight * float(
            t["transient_squared_error"]), rtol=1e-5)
    with pytest.raises(ValueError, match=r"refine\.relative_floor"):
        base.replace(**{"refine.relative_floor": -1.0}).validate()


def test_random_phases_start_the_flights_at_their_own_points_of_their_episodes(hover):
    """refine.random_phases: each continuing flight starts at its own step of its episode (flown
    there by the starting policy, which hovers: no flight crashes on the way), not all at step 0."""
    actor, key = hover.actor, jax.random.PRNGKey(0)
    assert np.all(np.asarray(hover.refiner().init(actor, key).env_state.pipeline_state.step) == 0)
    length = 40
    spread = hover.refiner(**{"refine.random_phases": True, "refine.episode_length": length}).init(actor, key)
    steps = np.asarray(spread.env_state.pipeline_state.step)
    assert steps.shape == (4,) and len(set(steps.tolist())) >= 3 and np.all((0 <= steps) & (steps < length))
    assert not np.any(np.asarray(spread.env_state.info["crashed"]))
    assert np.all(np.isfinite(np.asarray(spread.env_state.obs)))
    with pytest.raises(ValueError, match=r"refine\.random_phases"):
        hover.config.replace(**{"refine.random_phases": 1}).validate()


def test_refine_clip_gradient_changes_the_gradient_not_the_flights(hover):
    """The paper_hover policy holds the rotor opposite the failed one at PWM 0: with the exact
    clip derivative that rotor tells the gradient nothing; with refine_clip_gradient it does."""
    actor, exact = hover.actor, hover.refiner()
    env_state = exact.chunk(exact.init(actor, jax.random.PRNGKey(0)))[0].env_state  # 0.2 s after the failure
    assert np.any(np.asarray(env_state.pipeline_state.pwm)[:, 2] == 0.0)
    leaky = hover.refiner(**{"refine.clip_gradient": 0.1})
    loss, grads = exact.loss_and_grad(actor, env_state)
    leaky_loss, leaky_grads = leaky.loss_and_grad(actor, env_state)
    assert float(loss) == float(leaky_loss)
    difference = sum(float(jnp.sum(jnp.abs(a - b))) for a, b in
                     zip(jax.tree.leaves(grads), jax.tree.leaves(leaky_grads), strict=True))
    assert difference > 1e-3 * sum(float(jnp.sum(jnp.abs(g))) for g in jax.tree.leaves(grads))


def test_refine_params_stops_at_the_first_iterate_its_caller_accepts(hover):
    """refine_params with `stop`: the caller judges the iterate every refine.eval_every chunks and
    after the last, and the refinement ends at the first one accepted (benchmarks/peers.py's
    quadjax runner, as the default pipeline ends at its first passing evaluation)."""
    refiner = hover.refiner()
    assert (hover.config.refine.chunk, hover.config.refine.eval_every) == (2, 4)  # 20 steps: 10 chunks
    state, iterates = refiner.init(hover.actor, jax.random.PRNGKey(3_000_017)), []  # refine_params' key for seed 0
    for _ in range(10):
        state, _ = refiner.chunk(state)
        iterates.append(jax.device_get(state.actor))

    def same(a, b):
        return all(np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True))

    judged = []
    got = refine_params(hover.trainer, hover.actor, 20, cache={"refiner": refiner},
                        stop=lambda params: judged.append(params) or len(judged) == 2)
    assert len(judged) == 2 and same(judged[0], iterates[3]) and same(got, iterates[7])
    judged.clear()  # never accepted: judged after chunks 4, 8 and 10, and the last iterate returned
    got = refine_params(hover.trainer, hover.actor, 20, cache={"refiner": refiner},
                        stop=lambda params: judged.append(params) or False)
    assert len(judged) == 3 and same(judged[1], iterates[7]) and same(got, iterates[9])
    assert same(refine_params(hover.trainer, hover.actor, 20, cache={"refiner": refiner}), iterates[9])


def test_training_with_refinement_writes_the_refined_policy_and_the_pinned_rows(tmp_path):
    """The short run of tests/pins.py (SAC, then 4 refinement iterations with fresh-failure
    flights, every evaluated iterate kept): its metrics and refinement rows are the pinned ones
    bit for bit, and the refinement wrote its best, its last and its evaluated policies."""
    run = tmp_path / "run"
    pins.check("short_run", pins.short_run(run))
    with (run / "refine.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [int(r["iteration"]) for r in rows] == [0, 2, 4]
    assert all(r["eval_rmse_worst"] != "" for r in rows)
    assert all(np.isfinite(float(r["loss"])) and float(r["pwm_change"]) > 0 for r in rows[1:])
    refined = Policy.load(run / "refined_policy.npz")
    best = None  # the evaluated row the refinement must have kept, by the trainer's own ranking
    for row in rows:
        best = row if _is_better(row, best) else best
    assert int(refined.metadata["meta_refine_iterations"]) == int(best["iteration"])
    assert [w.shape for w in refined.weights] == [w.shape for w in Policy.load(run / "policy.npz").weights]
    last = Policy.load(run / "refine_last_policy.npz")
    assert int(last.metadata["meta_refine_iterations"]) == 4
    assert float(last.metadata["meta_eval_return"]) == float(rows[-1]["eval_return"])
    # refine_keep_evaluated: every evaluated iterate, the last one the same as refine_last_policy.npz.
    kept = sorted((run / "refine_policies").glob("*.npz"))
    assert [p.name for p in kept] == ["iteration_2.npz", "iteration_4.npz"]
    for path, row in zip(kept, rows[1:], strict=True):
        assert float(Policy.load(path).metadata["meta_eval_return"]) == float(row["eval_return"])
    for w, v in zip(Policy.load(kept[-1]).weights, last.weights, strict=True):
        np.testing.assert_array_equal(w, v)


def test_a_refinement_that_blows_up_stops_and_keeps_its_best_evaluation(hover, tmp_path):
    """A non-finite actor only crashes, and the loss leaves crashed steps out (it can read 0):
    the run must still stop with an error, and export its best evaluation first."""
    # The hover fixture's refinement (SMALL: no fresh-failure flights, which play no part in the
    # divergence) with a learning rate that blows the shipped policy up: the learning rate is a value
    # of the refiner's programs, so `refine_run` runs the chunk the tests above compiled (JAX's
    # persistent compilation cache); a small evaluation keeps the new program small.
    config = hover.config.replace(**{"refine.lr": 1e38, "refine.eval_every": 1, "eval.stop_on_pass": False,
                                     "eval.seeds": 2, "eval.duration": 6.0})
    trainer = make_trainer(config)
    with pytest.raises(TrainingDiverged, match=r"refinement became non-finite .* holds its best evaluation"):
        refine_run(trainer, tmp_path, hover.actor, progress=False, iterations=20)
    kept = Policy.load(tmp_path / "refined_policy.npz")
    assert all(np.all(np.isfinite(w)) for w in kept.weights)
    assert int(kept.metadata["meta_refine_iterations"]) == 0


def test_refine_cli_names_bad_inputs(tmp_path, capsys):
    assert main(["--policy", str(ROOT / "policies" / "tracking.networks.msgpack")]) == 2
    assert "pass --preset" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["--policy", str(tmp_path / "empty")]) == 2
    assert "not a training run" in capsys.readouterr().err
    assert main(["--policy", str(tmp_path / "missing.npz"), "--preset", "paper_hover"]) == 2
    assert "missing.npz" in capsys.readouterr().err
    (tmp_path / "garbage.msgpack").write_bytes(np.random.default_rng(0).bytes(64))
    assert main(["--policy", str(tmp_path / "garbage.msgpack"), "--preset", "paper_hover"]) == 2
    assert "garbage.msgpack is not a readable quadjax checkpoint" in capsys.readouterr().err
    assert main(["--policy", str(ROOT / "policies" / "paper_hover.npz"), "--iterations", "0"]) == 2
    assert "--iterations must be >= 1, got 0" in capsys.readouterr().err
    # a config's refine.iterations = 0 means 600 here; asked for on the command line it is an error
    assert main(["--policy", str(ROOT / "policies" / "paper_hover.npz"), "--refine.iterations", "0"]) == 2
    assert "--refine.iterations must be >= 1, got 0" in capsys.readouterr().err
    assert main([]) == 2
    assert "--policy is required" in capsys.readouterr().err
    # the config's fields are tyro flags, checked as the training command checks them
    assert main(["--policy", str(ROOT / "policies" / "paper_hover.npz"), "--refine.envs", "0"]) == 2
    assert "error: refine.envs must be an integer >= 1, got 0" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_info:
        main(["--policy", str(ROOT / "policies" / "paper_hover.npz"), "--refine.lr", "fast"])
    assert exit_info.value.code == 2 and "--refine.lr" in capsys.readouterr().err


def test_refine_cli_says_how_many_steps_it_makes(tmp_path, capsys, monkeypatch):
    """A refinement runs whole chunks (refine.chunk steps per jitted call): the command says how many
    steps it makes, and that it rounded the asked-for number up (the refinement itself is left out)."""
    made = []

    def refine_run(trainer, out, actor, progress, metadata):
        made.append((trainer.config.refine.iterations, trainer.config.refine.chunk))
        return out / "refined_policy.npz"

    monkeypatch.setattr("quadjax.cli.refine.refine_run", refine_run)
    policy = str(ROOT / "policies" / "paper_hover.npz")
    assert main(["--policy", policy, "--iterations", "30", "--refine.chunk", "25", "--out", str(tmp_path)]) == 0
    assert "for 50 steps (--iterations 30 rounded up to whole --refine.chunk 25)" in capsys.readouterr().out
    assert main(["--policy", policy, "--refine.iterations", "50", "--refine.chunk", "25", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "for 50 steps (" in out and "rounded" not in out
    assert made == [(30, 25), (50, 25)]


def test_refine_help_shows_the_presets_values(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["--preset", "tracking", "--help"])
    assert exit_info.value.code == 0
    text = " ".join(capsys.readouterr().out.translate({ord(c): " " for c in "│╭╮╰╯─"}).split())
    assert text.startswith("usage: python -m quadjax refine") and "--policy POLICY" in text
    assert "(default: 1600)" in text.split("--refine.iterations INT")[1].split("--refine.envs")[0]
