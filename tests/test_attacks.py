"""Inputs and states of the disk found by an attack on the CLI, each refused at its cause: one
`error:` line naming what is wrong, the right exit code, and nothing written where it must not be."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from cli.main import app

runner = CliRunner()
QUICK = ["--set", "world.warmup=2", "--set", "world.timeout=4", "--quiet", "--no-rrd"]
USER = 2


def invoke(args: list[str]) -> tuple[int, list[str]]:
    result = runner.invoke(app, args)
    return result.exit_code, [line for line in result.stderr.splitlines() if line.strip()]


@pytest.mark.parametrize("target", ["a file", "nothing"])
def test_a_lock_file_planted_as_a_symbolic_link_is_refused_and_its_target_untouched(tmp_path: Path,
                                                                                     target: str) -> None:
    """The writer's lock never follows a link: the file it points to is neither truncated nor made."""
    out, victim = tmp_path / "run", tmp_path / "victim"
    out.mkdir()
    if target == "a file":
        victim.write_text("precious")
    (out / ".intersect.lock").symlink_to(victim)
    code, lines = invoke(["run", "--policy", "ttc", "--episodes", "1", "--out", str(out), *QUICK])
    assert code == USER
    assert len(lines) == 1 and lines[0].startswith("error: ") and ".intersect.lock is a symbolic link" in lines[0]
    assert (victim.read_text() == "precious") if target == "a file" else not victim.exists()
    assert sorted(p.name for p in out.iterdir()) == [".intersect.lock"]
