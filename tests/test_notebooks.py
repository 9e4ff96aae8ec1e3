"""Every notebook in notebooks/ runs top to bottom without an error (QUADJAX_NOTEBOOK_SMOKE=1: tiny settings).

The kernels are this test's own interpreter (`sys.executable`), through a kernelspec written for
the test, so the notebooks see exactly the installed quadjax and its pinned stack; they inherit
this process's environment (conftest's XLA flags and compilation cache, MUJOCO_GL). Their time
is almost all JAX compiles, one core each, so the notebooks run side by side (nbclient is
asynchronous: several kernels, one event loop) and each test reports its own notebook. They run
in two waves (`WAVES`): the maneuvers notebook's baseline flight is the program the dynamics
notebook compiles (the same sizes), and a kernel finds it in the compilation cache only once the
other kernel has written it there; side by side, both compiled it.
"""

from __future__ import annotations

import asyncio
import json
import sys
import time
from pathlib import Path

import nbclient  # the [test] extra installs nbclient, nbformat and ipykernel
import nbformat
import pytest

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"
EXPECTED = ("quickstart", "dynamics", "maneuvers")
WAVES = (("quickstart", "dynamics"), ("maneuvers",))
"""The notebooks that run side by side, wave after wave (every one in EXPECTED, once)."""
KERNEL = "quadjax-test"


def test_the_notebooks_are_there():
    assert sorted(p.stem for p in NOTEBOOKS.glob("*.ipynb")) == sorted(EXPECTED)
    assert sorted(name for wave in WAVES for name in wave) == sorted(EXPECTED)


async def _execute_all(clients: dict[str, nbclient.NotebookClient]) -> dict[str, BaseException | None]:
    async def one(client):
        try:
            await client.async_execute()
        except BaseException as err:  # noqa: BLE001 - handed to the notebook's own test
            return err
        return None

    results = {}
    for wave in WAVES:
        results.update(zip(wave, await asyncio.gather(*(one(clients[name]) for name in wave))))
    return results


@pytest.fixture(scope="module")
def executed(tmp_path_factory) -> dict[str, tuple[nbformat.NotebookNode, BaseException | None, float]]:
    """Run every notebook once, concurrently: name -> (executed notebook, its error or None, seconds)."""
    root = tmp_path_factory.mktemp("notebooks")
    spec = root / "jupyter" / "kernels" / KERNEL
    spec.mkdir(parents=True)
    (spec / "kernel.json").write_text(json.dumps({
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": "quadjax tests", "language": "python"}))
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("JUPYTER_PATH", str(root / "jupyter"))
        mp.setenv("QUADJAX_NOTEBOOK_SMOKE", "1")
        mp.setenv("MUJOCO_GL", "egl")
        mp.setenv("TMPDIR", str(root))  # the smoke runs' output folders (tempfile.mkdtemp) go with this test's
        books, clients = {}, {}
        for name in EXPECTED:
            books[name] = nbformat.read(NOTEBOOKS / f"{name}.ipynb", as_version=4)
            cwd = root / name
            cwd.mkdir()
            clients[name] = nbclient.NotebookClient(books[name], kernel_name=KERNEL, timeout=300,
                                                    allow_errors=False, resources={"metadata": {"path": str(cwd)}})
        t0 = time.perf_counter()
        errors = asyncio.run(_execute_all(clients))
        seconds = time.perf_counter() - t0
    return {name: (books[name], errors[name], seconds) for name in EXPECTED}


@pytest.mark.parametrize("name", EXPECTED)
def test_notebook_runs(name, executed):
    nb, error, _ = executed[name]
    first, install = nb.cells[0], nb.cells[1]
    assert first.cell_type == "markdown" and first.source.startswith("# "), "a notebook opens with its title"
    assert install.cell_type == "code" and install.source.startswith("# Install cell"), \
        "the second cell is the notebook's own install cell"
    if error is not None:  # CellExecutionError names the cell and holds its traceback
        raise AssertionError(f"notebooks/{name}.ipynb failed:\n{error}") from error
    codes = [c for c in nb.cells if c.cell_type == "code"]
    assert all(c.get("execution_count") for c in codes), "every code cell ran"
    assert not [o for c in codes for o in c.get("outputs", []) if o.output_type == "error"]
    plots = [c for c in codes if "plt.show()" in c.source]
    assert plots, "the notebook shows figures"
    for cell in plots:  # an inline figure came out of every cell that shows one
        assert any(o.output_type == "display_data" and "image/png" in o.get("data", {})
                   for o in cell.get("outputs", [])), f"no figure from the cell:\n{cell.source[:300]}"
