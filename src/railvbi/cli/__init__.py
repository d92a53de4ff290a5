"""The ``railvbi`` command: one module per subcommand, one place that maps errors to exit statuses.

Each subcommand module has ``add_parser(subparsers)`` (its options) and ``run(args) -> int`` (the
command); heavy imports (numpy, scipy, zenoh, matplotlib) happen inside ``run``, so that
``railvbi --version`` and ``--help`` start instantly.

Exit status (the contract scripts rely on; docs/guide/checks.md):

- 0 success;
- 1 the run failed (e.g. the iterative solver did not converge, a participant was lost);
- 2 bad input or usage: one line ``<prog>: error: <file>: <key>: <problem>``, never a traceback;
- 130 interrupted (Ctrl-C; SIGTERM where the command maps it to Ctrl-C).

Library code raises :class:`railvbi.errors.InputError` (2) or :class:`railvbi.errors.RunError` (1)
and subclasses; :func:`main` is the only place that turns them into a message and a status.
"""

from __future__ import annotations

import sys

from railvbi._version import __version__


def commands() -> tuple:
    """The subcommand modules, in ``--help`` order (imported here, not at start-up)."""
    from railvbi.cli import (
        bridge,
        certs,
        compose,
        conformance,
        en1991,
        modes,
        plot,
        replay,
        service,
        sweep,
        train,
    )
    from railvbi.cli import run as run_cmd

    return (
        run_cmd,
        modes,
        bridge,
        plot,
        replay,
        service,
        sweep,
        en1991,
        train,
        compose,
        certs,
        conformance,
    )


def build_parser():
    """The argument parser with every subcommand."""
    import argparse

    p = argparse.ArgumentParser(
        prog="railvbi",
        description="Railway vehicle-bridge interaction with localized Lagrange multipliers.",
    )
    p.add_argument("--version", action="version", version=f"railvbi {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for command in commands():
        command.add_parser(sub)
    return p


def main(argv=None) -> int:
    """Entry point of the ``railvbi`` console command; returns the exit status."""
    if (sys.argv[1:] if argv is None else list(argv)) == ["--version"]:
        print(f"railvbi {__version__}")  # the common probe, answered before any other import
        return 0
    from railvbi.cli.common import silence_stdout
    from railvbi.errors import RailvbiError

    args = build_parser().parse_args(argv)
    status = _dispatch(args, silence_stdout, RailvbiError)
    if getattr(
        args, "exit_now", False
    ):  # a service after a failed run (railvbi.distributed.launch.exit_now)
        from railvbi.distributed.launch import exit_now

        exit_now(status)
    return status


def _dispatch(args, silence_stdout, RailvbiError) -> int:
    """Run the subcommand; the one place that turns exceptions into a line and an exit status."""
    try:
        return args.func(args)
    except RailvbiError as exc:
        print(f"{_prog(args)}: {exc.label}: {exc}", file=sys.stderr, flush=True)
        return exc.exit_status
    except KeyboardInterrupt:
        print(f"{_prog(args)}: interrupted", file=sys.stderr, flush=True)
        return 130
    except BrokenPipeError:  # `railvbi ... | head`: stop quietly
        silence_stdout()
        return 0
    except OSError as exc:  # the disk, not the input: a full disk, a quota, a read-only system
        import errno

        if exc.errno not in (errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EIO, errno.EFBIG):
            raise
        where = f" {exc.filename}" if exc.filename else ""
        print(
            f"{_prog(args)}: run failed: cannot write{where}: {exc.strerror}",
            file=sys.stderr,
            flush=True,
        )
        return 1


def _prog(args) -> str:
    """The name errors are reported under (a command may set ``args.prog_label``)."""
    return getattr(args, "prog_label", None) or "railvbi"
