"""The research notebooks run top to bottom (small settings) and are committed without outputs.

With ``VGJAX_EXECUTED_NOTEBOOKS=DIR`` the executed notebooks are written to ``DIR``, where
``docs/build.py`` takes them for the documentation site instead of executing them again."""

import os

from pathlib import Path

import nbformat
import pytest

NOTEBOOKS = sorted((Path(__file__).parent.parent / "notebooks").glob("*.ipynb"))


def test_there_are_notebooks():
    assert len(NOTEBOOKS) >= 5


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_committed_without_outputs(path):
    book = nbformat.read(path, as_version=4)
    for cell in book.cells:
        if cell.cell_type == "code":
            assert not cell.outputs and cell.execution_count is None, f"{path.name}: strip the outputs"


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_runs(path, monkeypatch):
    from nbclient import NotebookClient

    monkeypatch.setenv("VGJAX_NOTEBOOK_QUICK", "1")
    monkeypatch.delenv("MPLBACKEND", raising=False)  # the kernel's inline backend: figures become outputs
    book = nbformat.read(path, as_version=4)
    NotebookClient(book, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(path.parent)}}).execute()
    if os.environ.get("VGJAX_EXECUTED_NOTEBOOKS"):
        folder = Path(os.environ["VGJAX_EXECUTED_NOTEBOOKS"])
        folder.mkdir(parents=True, exist_ok=True)
        nbformat.write(book, folder / path.name)
