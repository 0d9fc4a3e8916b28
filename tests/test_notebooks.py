"""The notebooks run top to bottom (executed with nbclient, outputs discarded)."""

from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
NotebookClient = pytest.importorskip("nbclient").NotebookClient

pytestmark = pytest.mark.notebooks
NOTEBOOKS = sorted((Path(__file__).parent.parent / "notebooks").glob("*.ipynb"))


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs(path, tmp_path, monkeypatch):
    monkeypatch.setenv("MPLBACKEND", "Agg")
    run_dir, temp = tmp_path / "run", tmp_path / "tmp"
    run_dir.mkdir()
    temp.mkdir()
    monkeypatch.chdir(run_dir)  # anything a notebook writes stays out of the checkout
    monkeypatch.setenv("TMPDIR", str(temp))  # the kernel's temporary folders, to count
    notebook = nbformat.read(path, as_version=4)
    assert all(not cell.get("outputs") for cell in notebook.cells if cell.cell_type == "code"), \
        f"{path.name} is stored with outputs"
    # A cell's time limit, not a speed test: building the C export takes minutes on a
    # loaded 2-core machine.
    NotebookClient(notebook, timeout=900, kernel_name="python3",
                   resources={"metadata": {"path": str(run_dir)}}).execute()
    errors = [o for c in notebook.cells for o in c.get("outputs", []) if o.output_type == "error"]
    assert not errors
    # A notebook writes its figures and exports to a temporary folder, never where it runs.
    assert sorted(p.name for p in run_dir.iterdir()) == []
    # ... and removes that folder at its end (the compiled-function cache's private folder
    # is the cache's, shared by the kernel's functions, not the notebook's).
    left = sorted(p.name for p in temp.iterdir() if not p.name.startswith("mpc_share_compiled"))
    assert left == [], f"{path.name} leaves temporary folders behind"
