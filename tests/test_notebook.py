"""notebooks/latent_space.ipynb: committed without outputs, runs headless."""

import pathlib

import nbformat
from nbclient import NotebookClient

NOTEBOOK = (pathlib.Path(__file__).resolve().parents[1] / "notebooks" /
            "latent_space.ipynb")


def test_the_committed_notebook_has_no_outputs():
  notebook = nbformat.read(NOTEBOOK, as_version=4)
  code = [c for c in notebook.cells if c.cell_type == "code"]
  assert code
  assert all(c.outputs == [] and c.execution_count is None for c in code)
  assert "widgets" not in notebook.metadata


def test_every_cell_runs_headless_on_a_finished_run(main_job, monkeypatch):
  workdir = main_job[0]
  monkeypatch.setenv("VTL_WORKDIR", str(workdir))
  notebook = nbformat.read(NOTEBOOK, as_version=4)
  # Raises CellExecutionError naming the cell if any cell fails.
  NotebookClient(notebook, timeout=300, kernel_name="python3",
                 resources={"metadata": {"path": str(NOTEBOOK.parent)}}
                 ).execute()
  outputs = [o for c in notebook.cells if c.cell_type == "code"
             for o in c.outputs]
  text = "".join(o.get("text", "") for o in outputs if o.output_type == "stream")
  assert f"exploring {workdir}" in text
  assert "training the smoke config" not in text
  assert "2 members, 6 materials, 4 latent units, trained 2 epochs" in text
  # Fig. 7, the decoder, the gallery and the estimate: a figure each.
  figures = [o for o in outputs if "image/png" in o.get("data", {})]
  assert len(figures) == 4
  estimate = [o["data"]["text/plain"] for o in outputs
              if o.output_type == "display_data" and "nearest known:" in
              o.get("data", {}).get("text/plain", "")]
  assert len(estimate) == 1 and "roughness" in estimate[0]
  assert not [o for o in outputs if o.output_type == "error"]
