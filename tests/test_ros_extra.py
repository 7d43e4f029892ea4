"""Without the extra 'ros': the library works, and `sdtrack ros ...` says what to install.

These tests need no ROS 2 package: they hide rclpy (an entry None in ``sys.modules`` makes
its import fail) where it is installed, and run as they are where it is not.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from sdtrack.cli.main import app

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "examples" / "paper.toml"


@pytest.fixture
def no_ros(monkeypatch):
    """rclpy and the message packages cannot be imported."""
    for name in ("rclpy", "nav_msgs", "nav_msgs.msg", "geometry_msgs", "geometry_msgs.msg"):
        monkeypatch.setitem(sys.modules, name, None)


@pytest.mark.parametrize("command", ["controller", "sim", "demo"])
def test_missing_extra_says_what_to_install(no_ros, command, tmp_path):
    out = tmp_path / "out"
    args = ["ros", command, str(PAPER)] + (["--out", str(out)] if command == "demo" else [])
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 2, res.output
    text = " ".join(res.output.split())
    assert 'pip install "sdtrack[ros]"' in text
    assert "ros-rclpy" in text and "ros-nav-msgs" in text
    assert "Traceback" not in res.output
    assert not out.exists()  # refused before any work


def test_missing_extra_error_names_the_module(no_ros):
    from sdtrack.deploy.ros import RosMissingError, require_ros

    with pytest.raises(RosMissingError, match=r"rclpy is not installed"):
        require_ros()


def test_library_imports_no_ros():
    """sdtrack, its simulate() and the ros subpackage's own __init__ import no ROS module."""
    code = ("import sys, sdtrack.run.simulate, sdtrack.run.stepper, sdtrack.deploy.ros, "
            "sdtrack.cli.main\n"
            "bad = [m for m in sys.modules if m.split('.')[0] in ('rclpy', 'nav_msgs', "
            "'geometry_msgs', 'rosgraph_msgs', 'diagnostic_msgs')]\n"
            "print(bad)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "[]"


def test_ros_help_lists_the_commands():
    res = CliRunner().invoke(app, ["ros", "--help"])
    assert res.exit_code == 0
    for command in ("controller", "sim", "demo"):
        assert command in res.output


def test_demo_refuses_an_empty_out_and_writes_nothing(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    res = CliRunner().invoke(app, ["ros", "demo", str(PAPER), "--out", ""])
    assert res.exit_code == 2
    assert "must be a folder path" in " ".join(res.output.split())
    assert list(tmp_path.iterdir()) == []


def test_a_missing_scenario_is_a_message(tmp_path):
    res = CliRunner().invoke(app, ["ros", "controller", str(tmp_path / "none.toml")])
    assert res.exit_code == 2
    assert "Traceback" not in res.output and "none.toml" in res.output
