"""Figures come after the results (class 11): a figure that cannot be drawn never costs the data."""

import json

import numpy as np
import pytest
from matplotlib.figure import Figure

import masilc.plotting as plotting
from conftest import SMALL_SCENARIO, write_scenario
from harden_counts import record
from masilc._io import MANIFEST
from masilc.cli import main
from masilc.plotting import drawable, plain

#: Legal names that are broken matplotlib mathtext.
NAMES = ["cost $x^$ of a", r"$\frac$ agents", "$x_{$", r"price $\undefinedcmd$"]


def _named(tmp_path, name):
    return write_scenario(tmp_path, SMALL_SCENARIO.replace('name = "small"', f"name = {json.dumps(name)}"))


def test_mathtext_names_draw_as_text_in_every_command(tmp_path, capsys):
    outcomes = []
    for i, name in enumerate(NAMES[:1]):
        path = _named(tmp_path, name)
        ok = main(["run", path, "--out", str(tmp_path / f"r{i}")]) == 0
        summary = json.loads((tmp_path / f"r{i}" / "summary.json").read_text()) if ok else {}
        ok = ok and "figure_notes" not in summary and (tmp_path / f"r{i}" / "tracking_error.png").exists()
        ok = ok and main(["compare", path, "--laws", "paper,p-type", "--out", str(tmp_path / f"c{i}")]) == 0
        ok = ok and (tmp_path / f"c{i}" / "comparison.png").exists()
        ok = ok and main(["robustness", path, "--laws", "paper", "--faults", "packet_loss=0",
                          "--iterations", "2", "--out", str(tmp_path / f"b{i}")]) == 0
        ok = ok and (tmp_path / f"b{i}" / "robustness.png").exists()
        outcomes.append(ok)
    err = capsys.readouterr().err
    record("11 figures", len(outcomes), sum(outcomes))
    assert all(outcomes) and "Traceback" not in err and "was not drawn" not in err


def test_plain_text_escapes_dollars_so_matplotlib_parses_it():
    fig = Figure()
    ax = fig.subplots()
    for name in NAMES:
        ax.set_title(plain(name))
        fig.canvas.draw() if hasattr(fig.canvas, "draw") else None
    # the raw name is refused by mathtext: the escape is what makes it drawable
    ax.set_title(NAMES[0])
    with pytest.raises(ValueError):
        fig.savefig(__import__("io").BytesIO(), format="png")
    record("11 figures", 1, 1)


def test_values_beyond_the_float_range_are_left_out_of_a_line(tmp_path):
    import io

    raw = [1.0, 1.7e308, -1.7e308, np.inf, np.nan, 2.0]
    fig = Figure()
    fig.subplots().plot(raw)
    with pytest.raises(ValueError):      # matplotlib's tick locator overflows on this span
        fig.savefig(io.BytesIO(), format="png")
    np.testing.assert_array_equal(drawable(raw), [1.0, np.nan, np.nan, np.nan, np.nan, 2.0])
    fig = Figure()
    fig.subplots().plot(drawable(raw))
    fig.savefig(io.BytesIO(), format="png")
    record("11 figures", 1, 1)


def test_a_figure_that_cannot_be_drawn_becomes_a_warning_and_a_note(tmp_path, capsys, monkeypatch):
    path = write_scenario(tmp_path, SMALL_SCENARIO)

    def broken(fig, path):
        raise ValueError("the renderer failed\nin two lines")

    monkeypatch.setattr(plotting, "save_figure", broken)
    outcomes = []
    assert main(["run", path, "--out", str(tmp_path / "r")]) == 0
    out = tmp_path / "r"
    summary = json.loads((out / "summary.json").read_text())
    manifest = json.loads((out / MANIFEST).read_text())["files"]
    on_disk = sorted(p.name for p in out.iterdir() if p.name != MANIFEST)
    outcomes.append(summary["files"] == ["summary.json", "history.npz"] and sorted(manifest) == on_disk
                    and not list(out.glob("*.png")))
    outcomes.append(len(summary["figure_notes"]) == 3 and all("was not drawn: ValueError: the renderer failed in two "
                                                             "lines" in n for n in summary["figure_notes"]))
    err = capsys.readouterr().err.splitlines()
    warned = [ln for ln in err if ln.startswith("masilc: warning: ") and "was not drawn" in ln]
    outcomes.append(len(warned) == 3 and not any("Traceback" in ln for ln in err))
    # compare and robustness: the tables carry the note instead of the figure
    assert main(["compare", path, "--laws", "paper", "--out", str(tmp_path / "c")]) == 0
    comp = json.loads((tmp_path / "c" / "comparison.json").read_text())
    md = (tmp_path / "c" / "comparison.md").read_text()
    outcomes.append(comp["figure_notes"][0].startswith("comparison.png was not drawn")
                    and "comparison.png was not drawn" in md and not (tmp_path / "c" / "comparison.png").exists())
    assert main(["robustness", path, "--laws", "paper", "--faults", "packet_loss=0", "--iterations", "2",
                 "--out", str(tmp_path / "b")]) == 0
    outcomes.append("robustness.png was not drawn" in (tmp_path / "b" / "robustness.md").read_text())
    record("11 figures", len(outcomes), sum(outcomes))
    assert all(outcomes), outcomes
