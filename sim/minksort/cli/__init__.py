"""The ``minksort`` command line.

One module per command group (``minksort.cli.<group>``); each defines
``register_cli(subparsers)`` which adds its parser and sets ``func`` on it. This file only
collects them, so that adding a command never touches another command's code. Command modules
import the heavy layers (MuJoCo, matplotlib) only inside the command that needs them.

A module's command is named as the module (``minksort.cli.eval`` adds ``eval``; a trailing
underscore, PEP 8's way around a keyword, is dropped: ``minksort.cli.import_`` adds ``import``;
:func:`command_name`): ``minksort eval
...`` imports that one module, not its siblings and the layers they import at module level (numpy,
the perception pipeline, ...), so a light command starts light. ``--help``, ``--version`` and
unknown commands build the full parser.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# subcommand modules, in the order they appear in --help
COMMAND_MODULES = [
    "minksort.cli.demo",        # demo
    "minksort.cli.eval",        # eval
    "minksort.cli.sim",         # sim generate / sim preview
    "minksort.cli.detect",      # detect
    "minksort.cli.track",       # track
    "minksort.cli.train",       # train
    "minksort.cli.experiment",  # experiment
    "minksort.cli.sweep",       # sweep
    "minksort.cli.cache",       # cache list / trim / clear (the input cache of experiment and sweep)
    "minksort.cli.calibrate",   # calibrate (the bench fitted to sequential statistics; --predict)
    "minksort.cli.analyse",     # analyse NAME RUN (studies of a finished run)
    "minksort.cli.bench",       # bench list / run / compare (a tracker of your own through a suite)
    "minksort.cli.view",        # view (rerun)
    "minksort.cli.import_",     # import rosbag
    "minksort.cli.export",      # export coco
]


#: third-party modules of the optional extras (pyproject.toml) -> the extra that installs them
EXTRA_OF_MODULE = {"mujoco": "sim", "trimesh": "sim", "matplotlib": "sim", "rosbags": "rosbag",
                   "pycocotools": "coco", "rerun": "viewer", "pyhelios3d": "helios"}


def command_name(module: str) -> str:
    """The command a module of :data:`COMMAND_MODULES` adds: its last name, less a trailing ``_``."""
    return module.rsplit(".", 1)[1].rstrip("_")


def build_parser(commands=None) -> argparse.ArgumentParser:
    """The ``minksort`` parser with every command, or only those named in ``commands``."""
    return _build(commands)[0]


def _build(commands):
    parser = argparse.ArgumentParser(
        prog="minksort",
        description="MinkSORT 3D tomato tracking and its MuJoCo simulation test bench.",
    )
    from .. import __version__

    parser.add_argument("--version", action="version", version=f"minksort {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        if commands is None or command_name(name) in commands:
            importlib.import_module(name).register_cli(sub)
    return parser, sub


def _parser_for(argv: list) -> argparse.ArgumentParser:
    """Only the named command's module when argv starts with a command, else everything."""
    command = argv[0] if argv and not argv[0].startswith("-") else None
    if command is not None and any(command_name(name) == command for name in COMMAND_MODULES):
        parser, sub = _build({command})
        if command in sub.choices:
            return parser
    return build_parser()


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = _parser_for(argv)
    args = parser.parse_args(argv)
    if getattr(args, "func", None) is None:
        parser.print_help()
        return 2
    try:
        rc = args.func(args)
    except (ValueError, OSError) as exc:
        # bad input: one clear line, no traceback
        print(f"minksort {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except ModuleNotFoundError as exc:
        extra = EXTRA_OF_MODULE.get((exc.name or "").split(".")[0])
        if extra is None:
            raise
        # the core installs without the bench (numpy and the Rust core): say what to install
        print(f"minksort {args.command}: error: this command needs {exc.name}, from the optional extra "
              f"'{extra}': pip install 'minksort[{extra}]'", file=sys.stderr)
        return 1
    return int(rc or 0)


if __name__ == "__main__":
    sys.exit(main())
