"""The tutorial notebooks: in sync with their jupytext scripts, stored clean, and runnable.

Each tutorial lives in ``notebooks/`` as a ``.ipynb`` paired with a jupytext
``py:percent`` script. After editing the script, refresh the notebook with
``.venv/bin/jupytext --sync notebooks/*.py`` (it writes no outputs).

The notebooks are executed with ``nbclient`` on the ``python3`` kernel, which
``ipykernel`` (a dependency of ``nbmake`` in the dev extras) installs into the
environment; ``jupyter_client`` launches it with the interpreter running the
tests, so the kernel sees the same environment (checked below). The kernel's
working directory is a temporary directory.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

jupytext = pytest.importorskip("jupytext")
nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

NOTEBOOK_DIR = Path(__file__).resolve().parents[1] / "notebooks"
NOTEBOOKS = sorted(p.stem for p in NOTEBOOK_DIR.glob("*.ipynb"))
SYNC_HINT = "run `.venv/bin/jupytext --sync notebooks/*.py`"


def _cells(notebook) -> list[tuple[str, str]]:
    return [(cell.cell_type, cell.source) for cell in notebook.cells]


def test_notebooks_are_paired():
    scripts = sorted(p.stem for p in NOTEBOOK_DIR.glob("*.py"))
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


@pytest.mark.parametrize("name", NOTEBOOKS)
def test_notebook_runs(name, tmp_path, monkeypatch):
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    notebook = nbformat.read(NOTEBOOK_DIR / f"{name}.ipynb", as_version=4)
    # first, which interpreter the kernel runs: it must be this environment's
    probe = nbformat.v4.new_code_cell("import sys\nprint(sys.prefix)")
    notebook.cells.insert(0, probe)
    client = nbclient.NotebookClient(
        notebook,
        timeout=300,
        kernel_name="python3",
        resources={"metadata": {"path": str(tmp_path)}},
    )
    client.execute()  # raises CellExecutionError with the failing cell's traceback
    kernel_prefix = "".join(out.get("text", "") for out in probe.outputs).strip()
    assert Path(kernel_prefix).resolve() == Path(sys.prefix).resolve(), (
        f"the notebook ran in {kernel_prefix}, not in this environment ({sys.prefix})"
    )
