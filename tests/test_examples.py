"""The example notebooks run top to bottom (nbclient, the python3 kernel of this environment)."""

from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


@pytest.mark.parametrize("path", sorted(EXAMPLES.glob("*.ipynb")), ids=lambda p: p.name)
def test_notebook_runs_top_to_bottom(path, tmp_path):
    nbformat = pytest.importorskip("nbformat", reason="nbformat is not installed (the test extra has it)")
    nbclient = pytest.importorskip("nbclient", reason="nbclient is not installed (the test extra has it)")
    pytest.importorskip("ipykernel", reason="ipykernel is not installed (the test extra has it)")
    nb = nbformat.read(path, as_version=4)
    nbclient.NotebookClient(nb, timeout=120, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}
                            ).execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    text = "".join(o.get("text", "") for o in outputs)
    assert "scored rows" in text and "0 failed" in text and "saved " in text


def test_examples_folder_has_a_notebook():
    assert list(EXAMPLES.glob("*.ipynb"))
