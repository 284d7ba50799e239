"""[newcomer] Every shell block of the README runs, in order, in a scratch folder that holds
the bundled fixtures: what a new user copies must work. A block preceded by
``<!-- readme-test: skip (REASON) -->`` is not run (the set-up itself, a cluster)."""

from __future__ import annotations

import itertools
import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BLOCK = re.compile(
    r"(<!-- readme-test: skip \((?P<why>[^)]*)\) -->\n)?```sh\n(?P<code>.*?)```", re.S
)


def readme_blocks() -> list[tuple[str, str | None]]:
    """(code, reason to skip or None) of every ```sh block of the README, in order."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    return [(m["code"], m["why"]) for m in BLOCK.finditer(text)]


def _piped_tools(code: str) -> set[str]:
    """The programs a block pipes into (``… | jq …``): they must be installed."""
    out = set()
    for line in code.replace("\\\n", " ").splitlines():
        lex = shlex.shlex(line, posix=True, punctuation_chars=True)
        tokens = list(lex)
        out |= {b for a, b in itertools.pairwise(tokens) if a == "|"}
    return out


def test_the_readme_has_blocks_to_run_and_says_why_it_skips_the_others() -> None:
    blocks = readme_blocks()
    assert sum(why is None for _, why in blocks) >= 3
    assert all(why.strip() for _, why in blocks if why is not None)


def test_every_readme_command_runs(tmp_path: Path) -> None:
    """The blocks run with ``bash -euo pipefail`` (a failing command anywhere in a pipe fails
    the test), ``lbl`` from this installation first on the PATH."""
    (tmp_path / "fixtures").symlink_to(ROOT / "fixtures")
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    env["MPLBACKEND"] = "Agg"
    ran = 0
    for code, why in readme_blocks():
        if why is not None:
            continue
        tools = _piped_tools(code)
        missing = [t for t in tools if shutil.which(t, path=env["PATH"]) is None]
        if missing:
            pytest.fail(f"the README needs {missing} on the PATH: {code.splitlines()[0]}")
        out = subprocess.run(
            ["bash", "-euo", "pipefail", "-c", code], cwd=tmp_path, env=env,
            capture_output=True, text=True, check=False,
        )  # fmt: skip
        assert out.returncode == 0, f"README block failed:\n{code}\n{out.stderr[-2000:]}"
        ran += 1
    assert ran >= 3
    assert (tmp_path / "out" / "ka-2-poses.csv").is_file()  # the whole experiment ran
