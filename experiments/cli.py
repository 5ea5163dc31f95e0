"""Command-line options shared by train, sweep and bench."""

from __future__ import annotations

import argparse

from ldsc_jax.runs import resolve_devices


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
