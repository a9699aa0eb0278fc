"""The core is headless: importing it never loads the viewer, pyvista or VTK."""

import subprocess
import sys

CORE = (
    "model", "batches", "train", "transfer", "evaluate", "corpus", "schedule", "frames",
    "sequence",
)  # fmt: skip


def test_core_imports_no_viewer_pyvista_or_vtk():
    code = (
        "import sys\n"
        + "".join(f"import sst_core.{m}\n" for m in CORE)
        + "bad = sorted(m for m in sys.modules if m.split('.')[0] in "
        "('pyvista', 'vtk', 'vtkmodules', 'sst_viewer'))\n"
        "print(','.join(bad))\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            timeout=300)  # fmt: skip
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout.strip() == "", f"the core loaded {result.stdout.strip()}"
