"""The one error type for bad user input, turned into a one-line message by the CLIs."""

import os
import pathlib


class InputError(ValueError):
    """A bad input file or folder.

    ``str(e)`` is one line, ``"<path>: <problem>"``, that names the file and what is wrong
    with it; :func:`sst_core.cli.common.run` prints it and exits with status 2.

    Parameters
    ----------
    path : str or os.PathLike or None
        The file or folder at fault (``None`` when no file is involved).
    problem : str
        What is wrong, in a few words; newlines are folded into spaces.

    Examples
    --------
    >>> str(InputError("walk/frame_7.ply", "has 600 vertices; the first frame has 615"))
    'walk/frame_7.ply: has 600 vertices; the first frame has 615'
    """

    def __init__(self, path: "str | os.PathLike | None", problem: str):
        self.path = None if path is None else pathlib.Path(path)
        self.problem = " ".join(str(problem).split())
        super().__init__(self.problem if path is None else f"{os.fspath(path)}: {self.problem}")
