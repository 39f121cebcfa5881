"""The package imports and the console command answers."""

import subprocess
import sys

import minksort


def test_version_is_exposed():
    assert isinstance(minksort.__version__, str) and minksort.__version__


def test_cli_help_runs():
    out = subprocess.run(
        [sys.executable, "-m", "minksort", "--help"], capture_output=True, text=True, check=True
    )
    assert "usage: minksort" in out.stdout
