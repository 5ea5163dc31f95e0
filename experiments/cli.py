"""Command-line options shared by train, sweep and bench."""

from __future__ import annotations

import argparse
import sys
from typing import Any, Callable

from ldsc_jax.runs import EXIT_BAD_INPUT, BadInput, Interrupted, RunWriteError, interrupted_line, resolve_devices


def add_device_args(p: argparse.ArgumentParser) -> None:
    """--devices and --distributed."""
    p.add_argument("--devices", default=None, metavar="N",
                   help="devices that share the seeds (default: every visible device; fewer if N does "
                        "not divide the seed count)")
    p.add_argument("--distributed", action="store_true",
                   help="multi-host: call jax.distributed.initialize() first (run the same command on "
                        "every host; --devices then counts the devices of all hosts)")


def device_args(args: argparse.Namespace) -> int | None:
    """The device count of --devices / --distributed (None: all), or BadInput."""
    return resolve_devices(args.devices, args.distributed)


def run_guarded(call: Callable[[], Any], resume_command: str) -> tuple[int, Any]:
    """(0, what `call` returns), or (exit code, None) after one line on stderr: 2 for bad
    input (another writer, a run of another format), 1 for a failed write, 130/143 for Ctrl-C
    or SIGTERM (naming `resume_command`)."""
    try:
        return 0, call()
    except BadInput as err:
        print(f"error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT, None
    except RunWriteError as err:
        print(f"error: {err}", file=sys.stderr)
        return 1, None
    except (Interrupted, KeyboardInterrupt) as err:
        print(interrupted_line(err, resume_command), file=sys.stderr)
        return getattr(err, "exit_code", 130), None
