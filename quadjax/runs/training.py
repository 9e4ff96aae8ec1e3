"""The host training loop: `train()` trains (or resumes) a SAC policy into a run directory,
evaluating, checkpointing and exporting between jitted chunks, and `refine_run()` refines a
policy through the simulator into one. The command is `python -m quadjax.train`
(`quadjax.cli.train`).

Each run writes to its own directory: `config.json` (the resolved config),
`metrics.csv` (one row per chunk: the chunk's counts and times, the trainer's chunk metrics
by name, the reward's terms `reward_*` among them, and every evaluation's figures; a column
appears when a metric does), TensorBoard events in `tb/` (the same names), PNG plots of
the training curves, `checkpoint.msgpack` (atomic, the whole training state)
`policy.npz` (the exported policy, SPEC section 6, at the last checkpoint) and
`best_policy.npz` (the policy of the best evaluation so far: fewest crashes,
then lowest worst-seed rmse; SAC's policies fluctuate from one evaluation to
the next) with its networks in `best_networks.msgpack` (a warm start for
another run: `run.init_from`), and with `refine.iterations > 0`
`refined_policy.npz` (that policy refined through the simulator,
`quadjax.agents.refine`: the one to fly) with its log `refine.csv`. A run killed at any
moment resumes from its last checkpoint (`train(run_dir=..., resume=True)`, or
`--resume`), with nothing lost or duplicated in `metrics.csv`. A checkpoint's files are
written by a background thread (`quadjax.runs.background`) while the next chunk runs; the
run waits for them before it refines or returns, also after an error or an interrupt.
"""

from __future__ import annotations

import csv
import importlib.util
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import numpy as np
import tqdm.auto
import tqdm.std
from flax import serialization
from jax.sharding import NamedSharding, PartitionSpec

from quadjax.agents.config import DEFAULT_PRESET, TrainConfig, load_preset
from quadjax.agents.refine import trainer_refiner
from quadjax.agents.sac.trainer import Trainer, all_finite, describe_throughput, make_trainer
from quadjax.policy.export import export_policy
from quadjax.runs import distributed
from quadjax.runs.background import BackgroundWriter, host_snapshot
from quadjax.runs.checkpoint import load_checkpoint, save_checkpoint, save_networks, warm_start
from quadjax.runs.plots import plot_rows

__all__ = ["train", "refine_run", "refine_steps", "passes", "TrainingDiverged"]


class TrainingDiverged(RuntimeError):
    """A loss or parameter became NaN or inf; the last good checkpoint is kept."""


def progress_bar_class() -> type:
    """The progress bar a run draws: tqdm's notebook bar in Jupyter when ipywidgets is there to
    draw it, else the text bar (without ipywidgets the notebook bar warns "IProgress not found"
    and prints its updates as lines)."""
    if importlib.util.find_spec("ipywidgets") is None:
        return tqdm.std.tqdm
    return tqdm.auto.tqdm


def _run_dir(config: TrainConfig) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    base = Path(config.run.run_root) / f"{config.run.name}-seed{config.run.seed}-{stamp}"
    path, i = base, 1
    while path.exists():
        path, i = Path(f"{base}-{i}"), i + 1
    return path


def _read_log(path: Path, before_chunk: int | None = None) -> tuple[list[str], list[dict]]:
    """A CSV log's columns and rows (those of chunks before `before_chunk`, if given)."""
    if not path.exists():
        return [], []
    with path.open() as f:
        reader = csv.DictReader(f)
        rows = [row for row in reader if before_chunk is None or int(row["chunk"]) < before_chunk]
        return list(reader.fieldnames or []), rows


def _read_rows(path: Path, before_chunk: int) -> list[dict]:
    return _read_log(path, before_chunk)[1]


def _columns(rows: list[dict], fields: list[str] | None = None) -> list[str]:
    """`fields`, then every other key of `rows` in the order they first appear."""
    out = list(fields or [])
    for row in rows:
        out += [k for k in row if k not in out]
    return out


def _write_rows(path: Path, rows: list[dict], fields: list[str] | None = None) -> None:
    """Rewrite a CSV log whole, atomically (temp file, then rename); its columns are `fields`
    and then every other key of `rows` (a row without one leaves it empty)."""
    fields = _columns(rows, fields)
    tmp = path.with_suffix(".csv.tmp")
    with tmp.open("w", newline="") as f:
        if fields:
            writer = csv.DictWriter(f, fieldnames=fields)
            writer.writeheader()
            writer.writerows(rows)
    tmp.replace(path)


def _append_row(path: Path, row: dict) -> None:
    """Append `row` to a CSV log; a metric the log has no column for yet adds one (the log is rewritten)."""
    fields, rows = _read_log(path) if path.exists() else ([], [])
    if not fields or any(k not in fields for k in row):
        _write_rows(path, [*rows, row], fields)
        return
    with path.open("a", newline="") as f:
        csv.DictWriter(f, fieldnames=fields).writerow(row)


def _evaluation(row: dict) -> dict:
    """The evaluation's figures of a log row (the evaluator names them `eval_*`)."""
    return {k: v for k, v in row.items() if k.startswith("eval_")}


def _rank(row: dict) -> tuple[float, float, float]:
    """Order of evaluations, best first: fewest crashes, then lowest worst-seed rmse (inf
    when a seed crashed), then highest return."""
    return (float(row["eval_crashes"]), float(row["eval_rmse_worst"]), -float(row["eval_return"]))


def passes(row: dict, config: TrainConfig) -> bool:
    """Whether an evaluated log row passes: no crash and worst-seed rmse <= eval.pass_rmse."""
    try:
        return float(row["eval_crashes"]) == 0 and float(row["eval_rmse_worst"]) <= config.eval.pass_rmse
    except (KeyError, TypeError, ValueError):  # no evaluation in this row
        return False


def _is_better(row: dict, best: dict | None) -> bool:
    """Whether an evaluated row beats `best` (None: any evaluated row does), by `_rank`."""
    try:
        rank = _rank(row)
    except (KeyError, TypeError, ValueError):  # no evaluation in this row
        return False
    if any(math.isnan(x) for x in rank):
        return False
    return best is None or rank < _rank(best)


def _chunk_row(metrics: dict) -> tuple[dict, int, int]:
    """A chunk's metrics as log values, its first non-finite update (-1: none) and the population
    member it came from; a population's figures are means over members (counts: sums)."""
    first_bad = np.asarray(metrics.pop("first_bad_update")).reshape(-1)
    bad_member = int(np.argmax(first_bad >= 0))
    row = {}
    for key, value in metrics.items():
        value = np.asarray(value)
        row[key] = (value.sum() if np.issubdtype(value.dtype, np.integer) else np.nanmean(value) if
                    np.any(np.isfinite(value)) else value.reshape(-1)[0]).item()
    bad = first_bad[bad_member]
    return row, int(bad), bad_member


def _member_view(trainer, state, member: int) -> Any:
    """A population state's learner `member` (its networks and counters, not its envs or buffer):
    what exports and warm-start files read."""
    return state.replace(replicated=trainer.member(state.replicated, member), local=None)


def _evaluate(trainer, state, key: jax.Array, row: dict, population_log: Path | None) -> int:
    """Evaluate the policy of `state` into `row` (its `eval_*` figures); returns the member whose
    figures they are. A population evaluates every member on the same starts, keeps the best one's
    figures with its index (`eval_member`) and the number of passing members (`eval_members_passed`),
    and appends every member's figures to `population_log` (population.csv; None: not written)."""
    params = trainer.policy_params(state)
    if trainer.population == 1:
        row.update({k: float(v) for k, v in jax.device_get(trainer.evaluate(params, key)).items()})
        return 0
    figures = jax.device_get(trainer.evaluate_members(params, key))
    members = [{"chunk": row["chunk"], "member": m, "seed": trainer.config.run.seed + m,
                **{k: float(v[m]) for k, v in figures.items()}} for m in range(trainer.population)]
    for member in members if population_log is not None else ():
        _append_row(population_log, member)
    best = min(members, key=_rank)
    row.update({**_evaluation(best), "eval_member": best["member"],
                "eval_members_passed": sum(passes(m, trainer.config) for m in members)})
    return best["member"]


def pool_evaluations(evaluations: list[dict]) -> dict:
    """Evaluations on equal numbers of starts as one evaluation of all of their starts: crash
    counts summed, worst-seed figures the largest, the others (means) averaged."""
    def pooled(key: str) -> float:
        values = [float(e[key]) for e in evaluations]
        if key.endswith("crashes"):
            return sum(values)
        return max(values) if key.endswith("worst") else sum(values) / len(values)
    return {key: pooled(key) for key in evaluations[0]}


def _confirm(evaluate: Callable[[jax.Array], dict], key: jax.Array, row: dict, config: TrainConfig,
             collective: bool = True) -> None:
    """eval.confirm's second look: when `row`'s evaluation passes (and eval.stop_on_pass would stop
    there), fly `evaluate(key)` on eval.confirm more sets of new starts and make `row`'s figures
    those of every start flown (`eval_starts`). `collective`: every process flies them (process 0 decides)."""
    row["eval_starts"] = config.eval.seeds
    if not (config.eval.stop_on_pass and config.eval.confirm):
        return
    if not (distributed.agree(passes(row, config)) if collective else passes(row, config)):
        return
    more = [evaluate(jax.random.fold_in(key, i + 1)) for i in range(config.eval.confirm)]
    row.update(pool_evaluations([{k: row[k] for k in more[0]}, *more]))
    row["eval_starts"] = config.eval.seeds * (1 + config.eval.confirm)


def _member_evaluator(trainer, state, member: int) -> Callable[[jax.Array], dict]:
    """evaluate(key): the `eval_*` figures of `state`'s policy (a population's `member`) on the
    starts drawn from key, through the evaluator the run compiled already."""
    params = trainer.policy_params(state)
    if trainer.population == 1:
        return lambda key: {k: float(v) for k, v in jax.device_get(trainer.evaluate(params, key)).items()}
    return lambda key: {k: float(v[member]) for k, v in
                        jax.device_get(trainer.evaluate_members(params, key)).items()}


def _latest_member(rows: list[dict]) -> int:
    """The population member of the latest evaluation in `rows` (0 before any, or for a single learner)."""
    for r in reversed(rows):
        if r.get("eval_member") not in (None, ""):
            return int(float(r["eval_member"]))
    return 0


def _export(trainer, state, path: Path, extra: dict, actor_params: Any = None) -> None:
    """Export the policy of `state` (or the given actor parameters) with the run's metadata."""
    params = trainer.env.params
    actor_params = trainer.policy_params(state) if actor_params is None else actor_params
    export_policy(path, actor_params, trainer.obs_mean, trainer.obs_std,
                  action_scale=trainer.env.config.action_scale, w_max=float(params.w_max),
                  u_hover=float(params.u_hover), preset=trainer.config.vehicle.preset,
                  metadata={**trainer.config.policy_metadata(), **extra})


def train(config: TrainConfig | None = None, run_dir: str | Path | None = None, resume: bool = False,
          progress: bool = True, stop_after_chunks: int | None = None) -> Path:
    """Run (or resume) training; returns the run directory.

    `resume=True` continues the run in `run_dir` from its checkpoint (its own
    config.json is used). `stop_after_chunks` ends the call early (for tests
    and for splitting long runs); the run can be resumed later.

    `run.cpu_devices` splits the CPU only where nothing has run on it yet: the command line
    does it, a notebook calls `quadjax.runs.distributed.use_cpu_devices` before any JAX work
    (else the population's seeds share one device). A pipeline preset (`robust`, `tracking`)
    is run by `quadjax.runs.pipeline.run_pipeline`, not by this.

    In a multi-process run (`quadjax.runs.distributed.initialize` first) every process calls
    this with the same arguments and `run_dir`; process 0 writes the run directory and does
    the refinement, the others train with it and return when SAC ends."""
    if resume:
        if run_dir is None:
            raise ValueError("resume needs the run directory")
        run_dir = Path(run_dir)
        if not (run_dir / "config.json").exists():
            raise ValueError(f"{run_dir} is not a quadjax run directory (no config.json)")
        config = TrainConfig.load(run_dir / "config.json")
    else:
        config = config or load_preset(DEFAULT_PRESET)
    trainer = make_trainer(config)  # validates the config before compiling anything
    main = distributed.is_main()
    if run_dir is None and distributed.process_count() > 1:
        raise ValueError("a multi-process run needs its run directory (--run-dir), the same in every process")
    run_dir = Path(run_dir) if run_dir is not None else _run_dir(config)
    ckpt_path, csv_path = run_dir / "checkpoint.msgpack", run_dir / "metrics.csv"
    best_path = run_dir / "best_policy.npz"

    start_chunk = 0
    if resume and ckpt_path.exists():
        # The checkpoint holds the whole state; its shapes and shardings come from tracing `init`,
        # which is neither compiled nor run (no throwaway replay buffer beside the restored one).
        like = jax.eval_shape(trainer.init, trainer.initial_key())
        restored, start_chunk = load_checkpoint(ckpt_path, like)
        state = distributed.to_devices(restored, like)
        for log in (csv_path, run_dir / "population.csv"):  # drop rows the checkpoint does not cover
            if log.exists() and main:
                fields, kept = _read_log(log, start_chunk)
                _write_rows(log, kept, fields)
    else:
        state = trainer.init(trainer.initial_key())
        if resume:  # a run killed before its first checkpoint starts over
            if main:
                _write_rows(csv_path, [])
        else:
            if config.run.init_from:
                state = warm_start(state, config.run.init_from)  # fails before the run directory exists
            if main:
                run_dir.mkdir(parents=True, exist_ok=False)
                config.save(run_dir / "config.json")

    tb = None
    if config.run.tensorboard and main:
        from tensorboardX import SummaryWriter
        tb = SummaryWriter(str(run_dir / "tb"), purge_step=start_chunk * config.run.chunk_steps or None)

    bar = None
    if progress and main:
        bar_class, env_steps_per_chunk = progress_bar_class(), config.run.chunk_steps * config.sac.num_envs
        bar = bar_class(total=config.num_chunks * env_steps_per_chunk, initial=start_chunk * env_steps_per_chunk,
                        unit="step", unit_scale=True, dynamic_ncols=True, desc=config.run.name)
    rows = _read_rows(csv_path, start_chunk)
    best = None
    for previous in rows:
        best = previous if _is_better(previous, best) else best
    # With eval.stop_on_pass SAC ends at its first passing evaluation (a resumed run that got there goes on
    # to the refinement).
    sac_done = config.eval.stop_on_pass and any(passes(previous, config) for previous in rows)
    latest_member = _latest_member(rows)
    t_start = time.perf_counter()
    elapsed_before = float(rows[-1]["wall_time_s"]) if rows else 0.0
    end_chunk = config.num_chunks if stop_after_chunks is None else min(config.num_chunks,
                                                                        start_chunk + stop_after_chunks)
    eval_key = jax.random.PRNGKey(config.run.seed + 1_000_003)
    run_chunk = trainer.chunk
    if distributed.process_count() > 1 and not sac_done:  # compiled before the processes meet (see distributed)
        run_chunk = trainer.compiled_chunk(state)
    writer = BackgroundWriter()  # checkpoints, the latest policy and the curves, written beside the next chunk
    try:
        for chunk in range(start_chunk, start_chunk if sac_done else end_chunk):
            distributed.barrier("chunk")
            t0 = time.perf_counter()
            state, metrics = run_chunk(state)
            metrics, first_bad, bad_member = _chunk_row(jax.device_get(metrics))
            seconds = time.perf_counter() - t0
            rep = trainer.member(state.replicated, 0)  # the counters: every member steps together
            if first_bad >= 0:
                who = f"population member {bad_member} (seed {config.run.seed + bad_member}): " if (
                    trainer.population > 1) else ""
                raise TrainingDiverged(
                    f"{who}non-finite loss or parameter at gradient update {first_bad} "
                    f"(chunk {chunk}, env steps {chunk * config.run.chunk_steps}-"
                    f"{(chunk + 1) * config.run.chunk_steps}); "
                    f"training stopped, the last good checkpoint is kept at {ckpt_path}")
            row: dict[str, Any] = {
                "chunk": chunk, "env_steps": int(rep.env_steps),
                "transitions": int(rep.env_steps) * config.sac.num_envs, "updates": int(rep.updates),
                "wall_time_s": round(elapsed_before + time.perf_counter() - t_start, 3),
                **metrics, **describe_throughput(config, seconds),
            }
            last = chunk == config.num_chunks - 1
            evaluated = False
            if config.eval.every and ((chunk + 1) % config.eval.every == 0 or last):
                evaluated = True
                chunk_key = jax.random.fold_in(eval_key, chunk)
                member = latest_member = _evaluate(trainer, state, chunk_key, row,
                                                   run_dir / "population.csv" if main else None)
                _confirm(_member_evaluator(trainer, state, member), chunk_key, row, config)
                if _is_better(row, best):
                    best = row
                    if main:
                        _export(trainer, _member_view(trainer, state, member), best_path,
                                {"env_steps": int(rep.env_steps), "updates": int(rep.updates),
                                 "seed": config.run.seed + member, **_evaluation(row)})
                        # warm start: --run.init-from
                        save_networks(run_dir / "best_networks.msgpack", _member_view(trainer, state, member))
            # Every process leaves together, on process 0's evaluation.
            sac_done = distributed.agree(evaluated and config.eval.stop_on_pass and passes(row, config))
            last = last or sac_done
            if main:
                _append_row(csv_path, row)
                rows.append(row)
            if tb is not None:
                for key, value in row.items():
                    if key != "chunk" and value is not None and math.isfinite(float(value)):
                        tb.add_scalar(key, float(value), int(rep.env_steps))
            if bar is not None:
                bar.update(config.run.chunk_steps * config.sac.num_envs)
                bar.set_postfix(ret=f"{row['episode_return']:.1f}", alpha=f"{row['alpha']:.3f}",
                                upd_s=f"{row['updates_per_s']:.0f}")
            if (chunk + 1) % config.run.checkpoint_every == 0 or last or chunk + 1 == end_chunk:
                host = distributed.host_copy(state)  # every process takes part in gathering the shards
                if main:
                    writer.submit(_save_run_files, trainer, run_dir, host_snapshot(host), chunk + 1, latest_member,
                                  list(rows))
                del host
            if sac_done:
                if bar is not None:  # the bar stops short of the run's budget: say why
                    bar.write(f"{config.run.name}: passed at {int(rep.updates)} updates (no crash, worst-seed rmse "
                              f"{float(row['eval_rmse_worst']):.3f} m <= eval.pass_rmse = {config.eval.pass_rmse} m): "
                              "SAC stops here (eval.stop_on_pass)", file=sys.stderr)
                break
        writer.close()  # the run's files are whole before the refinement starts
        if bar is not None:
            bar.close()
            bar = None
        if (sac_done or end_chunk == config.num_chunks) and config.refine.iterations > 0 and main:
            best_actor = _best_actor(run_dir, trainer, state) if best is not None else None
            counters = trainer.member(state.replicated, 0)
            source = best if best is not None else {"env_steps": int(counters.env_steps),
                                                    "updates": int(counters.updates)}
            last_actor = trainer.member(trainer.policy_params(state), 0)
            reuse = trainer.population > 1 and distributed.process_count() == 1
            refine_run(trainer, run_dir, last_actor if best_actor is None else best_actor,
                       progress=progress, metadata={"env_steps": int(source["env_steps"]),
                                                    "updates": int(source["updates"])},
                       population_shardings=jax.tree.map(lambda x: x.sharding, trainer.policy_params(state))
                       if reuse else None)
    except KeyboardInterrupt:
        print(f"\ninterrupted; resume with: python -m quadjax.train --resume {run_dir}", file=sys.stderr)
        raise
    finally:
        writer.close()  # also on an error or an interrupt: the last checkpoint is written whole
        if bar is not None:
            bar.close()
        if tb is not None:
            tb.close()
    return run_dir


def _save_run_files(trainer, run_dir: Path, host: Any, next_chunk: int, latest_member: int,
                    rows: list[dict]) -> None:
    """A checkpoint's files (in `BackgroundWriter`'s thread): `checkpoint.msgpack` of the host
    state `host`, the latest evaluated member's `policy.npz` (and snapshot), and the curves of `rows`."""
    save_checkpoint(run_dir / "checkpoint.msgpack", host, next_chunk)
    rep = trainer.member(host.replicated, 0)
    counts = {"env_steps": int(rep.env_steps), "updates": int(rep.updates)}
    latest = _member_view(trainer, host, latest_member)  # a population's latest evaluated member
    _export(trainer, latest, run_dir / "policy.npz", counts)
    if trainer.config.run.policy_snapshots:
        _export(trainer, latest, run_dir / "policies" / f"{counts['env_steps']:08d}.npz", counts)
    plot_rows(rows, run_dir / "training_curves.png")


def _best_actor(run_dir: Path, trainer, state) -> Any:
    """The exported actor of the best evaluation (best_networks.msgpack), shaped like `state`'s."""
    saved = serialization.msgpack_restore((run_dir / "best_networks.msgpack").read_bytes())["state"]["replicated"]
    template = jax.device_get(trainer.member(trainer.policy_params(state), 0))
    field = "actor_average" if "actor_average" in saved else "actor"
    return serialization.from_state_dict(template, saved[field])


def refine_steps(iterations: int, chunk: int) -> int:
    """The refinement steps `refine_run` makes when asked for `iterations`: whole chunks of `chunk`
    (`refine.chunk` steps are one jitted call)."""
    return math.ceil(iterations / chunk) * chunk


def refine_run(trainer: Trainer, run_dir: Path, actor_params: Any, progress: bool = True,
               iterations: int | None = None, metadata: dict | None = None,
               population_shardings: Any = None) -> Path:
    """Refine `actor_params` through the simulator (`quadjax.agents.refine`), evaluating every
    `refine.eval_every` chunks on one fixed set of seeds; writes `refine.csv` and
    `refined_policy.npz`: the best evaluation (fewest crashes, then lowest worst-seed rmse),
    the starting policy included, so refining never exports a worse-evaluated policy; and
    `refine_last_policy.npz`, the last iterate (on a task where some evaluation vehicles
    cannot be saved, the crash count stalls and the best stays early: judge the last one with
    `quadjax.report.scenarios`); with `refine.keep_evaluated`, every evaluated iterate in
    `refine_policies/`. `metadata`
    (for example the SAC counts of the starting policy) goes into the exported file.
    `population_shardings`: for a population trained in this process, the shardings of its policy
    parameters, to evaluate through the population's compiled evaluator. Returns the policy's path."""
    config = trainer.config
    iterations = config.refine.iterations if iterations is None else iterations
    eval_key = jax.random.PRNGKey(config.run.seed + 2_000_003)  # the same seeds for every evaluation
    csv_path, out = run_dir / "refine.csv", run_dir / "refined_policy.npz"
    # SAC's evaluations took the actor replicated over the trainer's devices: placed the same way, the
    # refinement's run the evaluator SAC compiled (a restored or refined actor would be another program).
    # A population's SAC compiled only its members' evaluator: given the shardings its parameters had
    # (`population_shardings`), every member flies the one actor there (the figures of member 0), which
    # spares compiling a one-learner evaluator.
    # With several processes the refinement runs on process 0 alone, off the shared mesh.
    as_members = population_shardings is not None
    placement = NamedSharding(trainer.mesh, PartitionSpec()) if distributed.process_count() == 1 else None

    def evaluate(params) -> dict:
        """The `eval_*` figures of `params` on the refinement's seeds (eval.confirm's more when it passes)."""
        if as_members:
            params = jax.device_put(jax.tree.map(lambda x: np.broadcast_to(x, (trainer.population, *np.shape(x))),
                                                 jax.device_get(params)), population_shardings)
        elif placement is not None:
            params = jax.device_put(params, placement)

        def fly(key: jax.Array) -> dict:
            if as_members:
                return {k: float(v[0]) for k, v in jax.device_get(trainer.evaluate_members(params, key)).items()}
            return {k: float(v) for k, v in jax.device_get(trainer.evaluate(params, key)).items()}

        row = fly(eval_key)
        _confirm(fly, eval_key, row, config, collective=False)
        return row

    def export(path: Path, row: dict, params: Any) -> None:
        """`params` as a policy file whose metadata is `row`'s iteration and evaluation."""
        _export(trainer, None, path, {**(metadata or {}), "refine_iterations": int(row["iteration"]),
                                      **_evaluation(row)}, actor_params=params)

    t0 = time.perf_counter()
    best = {"iteration": 0, "wall_time_s": 0.0, **evaluate(actor_params)}
    best_params, rows = actor_params, [best]
    n_chunks = refine_steps(iterations, config.refine.chunk) // config.refine.chunk
    _write_rows(csv_path, rows, ["iteration", "wall_time_s"])
    if config.eval.stop_on_pass and passes(best, config):
        n_chunks = 0  # the starting policy passes already: nothing to refine, nothing to compile
    if n_chunks:
        refiner = trainer_refiner(trainer)
        state = refiner.init(actor_params, jax.random.PRNGKey(config.run.seed + 3_000_017))
    bar = None
    if progress:
        bar = progress_bar_class()(total=n_chunks * config.refine.chunk, unit="it", dynamic_ncols=True,
                                   desc=f"{config.run.name} refine")
    try:
        for c in range(n_chunks):
            state, metrics = refiner.chunk(state)
            row: dict[str, Any] = {"iteration": int(state.iterations), **{k: float(v) for k, v in
                                                                           jax.device_get(metrics).items()}}
            # A non-finite actor flies nothing but crashes, whose steps the loss leaves out: check both.
            if not (math.isfinite(row["loss"]) and bool(all_finite(state.actor))):
                export(out, best, best_params)
                raise TrainingDiverged(f"refinement became non-finite (loss {row['loss']} or the actor's "
                                       f"parameters) by iteration {row['iteration']}; {out} holds its best "
                                       f"evaluation before that (iteration {best['iteration']})")
            if (c + 1) % config.refine.eval_every == 0 or c == n_chunks - 1:
                row.update(evaluate(state.actor))
                if config.refine.keep_evaluated:
                    (run_dir / "refine_policies").mkdir(exist_ok=True)
                    export(run_dir / "refine_policies" / f"iteration_{row['iteration']}.npz", row,
                           jax.device_get(state.actor))
                if _is_better(row, best):
                    best, best_params = row, jax.device_get(state.actor)
            row["wall_time_s"] = round(time.perf_counter() - t0, 3)
            rows.append(row)
            _write_rows(csv_path, rows, ["iteration", "wall_time_s"])  # an interrupted refinement keeps its log
            if config.eval.stop_on_pass and passes(best, config):
                break
            if bar is not None:
                bar.update(config.refine.chunk)
                bar.set_postfix(err=f"{math.sqrt(row['squared_error']):.3f}m",
                                best=f"{best['eval_rmse_worst']:.3f}m")
    finally:
        if bar is not None:
            bar.close()
    if best["eval_crashes"] > 0:
        print(f"warning: every evaluation during refinement crashed; {out} holds the one with fewest crashes "
              f"({best['eval_crashes']:g} of {best['eval_starts']:g}, iteration {best['iteration']})", file=sys.stderr)
    export(out, best, best_params)
    export(run_dir / "refine_last_policy.npz", rows[-1], jax.device_get(state.actor if n_chunks else actor_params))
    return out

