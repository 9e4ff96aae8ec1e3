"""Fixed-seed figures that a change of layout must leave bit for bit unchanged.

`python tests/pins.py` recomputes them under the tests' XLA settings and rewrites this
machine's set in tests/data/pins.json (`--default-xla`: under JAX's defaults, as a user's
command runs); tests/test_pins.py recomputes the hover checks and compares, tests/test_refine.py
the short run (whose files its refinement test reads too: one training run for both). The
figures are floats printed by repr, so "equal" means the same bits.

The last bits depend on the CPU's vector instructions: XLA's CPU compiler and OpenBLAS (NumPy's
matmuls, which the exported policy's runtime flies with) vectorise sums to the registers they
choose, and a sum taken in another order rounds differently. The pins are therefore one set per
kind of machine, each compared bit for bit: the short run (XLA) under `machine()`, the architecture
and, on x86-64, the microarchitecture level XLA compiles for (v4 has AVX-512, v3 AVX2 and FMA); the
hover checks (NumPy policies) under `blas_machine()`, the level of the kernel OpenBLAS picked, which
need not be the CPU's (on an AMD EPYC of family 26, with AVX-512, OpenBLAS 0.3.31 picks its AVX2
Haswell kernel: there the short run gives the v4 figures and the hover checks the v3 ones). On a
machine whose set is not recorded the figures are compared to each recorded set to
`UNRECORDED_RTOL`, with a warning that says how to record them."""

from __future__ import annotations

import csv
import json
import math
import os
import platform
import sys
import tempfile
import warnings
from pathlib import Path

PINS = Path(__file__).parent / "data" / "pins.json"
POLICIES = Path(__file__).resolve().parents[1] / "policies"
SHIPPED = ("paper_hover", "tracking", "robust")
SHORT_RUN = {
    "sac.num_envs": 8, "sac.buffer_size": 800, "run.chunk_steps": 20, "sac.updates_per_step": 2,
    "sac.batch_size": 16, "sac.learning_starts": 10, "run.total_steps": 40, "run.checkpoint_every": 1,
    "eval.every": 1, "eval.seeds": 2, "sac.actor_hidden": (16, 16), "sac.critic_hidden": (16, 16, 16),
    "task.episode_length": 30, "run.tensorboard": False, "eval.duration": 6.0, "refine.iterations": 4,
    "refine.chunk": 2, "refine.eval_every": 1, "refine.envs": 4, "refine.horizon": 5, "refine.transient_envs": 2,
    "refine.transient_horizon": 5,
    # Every evaluated iterate also written to refine_policies/ (tests/test_refine.py reads them from
    # this run); no figure depends on it.
    "refine.keep_evaluated": True,
    # One seed on one device, as the pins were recorded (the preset has since trained two, a core each).
    "run.num_seeds": 1, "run.cpu_devices": 1,
    # The SAC recipe these figures were pinned with (one-step returns, plain critics, alpha from 0.1),
    # which the paper_hover preset has since left: the pin keeps proving that computation unchanged.
    "sac.n_step": 1, "sac.critic_layer_norm": False, "sac.init_alpha": 0.1, "eval.stop_on_pass": False,
}
"""A short SAC run with refinement, as dotted overrides of the paper_hover preset."""
HOVER_SEEDS = 4
"""Seeds of the pinned hover checks (the full check flies 100; 4 keep the test short)."""
UNRECORDED_RTOL = 1e-4
"""Relative tolerance on a machine with no recorded set: the x86-64 v3 and v4 sets differ by at
most 3.1e-5 (paper_hover's 40 s hover check, a closed-loop flight that carries rounding on)."""


def machine() -> str:
    """The key of this machine's pins: `platform.machine()`, and on x86-64 its level (x86_64-v4:
    AVX-512 F, BW, DQ and VL; x86_64-v3: AVX2 and FMA), as NumPy's CPU dispatch detects it."""
    arch = platform.machine()
    if arch not in ("x86_64", "AMD64"):
        return arch
    try:  # NumPy's own CPU dispatch table (numpy >= 2)
        from numpy._core._multiarray_umath import __cpu_features__ as has
    except ImportError:  # unknown level: compared to the recorded sets with a tolerance
        return arch

    if all(has.get(f) for f in ("AVX512F", "AVX512BW", "AVX512DQ", "AVX512VL")):
        return "x86_64-v4"
    return "x86_64-v3" if has.get("AVX2") and has.get("FMA3") else "x86_64"


OPENBLAS_LEVELS = {"skylakex": "x86_64-v4", "cooperlake": "x86_64-v4", "sapphirerapids": "x86_64-v4",
                   "haswell": "x86_64-v3", "zen": "x86_64-v3"}
"""The x86-64 level of OpenBLAS's kernels by the core name it reports (its AVX-512 and AVX2 ones)."""


def blas_machine() -> str:
    """The key of the hover checks' pins: the level of the kernel NumPy's OpenBLAS runs here
    (threadpoolctl reads its core name), or the bare architecture when it is not a known one."""
    arch = platform.machine()
    if arch not in ("x86_64", "AMD64"):
        return arch
    from threadpoolctl import threadpool_info

    cores = [str(lib.get("architecture", "")).lower() for lib in threadpool_info()
             if lib.get("internal_api") == "openblas"]
    return OPENBLAS_LEVELS.get(cores[0], arch) if cores else arch


SECTION_MACHINE = {"short_run": machine, "hover_checks": blas_machine}
"""Which key each section's figures are recorded under: what computes them decides their bits."""


def recorded() -> dict[str, dict]:
    """Every recorded set of figures, by machine key (each section under its `SECTION_MACHINE` key)."""
    return json.loads(PINS.read_text())


def check(section: str, got: dict) -> None:
    """Assert that `got` is this machine's pinned `section` bit for bit (the set of its
    `SECTION_MACHINE` key) or, with no set recorded for that key, that it matches a recorded
    set to `UNRECORDED_RTOL` (with a warning)."""
    sets = recorded()
    key = SECTION_MACHINE[section]()
    if key in sets:
        assert got == sets[key][section], f"{section}: not the figures pinned for {key}"
        return
    mismatches = {name: _mismatches(got, figures[section]) for name, figures in sets.items()}
    warnings.warn(f"no pins recorded for this machine ({key}): {section} compared to the recorded sets "
                  f"({', '.join(sets)}) to rtol {UNRECORDED_RTOL}; `python tests/pins.py` records them",
                  stacklevel=2)
    assert any(not m for m in mismatches.values()), f"{section} differs from every recorded set: {mismatches}"


def _mismatches(got, want, path: str = "") -> list[str]:
    """Where `got` and `want` (nested dicts and lists of repr strings) differ beyond
    `UNRECORDED_RTOL`; strings that are not finite floats (counts, flags, nan) must be equal."""
    if isinstance(want, dict):
        if set(got) != set(want):
            return [f"{path}: keys {sorted(set(got) ^ set(want))}"]
        return [m for k in want for m in _mismatches(got[k], want[k], f"{path}/{k}")]
    if isinstance(want, list):
        if len(got) != len(want):
            return [f"{path}: {len(got)} rows, pinned {len(want)}"]
        return [m for i, (g, w) in enumerate(zip(got, want)) for m in _mismatches(g, w, f"{path}[{i}]")]
    if _is_float(want) and _is_float(got):
        close = math.isclose(float(got), float(want), rel_tol=UNRECORDED_RTOL, abs_tol=0.0)
        return [] if close else [f"{path}: {got} != {want}"]
    return [] if got == want else [f"{path}: {got!r} != {want!r}"]


def _is_float(text: str) -> bool:
    """A finite float that is not an integer count ("0.05", "1e-05"; not "20", "nan", "True")."""
    try:
        int(text)
        return False
    except ValueError:
        pass
    try:
        return math.isfinite(float(text))
    except ValueError:
        return False


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open() as f:
        return [{k: v for k, v in row.items() if not _is_timing(k)} for row in csv.DictReader(f)]


def _is_timing(column: str) -> bool:
    """Wall-clock columns differ between runs; everything else is pinned."""
    return "per_s" in column or "time" in column or "seconds" in column


def short_run(run_dir: Path | None = None) -> dict:
    """The metrics and refinement rows of the short run (timings left out), trained into
    `run_dir` (kept, for a test to read the run's files) or a temporary directory."""
    from quadjax.agents.config import load_preset
    from quadjax.runs.training import train

    config = load_preset("paper_hover").with_overrides(SHORT_RUN)
    with tempfile.TemporaryDirectory() as tmp:
        run = train(config, run_dir=run_dir or Path(tmp) / "run", progress=False)
        return {"metrics": _rows(run / "metrics.csv"), "refine": _rows(run / "refine.csv")}


HOVER_CHECK_FIGURES = ("crashes", "max_err_mean", "max_err_worst", "passed", "rmse_mean", "rmse_mean_flown",
                       "rmse_worst", "rmse_worst_flown", "seeds", "success_rate", "threshold", "yaw_rate_mean")
"""The figures of `hover_check` that are pinned: all it returned when the pins were recorded (a figure
added since, such as max_err_worst_flown, is computed from these flights but was never pinned)."""


def hover_checks(seeds: int = HOVER_SEEDS) -> dict:
    """`hover_check` of every shipped policy, its `HOVER_CHECK_FIGURES` (figures as repr strings);
    KeyError if it no longer returns one of them."""
    from quadjax.inference import Policy
    from quadjax.rollout.evaluation import hover_check

    out = {}
    for name in SHIPPED:
        metrics = hover_check(Policy.load(POLICIES / f"{name}.npz"), seeds=seeds)
        out[name] = {k: repr(metrics[k]) for k in HOVER_CHECK_FIGURES}
    return out


def compute() -> dict:
    return {"short_run": short_run(), "hover_checks": hover_checks()}


if __name__ == "__main__":
    if "--default-xla" not in sys.argv:  # the tests' XLA settings (conftest.py), so the test compares like with like
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_backend_optimization_level=0").strip()
    sets = recorded() if PINS.exists() else {}
    for section, figures in compute().items():
        key = SECTION_MACHINE[section]()
        sets.setdefault(key, {})[section] = figures
        print(f"wrote the {key} {section} of {PINS}", file=sys.stderr)
    PINS.write_text(json.dumps(sets, indent=1) + "\n")
