"""Error messages stay one readable line (issue 25, kind 11): a value quoted in an error is
cut, never a 100 MB line; the start (file, field) and the end (what was expected) stay."""

import subprocess
import sys

import pytest

from granfem import scene as scenes
from granfem.errors import MESSAGE_LIMIT, InputError, SolverError

HUGE = 100 * 2**20  # 100 MB, the reported case (the command line)
LARGE = 10 * 2**20  # in-process: the cut does not depend on the size


@pytest.mark.serial
@pytest.mark.parametrize("where", ["value", "key"])
def test_a_huge_value_or_key_gives_a_short_error(tmp_path, where):
    path = tmp_path / "s.toml"
    huge = "a" * LARGE
    if where == "value":
        path.write_text(f"[packing]\nfile = 'p.h5'\n[contact]\nlever_arm = '{huge}'\n")
    else:
        path.write_text(f"[packing]\nfile = 'p.h5'\n[solver]\noptions = {{ {huge} = 1 }}\n")
    with pytest.raises(InputError) as info:
        scenes.load(path)
    message = str(info.value)
    assert len(message) <= MESSAGE_LIMIT and "\n" not in message
    assert message.startswith(f"{path}: field '")
    assert "characters cut" in message
    if where == "value":
        assert "contact.lever_arm" in message and "'radius'" in message and message.endswith("'")


@pytest.mark.serial
def test_every_granfem_error_is_cut():
    error = SolverError("global solve: " + "x" * 10**7 + " did not converge")
    text = str(error)
    assert len(text) <= MESSAGE_LIMIT and text.startswith("global solve: xxx")
    assert text.endswith("did not converge")
    short = InputError("s.toml", "contact.kn", "> 0, got -1.0")
    assert str(short) == "s.toml: field 'contact.kn': > 0, got -1.0"


@pytest.mark.serial
def test_the_command_line_prints_one_short_line(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(f"[packing]\nfile = 'p.h5'\n[contact]\nlever_arm = '{'b' * HUGE}'\n")
    out = subprocess.run([sys.executable, "-m", "granfem", str(path)], capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 1
    lines = out.stderr.splitlines()
    assert len(lines) == 1 and len(lines[0]) <= MESSAGE_LIMIT + len("granfem: error: ")
