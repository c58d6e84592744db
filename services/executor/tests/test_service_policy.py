"""`occ4m serve executor --policy pi05 --checkpoint PATH`: checked when the arguments are parsed (one line on
stderr naming the argument, exit 2, before any work); the default stays the motion-planning executor."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from occ4m import cli
from occ4m.executor import service


def checkpoint(folder: Path) -> Path:
    folder.mkdir()
    (folder / "config.json").write_text('{"type": "pi05"}')
    for name in ("model.safetensors", "policy_preprocessor.json", "policy_postprocessor.json"):
        (folder / name).write_text("")
    return folder


def refused(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    with pytest.raises(SystemExit) as exit_:
        cli.main(["serve", "executor", *argv])
    assert exit_.value.code == 2
    out, err = capsys.readouterr()
    assert out == "" and len(err.strip().splitlines()) == 1, err
    assert "Traceback" not in err
    return err


def test_the_default_is_the_motion_planning_executor():
    args = service.parse_args([])
    assert args.policy == "motion" and args.checkpoint is None


@pytest.mark.parametrize(
    ("argv", "names"),
    [
        (["--policy", "pi05"], ("--checkpoint", "needs a checkpoint folder")),
        (
            ["--policy", "pi05", "--checkpoint", "nowhere/pretrained_model"],
            ("--checkpoint", "no such checkpoint folder", "nowhere"),
        ),
        (["--checkpoint", "ckpt"], ("--checkpoint", "is for --policy pi05")),
        (["--policy", "gr00t"], ("--policy", "'gr00t'")),
        (["--policy", "pi05", "--checkpoint", "{tmp}", "--policy-chunks", "0"], ("--policy-chunks", "0")),
    ],
)
def test_bad_policy_arguments_are_one_line_and_exit_2(argv, names, capsys, tmp_path):
    argv = [a.replace("{tmp}", str(checkpoint(tmp_path / "ok"))) if "{tmp}" in a else a for a in argv]
    err = refused(argv, capsys)
    for name in names:
        assert name in err, err


def test_a_folder_without_weights_is_refused_naming_what_is_missing(capsys, tmp_path):
    folder = checkpoint(tmp_path / "ckpt")
    (folder / "model.safetensors").unlink()
    err = refused(["--policy", "pi05", "--checkpoint", str(folder)], capsys)
    assert "--checkpoint" in err and "no model.safetensors" in err


def test_without_lerobot_pi05_is_refused_naming_lerobot(tmp_path):
    # a process of its own where lerobot cannot be imported (as on a host without it)
    folder = checkpoint(tmp_path / "ckpt")
    probe = (
        "import sys\n"
        "sys.modules['lerobot'] = None\n"
        "from occ4m import cli\n"
        f"sys.exit(cli.main(['serve', 'executor', '--policy', 'pi05', '--checkpoint', {str(folder)!r}]))\n"
    )
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=300)
    assert done.returncode == 2, done.stderr[-2000:]
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "--policy" in lines[0] and "lerobot" in lines[0], done.stderr[-2000:]
    assert done.stdout == ""
