"""What every console script shares: known errors become one line and exit status 2."""

import os
import sys

from sst_core.errors import InputError


def _one_line(e: BaseException) -> str:
    if isinstance(e, KeyError) and len(e.args) == 1:
        text = str(e.args[0])  # str(KeyError) would add quotes
    elif isinstance(e, OSError) and e.filename is not None and e.strerror:
        text = f"{e.filename}: {e.strerror}"
    else:
        text = str(e) or type(e).__name__
    return " ".join(text.split())


def run(main_fn, argv=None, prog: str = "sst", *, catch: tuple = ()) -> int:
    """Call ``main_fn(argv)`` and turn known errors into ``prog: error: <one line>``.

    :class:`~sst_core.errors.InputError` and ``OSError`` (a file that exists, cannot be
    read or written) print one line to stderr and give exit status 2, with no traceback;
    Ctrl-C prints ``prog: interrupted`` and gives 130. Anything else is a bug and keeps
    its traceback. ``SystemExit`` from argparse passes through.

    Parameters
    ----------
    main_fn : callable
        ``main_fn(argv) -> int | None``; ``None`` means success.
    argv : list of str, optional
        Arguments without the program name; ``None`` means ``sys.argv[1:]`` (argparse's
        own default).
    prog : str
        Program name for the message, e.g. ``"sst-transfer"``.
    catch : tuple of exception types
        More errors to report the same way, e.g. ``(KeyError,)`` where an unknown name
        given on the command line raises ``KeyError("unknown motion 'jog'; valid: ...")``.

    Returns
    -------
    int
        The exit status.

    Examples
    --------
    In ``sst_core/cli/transfer.py``:

    >>> def _main(argv):  # doctest: +SKIP
    ...     args = parser().parse_args(argv)
    ...     transfer_sequence(args.input, args.identity, args.out, force=args.force)
    >>> def main(argv=None) -> int:  # doctest: +SKIP
    ...     return run(_main, argv, prog="sst-transfer")

    and the console script's ``sys.exit(main())`` exits with that status.
    """
    try:
        return main_fn(argv) or 0
    except (InputError, OSError, *catch) as e:
        print(f"{prog}: error: {_one_line(e)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130


def exit_now(status: int) -> None:
    """Exit with ``status`` at once, without the interpreter's teardown.

    With torch, anny and VTK loaded, tearing the interpreter down takes about 1.5 s after
    the work is done (the modules' objects freed one by one); the console scripts that a
    user waits on (``sst-view``, ``sst-transfer``) skip it. Everything they write is
    written and closed before ``main`` returns, and their background threads are daemons
    that a normal exit would stop too; the standard streams are flushed here.
    """
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe or stream: nothing more to say
            pass
    os._exit(status)
