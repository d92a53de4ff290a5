"""Error classes that carry their exit status: the one contract between library code and the CLI.

Library code raises these (or subclasses of them); :func:`railvbi.cli.main` is the only place that
turns them into a line on stderr and an exit status:

- :class:`InputError`: bad input or usage (a scenario, an option, a refused participant): exit 2,
  ``<prog>: error: <message>``.
- :class:`RunError`: the run itself failed (no convergence, a lost participant, an abort): exit 1,
  ``<prog>: run failed: <message>``.

``KeyboardInterrupt`` (Ctrl-C, and SIGTERM where a command maps it to one) is exit 130.
"""

from __future__ import annotations


class RailvbiError(Exception):
    """Base of the errors that the command line reports as one line (never a traceback)."""

    exit_status = 1
    label = "run failed"


class InputError(RailvbiError):
    """Bad input or usage: exit status 2."""

    exit_status = 2
    label = "error"


class RunError(RailvbiError):
    """A run (or another action) that failed: exit status 1."""

    exit_status = 1
    label = "run failed"


MiB = 1 << 20


def input_file_problem(path, max_bytes: int) -> str | None:
    """Why ``path`` cannot be read as an input file, or None: it must be a regular file (a FIFO
    blocks the reader forever, /dev/zero fills the memory) of at most ``max_bytes``. A missing
    file is left to the reader (its own "file not found")."""
    import os
    import stat

    try:
        st = os.stat(path)
    except FileNotFoundError:
        return None
    except OSError as exc:
        return f"cannot read: {exc.strerror or exc}"
    except ValueError:  # os.stat: "embedded null byte"
        return "not a file name: it holds a NUL character"
    if stat.S_ISDIR(st.st_mode):
        return "is a folder, not a file"
    if not stat.S_ISREG(st.st_mode):
        kind = (
            "a FIFO"
            if stat.S_ISFIFO(st.st_mode)
            else "a device"
            if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode)
            else "a socket"
            if stat.S_ISSOCK(st.st_mode)
            else "not a regular file"
        )
        return f"cannot be read as a file: it is {kind}"
    if st.st_size > max_bytes:
        return f"is {_size(st.st_size)}, more than the {_size(max_bytes)} such a file may be"
    return None


def _size(n: int) -> str:
    return f"{n / MiB:.4g} MiB" if n >= MiB else f"{n} bytes"
