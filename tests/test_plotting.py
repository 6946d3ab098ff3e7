"""The plot of ``gacpp simulate`` (gacpp/study/plotting.py): the tracking-error panel, and with the
adaptation on the nominal models in use against the plant's true J and B; in this process and
in the plot's child process."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from matplotlib.collections import LineCollection

from gacpp.cosim.fmu_engine import run_cosimulation
from gacpp.cosim.inprocess import make_setup, simulate_inprocess
from gacpp.study import plotting
from gacpp.study.plotting import NOMINAL_COLUMNS, PlotProcess, adapting, plot_columns, plot_run

HALF = [f"plant.{q}_{ph}_factor=0.5" for ph in ("stance", "swing") for q in ("J", "B")]


@pytest.fixture(scope="module")
def fixed_run():
    return simulate_inprocess(make_setup("gacpp", "walkon", 6.0, ["plant.seed=1"]))


@pytest.fixture(scope="module")
def adaptive_run():
    """The half wearer with the adaptation on: the swing model moves from its first checks on."""
    return simulate_inprocess(make_setup("gacpp", "walkon", 3.0, [*HALF, "plant.seed=1", "controller.adapt=true"]))


def _figure(monkeypatch, data, summary, path):
    """plot_run's figure (kept, then saved as plot_run saves it)."""
    figures = []
    save = plotting.save_figure

    def keep(fig, where, **kw):
        figures.append(fig)
        return save(fig, where, **kw)

    monkeypatch.setattr(plotting, "save_figure", keep)
    assert plot_run(data, summary, path) == path
    return figures[0]


def _png_size(path) -> tuple[int, int]:
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", head[16:24])


def test_the_tracking_error_has_a_panel_in_degrees(monkeypatch, tmp_path, fixed_run):
    """Four panels without adaptation; the second is theta_ref - theta in degrees, drawn as its
    envelope (the line's extremes are the error's), on an axis of its own (its range is a small
    fraction of the angle's)."""
    data = fixed_run.data
    assert not adapting(data) and not set(NOMINAL_COLUMNS) & set(plot_columns(data))
    fig = _figure(monkeypatch, data, fixed_run.summary, tmp_path / "plot.png")
    labels = [ax.get_ylabel() for ax in fig.axes]
    assert labels == ["knee angle [deg]", "tracking error [deg]", "torque [N m]", "d_hat [N m]"]
    error = np.degrees(data["theta_ref"] - data["theta"])
    y = fig.axes[1].get_lines()[0].get_ydata()
    assert y.max() == pytest.approx(error.max(), rel=1e-12) and y.min() == pytest.approx(error.min(), rel=1e-12)
    assert len(y) < len(error)  # thinned
    angle = fig.axes[0].get_ylim()
    assert np.ptp(error) < 0.1 * (angle[1] - angle[0])
    assert _png_size(tmp_path / "plot.png")[0] > 500


def test_with_the_adaptation_on_the_models_in_use_face_the_plants(monkeypatch, tmp_path, adaptive_run):
    """Two more panels, J and B on log axes: each phase's model in use as a step line through its
    change points (ending at the run's last model) and the plant's true value over each segment of
    the phase (a collection of segments at the value of the segment's last row)."""
    data = adaptive_run.data
    assert adapting(data) and {"J", "B", *NOMINAL_COLUMNS} <= set(plot_columns(data))
    fig = _figure(monkeypatch, data, adaptive_run.summary, tmp_path / "plot.png")
    labels = [ax.get_ylabel() for ax in fig.axes]
    assert labels == ["knee angle [deg]", "tracking error [deg]", "torque [N m]", "d_hat [N m]", "J [kg m^2]",
                      "B [N m s/rad]"]
    stance = data["stance"] > 0.5
    for ax, q in zip(fig.axes[4:], ("J", "B")):
        assert ax.get_yscale() == "log"
        lines = {line.get_label(): line for line in ax.get_lines()}
        for ph in ("stance", "swing"):
            hat = data[f"{q}_{ph}_hat"]
            y = lines[f"{ph}, in use"].get_ydata()
            assert y[-1] == hat[-1] and set(np.unique(y)) == set(np.unique(hat))
        true = [c for c in ax.collections if isinstance(c, LineCollection)]
        assert len(true) == 2
        values = sorted(seg[0][1] for c in true for seg in c.get_segments())
        ends = np.flatnonzero(np.diff(stance.astype(int))).tolist() + [len(stance) - 1]
        assert values == pytest.approx(sorted(data[q][i] for i in ends), rel=1e-12)
    assert len(np.unique(data["B_swing_hat"])) > 3  # the swing model moved
    small = _png_size(tmp_path / "plot.png")
    plot_run(adaptive_run.data, adaptive_run.summary, tmp_path / "plain.png")
    assert small == _png_size(tmp_path / "plain.png")


def test_the_plot_process_draws_the_model_panels(tmp_path, fixed_run, adaptive_run):
    """The child process gets the models' columns (and the plant's J and B) only when they
    changed, and draws the taller figure then."""
    sizes = {}
    for name, run in (("fixed", fixed_run), ("adaptive", adaptive_run)):
        proc = PlotProcess()
        proc.submit(run.data, run.summary, tmp_path / f"{name}.png")
        assert proc.result() == tmp_path / f"{name}.png"
        proc.cancel()
        sizes[name] = _png_size(tmp_path / f"{name}.png")
    assert sizes["adaptive"][0] == sizes["fixed"][0] and sizes["adaptive"][1] > 1.3 * sizes["fixed"][1]


@pytest.mark.integration
def test_the_c_fmus_output_what_the_model_panels_draw(project_fmus):
    """GacppControllerC outputs the models in use and ExoKneePlantC its J and B: an FMU run with
    the adaptation on has every column the panels need."""
    fmus = {"controller": project_fmus["GacppControllerC"], "plant": project_fmus["ExoKneePlantC"],
            "pattern": project_fmus["GaitPatternC"]}
    res = run_cosimulation(mode="gacpp", scenario="walkon", duration=3.0, fmus=fmus, build_dir=project_fmus["dir"],
                           sets=[*HALF, "plant.seed=1", "controller.adapt=true"])
    assert adapting(res.data) and {"J", "B", *NOMINAL_COLUMNS} <= set(plot_columns(res.data))
