"""Figures and their text: the summary page sized to its content, text wrapped between words,
numbers written to their precision, labels that name the rig that was run."""

import math

import numpy as np
import pytest

import idapbc_jax as ij
from idapbc_jax.plots import fmt, moving_average, new_figure, plot_overview, summary_page, wrap_text


@pytest.mark.parametrize(
    "x, text",
    [
        (1.4625000000000001, "1.4625"),  # a settling time, a multiple of Ts = 2.5 ms
        (0.0036000001, "0.0036"),
        (2 / 3, "0.6667"),
        (-90.0, "-90"),  # not "-9e+01"
        (50.00000000000001, "50"),
        (655360, "655360"),
        (123456.7, "123457"),
        (2.5e-3, "0.0025"),
        (0.0, "0"),
        (None, "n/a"),
        (float("nan"), "nan"),
    ],
)
def test_fmt_writes_numbers_to_their_precision(x, text):
    assert fmt(x) == text


def test_fmt_sig_sets_the_digits_of_numbers_without_a_short_form():
    assert fmt(math.pi, sig=3) == "3.14" and fmt(math.pi, sig=6) == "3.14159"
    assert fmt(1150.2345, sig=3) == "1150"  # never fewer digits than the integer part


LONG = (
    "warning: the multiple-shooting stage stopped on its iteration cap (max_iter+gauss-newton(3)) before "
    "converging; raise --max-iter (FitSettings.max_iter, gn_iter), compensated: q1 mean error +3.622 deg, "
    "q1 p-p 3.698 deg, q2 p-p 0.621 deg (last 2 s), |u|max 4.000 N m, a-very-long-hyphenated-identifier-"
    "that-is-longer-than-any-line-of-the-page-and-must-overflow-rather-than-break"
)


@pytest.mark.parametrize("width", [20, 40, 77, 120])
def test_wrap_text_breaks_lines_between_words_only(width):
    lines = wrap_text(LONG, width)
    assert len(lines) > 1
    assert " ".join(lines).split() == LONG.split()  # every word whole, in order
    for line in lines:
        assert len(line) <= width or " " not in line.strip()  # only a single overlong word overflows
    assert all(line.startswith("    ") for line in lines[1:])  # continuations indented


def test_wrap_text_prefers_phrase_boundaries_and_keeps_short_lines():
    line = "  compensated: q1 mean error +3.622 deg, q1 p-p 3.698 deg, q2 p-p 0.621 deg (last 2 s), |u|max 4 N m"
    lines = wrap_text(line, 60)
    assert lines[0].startswith("  compensated") and "(last 2 s)" in " ".join(lines)
    assert all(part.rstrip().endswith(",") for part in lines[:-1])  # broken after a comma, not mid-phrase
    table = "          model     k        fit BIC"
    assert wrap_text(table, 60) == [table]  # a line that fits keeps its spacing


def _figure(w, h):
    fig = new_figure(figsize=(w, h))
    fig.add_subplot().plot([0, 1], [1, 0])
    return fig


def test_summary_page_height_follows_its_content():
    short = summary_page("t", ["a = 1"] * 3, [])
    long = summary_page("t", ["a = 1"] * 40, [])
    w, h3 = short.get_size_inches()
    assert h3 < 1.6 and w < 5  # three short lines: a small page, not a mostly white one
    h40 = long.get_size_inches()[1]
    assert h40 - h3 == pytest.approx(37 * 1.3 * 10 / 72)  # one 10 pt line (1.3 spacing) per line
    one = summary_page("t", ["a = 1"] * 3, [_figure(10, 4)])
    two = summary_page("t", ["a = 1"] * 3, [_figure(10, 4), _figure(10, 4)])
    w1, h1 = one.get_size_inches()
    assert w1 == pytest.approx(10.6) and h1 - h3 == pytest.approx(4 + 0.15)  # the figure at its size
    assert two.get_size_inches()[1] - h1 == pytest.approx(4 + 0.15)  # too wide to share a row
    # the two smaller figures share a row, scaled to the page's width (as identify's last two)
    mixed = summary_page("t", [], [_figure(10, 4), _figure(6, 4.5), _figure(6, 3.5)])
    shared = (10 - 0.15) / (6 / 4.5 + 6 / 3.5)
    assert mixed.get_size_inches()[1] == pytest.approx(0.3 * 2 + 1.5 * 14 / 72 + 2 * 0.15 + 4 + shared)
    boxes = [ax.get_position() for ax in mixed.get_axes()]
    assert boxes[1].y0 == pytest.approx(boxes[2].y0) and boxes[2].x0 > boxes[1].x1


def test_summary_page_text_is_wrapped_between_words_and_readable():
    page = summary_page("title", [LONG], [_figure(8, 3)])
    texts = [t for t in page.texts if t.get_fontfamily() == ["monospace"]]
    assert len(texts) > 1 and all(t.get_fontsize() >= 10 for t in texts)
    assert " ".join(t.get_text() for t in texts).split() == LONG.split()
    chars = max(len(t.get_text()) for t in texts if " " in t.get_text().strip())
    assert chars * 0.61 * 10 / 72 <= 8  # every line that can be broken fits the page's width


def test_moving_average_is_centred_and_exact_at_the_ends():
    x = np.array([0.0, 3.0, 0.0, 3.0, 0.0, 3.0])
    np.testing.assert_allclose(moving_average(x, 3), [1.5, 1.0, 2.0, 1.0, 2.0, 1.5])
    np.testing.assert_array_equal(moving_average(x, 1), x)


def test_overview_draws_each_case_torque_on_its_own_axes_with_the_limit():
    t = np.arange(400) * 2.5e-3
    chatter = np.where(np.arange(400) % 2, 3.0, -3.0)
    case = {"t": t, "q1": np.zeros(400), "q2": np.full(400, math.pi), "u": chatter}
    fig = plot_overview({"uncompensated": case, "compensated": case}, -math.pi / 2, torque_limit=4.0)
    axes = fig.get_axes()
    assert len(axes) == 4
    for ax in axes[2:]:
        lines = ax.get_lines()
        average = [ln for ln in lines if ln.get_label().startswith("moving average")]
        assert len(average) == 1 and np.abs(average[0].get_ydata()[20:-20]).max() < 0.2  # the chatter averaged out
        assert sorted(ln.get_ydata()[0] for ln in lines if ln.get_linestyle() == "--") == [-4.0, 4.0]


def test_info_errata_name_the_rig_they_were_computed_from():
    def erratum(rig):
        rep = ij.design_report(rig, ij.Gains())
        return next(d for d in rep["discrepancies"] if d["what"].startswith("epsilon"))

    assert ij.is_paper_rig(ij.Rig()) and not ij.is_paper_rig(ij.Rig(m2=0.4))
    assert erratum(ij.Rig())["used"].endswith("from Table I")
    assert "agrees with the computed epsilon" in erratum(ij.Rig())["why"]
    other = erratum(ij.Rig(m2=0.4, lc2=0.15))
    assert other["used"].endswith("from the configured rig") and "Table I" not in other["used"]
    assert "agrees" not in other["why"]  # the printed bound is Table I's: not compared with this rig's


def test_free_run_figure_names_the_joints_unit():
    """identify's free_run.png labels the position in the fitted model's unit (m for the EMPS
    drive), and a Furuta log's two angles in rad; without a unit, the joint's is not known."""
    import identification as idn

    t = np.linspace(0.0, 1.0, 50)
    q = np.sin(t)[:, None]
    run = idn.FreeRun(1e-3, 99.0, 0.999, 20, t, q, q + 1e-3, "log.mat")
    assert idn.plot_free_run(run, unit="m").axes[0].get_ylabel() == "q [m]"
    assert idn.plot_free_run(run).axes[0].get_ylabel() == "q [rad or m]"
    two = idn.FreeRun(1e-3, 99.0, 0.999, 20, t, np.hstack([q, q]), np.hstack([q, q]), "furuta.csv")
    assert idn.plot_free_run(two, unit="m").axes[0].get_ylabel() == "q1 [rad]"
    assert idn.JointModel(kind="prismatic").units["position"] == "m"
