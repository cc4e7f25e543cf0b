"""The tutorial notebooks: in sync with their jupytext scripts, stored clean, and runnable.

Each tutorial lives in ``notebooks/`` as a ``.ipynb`` paired with a jupytext
``py:percent`` script. After editing the script, refresh the notebook with
``.venv/bin/jupytext --sync notebooks/*.py`` (it writes no outputs).

The notebooks are executed with ``nbclient`` on the ``python3`` kernel, which
``ipykernel`` (a dependency of ``nbmake`` in the dev extras) installs into the
environment; ``jupyter_client`` launches it with the interpreter running the
tests, so the kernel sees the same environment and imports the same
``torchrl_demorl`` (both checked below). The kernel's working directory is a
temporary directory. With ``CI`` set, the notebooks run a reduced budget.

Readers see the outputs in ``notebooks/rendered/`` (markdown + PNG figures),
written by ``python notebooks/render.py`` (``make notebooks``); the last tests
check that those copies are in sync with the scripts.
"""

from __future__ import annotations

import re
import sys
import time
from pathlib import Path

import pytest

jupytext = pytest.importorskip("jupytext")
nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

import torchrl_demorl  # noqa: E402  (the kernel must import this same package)

NOTEBOOK_DIR = Path(__file__).resolve().parents[1] / "notebooks"
RENDERED_DIR = NOTEBOOK_DIR / "rendered"
NOTEBOOKS = sorted(p.stem for p in NOTEBOOK_DIR.glob("*.ipynb"))
SYNC_HINT = "run `.venv/bin/jupytext --sync notebooks/[0-9]*.py`"
RENDER_HINT = "run `make notebooks` (python notebooks/render.py) and commit notebooks/rendered/"
# Figures each notebook must produce (matplotlib's inline PNGs), in its order.
EXPECTED_FIGURES = {
    "01_dmd_mpc_pendulum": 3,  # swing-up, planners at equal evaluations, plan vs policy
    "02_world_model_and_planning": 3,  # open-loop predictions, std/alpha sweep, termination
    "03_composing_m_demorl": 2,  # learning curves, true gain per round
    "04_robot_leg_learns_to_track": 2,  # PD foot path + error, PD vs SAC paths + SAC's error
}


def _cells(notebook) -> list[tuple[str, str]]:
    return [(cell.cell_type, cell.source) for cell in notebook.cells]


def test_notebooks_are_paired():
    scripts = sorted(p.stem for p in NOTEBOOK_DIR.glob("[0-9][0-9]_*.py"))
    assert NOTEBOOKS, f"no notebooks found in {NOTEBOOK_DIR}"
    assert scripts == NOTEBOOKS, "every notebook needs its py:percent script and vice versa"


@pytest.mark.parametrize("name", NOTEBOOKS)
def test_notebook_in_sync_with_script(name):
    script = jupytext.read(NOTEBOOK_DIR / f"{name}.py", fmt="py:percent")
    notebook = nbformat.read(NOTEBOOK_DIR / f"{name}.ipynb", as_version=4)
    nbformat.validate(notebook)
    assert "py:percent" in notebook.metadata.get("jupytext", {}).get("formats", ""), SYNC_HINT
    assert _cells(notebook) == _cells(script), f"{name}.ipynb differs from {name}.py: {SYNC_HINT}"
    for cell in notebook.cells:
        if cell.cell_type == "code":
            assert cell.outputs == [] and cell.execution_count is None, (
                f"{name}.ipynb is stored with outputs; clear them ({SYNC_HINT} does)"
            )


def test_every_notebook_has_expected_figures():
    assert sorted(EXPECTED_FIGURES) == NOTEBOOKS


@pytest.mark.parametrize("name", NOTEBOOKS)
def test_notebook_runs(name, tmp_path, monkeypatch, record_property):
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    monkeypatch.setenv("RL_LOGGING_LEVEL", "WARNING")
    monkeypatch.delenv("MPLBACKEND", raising=False)  # the kernel's inline backend makes PNGs
    notebook = nbformat.read(NOTEBOOK_DIR / f"{name}.ipynb", as_version=4)
    # first, which interpreter and package the kernel runs: this environment's, this tree's
    probe = nbformat.v4.new_code_cell(
        "import sys, torchrl_demorl\nprint(sys.prefix)\nprint(torchrl_demorl.__file__)"
    )
    notebook.cells.insert(0, probe)
    client = nbclient.NotebookClient(
        notebook,
        timeout=600,
        kernel_name="python3",
        resources={"metadata": {"path": str(tmp_path)}},
    )
    start = time.perf_counter()
    client.execute()  # raises CellExecutionError with the failing cell's traceback
    seconds = time.perf_counter() - start
    record_property("seconds", round(seconds, 1))
    print(f"{name} executed in {seconds:.1f} s")
    kernel_prefix, kernel_package = (
        "".join(out.get("text", "") for out in probe.outputs).strip().splitlines()
    )
    assert Path(kernel_prefix).resolve() == Path(sys.prefix).resolve(), (
        f"the notebook ran in {kernel_prefix}, not in this environment ({sys.prefix})"
    )
    assert Path(kernel_package).resolve() == Path(torchrl_demorl.__file__).resolve(), (
        f"the kernel imported {kernel_package}, not {torchrl_demorl.__file__}: set PYTHONPATH"
    )
    pictures = [
        out
        for cell in notebook.cells
        if cell.cell_type == "code"
        for out in cell.outputs
        if "image/png" in out.get("data", {})
    ]
    assert len(pictures) == EXPECTED_FIGURES[name], (
        f"{name} produced {len(pictures)} figures, expected {EXPECTED_FIGURES[name]}"
    )


def _rendered(name: str) -> str:
    path = RENDERED_DIR / f"{name}.md"
    assert path.exists(), f"{path} is missing: {RENDER_HINT}"
    return path.read_text()


@pytest.mark.parametrize("name", NOTEBOOKS)
def test_rendered_copy_in_sync_with_script(name):
    script = jupytext.read(NOTEBOOK_DIR / f"{name}.py", fmt="py:percent")
    rendered = _rendered(name)
    code_blocks = re.findall(r"^```python\n(.*?)\n```$", rendered, flags=re.S | re.M)
    code_cells = [c.source.rstrip("\n") for c in script.cells if c.cell_type == "code"]
    assert code_blocks == code_cells, (
        f"rendered/{name}.md has other code than {name}.py: {RENDER_HINT}"
    )
    for cell in script.cells:
        if cell.cell_type == "markdown":
            assert cell.source.rstrip() in rendered, (
                f"rendered/{name}.md lacks a markdown cell of {name}.py: {RENDER_HINT}"
            )


@pytest.mark.parametrize("name", NOTEBOOKS)
def test_rendered_copy_has_its_figures(name):
    links = re.findall(r"!\[[^\]]*\]\(([^)]+\.png)\)", _rendered(name))
    assert len(links) == EXPECTED_FIGURES[name], f"rendered/{name}.md: {RENDER_HINT}"
    for link in links:
        path = RENDERED_DIR / link
        assert path.exists() and path.stat().st_size > 1000, f"{path} missing: {RENDER_HINT}"
    assert "Traceback" not in _rendered(name)
