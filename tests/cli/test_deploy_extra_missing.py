"""Without eclipse-zenoh (the deploy extra) the commands that run agents over Zenoh say so in one line, exit 2."""

from __future__ import annotations

import sys

import pytest

from masilc.cli import main


@pytest.mark.parametrize("argv", [["agent", "example1", "--agent", "0"], ["coordinate", "example1"],
                                  ["deploy", "example1"]])
def test_a_deploy_command_without_zenoh_names_the_extra(argv, tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "zenoh", None)   # import zenoh raises ImportError, as where it is not installed
    for name in [m for m in sys.modules if m.startswith("masilc.deploy")]:
        monkeypatch.delitem(sys.modules, name)         # so that nothing imported it before
    out = tmp_path / "out"
    assert main(argv + ["--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "eclipse-zenoh" in err and "masilc[deploy]" in err
    assert not out.exists()
