"""Importing the package does not import torch's compiler, and what it set up still works."""

import subprocess
import sys

import pytest

FIT_LIKE = """
import sys
import torch
import sst_core
import roma
from sst_core.solvers import lbfgs

x = torch.tensor([3.0, -2.0], requires_grad=True)
lbfgs([x], lambda: ((x - 1.0) ** 2).sum(), 20)  # torch's L-BFGS, as the fit runs it
turn = roma.special_procrustes(torch.eye(3)[None] + 0.1 * torch.randn(1, 3, 3))
print(round(float(x.detach().abs().sub(1).abs().max()), 6),
      round(float(torch.linalg.det(turn)), 5), "torch._dynamo" in sys.modules)
"""


def _run(code: str) -> str:
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            timeout=300)  # fmt: skip
    assert result.returncode == 0, result.stderr[-2000:]
    return result.stdout.split()


def test_the_package_and_a_fit_leave_torch_dynamo_unimported():
    converged, det, dynamo = _run(FIT_LIKE)
    assert float(converged) == 0.0 and float(det) == 1.0  # roma and the optimiser work
    assert dynamo == "False"


@pytest.mark.parametrize("first", ["import torch._dynamo", "import roma"])
def test_an_earlier_import_is_left_as_it_is(first):
    # torch._dynamo (or roma, with it) imported before the package: nothing is changed
    *_, dynamo = _run(first + "\n" + FIT_LIKE)
    assert dynamo == "True"


def test_the_viewers_command_line_starts_without_modules_it_does_not_need_yet():
    # `import vtk` loads every VTK module (1 s), the corpus's motions scipy's interpolation
    # (0.3 s): the explorer's first picture waits for all it imports
    code = ("import sys, sst_viewer.cli\n"
            "print(*[m for m in ('vtk', 'sst_core.motions') if m in sys.modules])")  # fmt: skip
    assert _run(code) == []
