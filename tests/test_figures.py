"""Every figure command writes non-empty PNGs whose axes are labelled with units, with a
legend wherever an axes shows more than one curve and a title on every panel (or on the
figure). Checked on the matplotlib objects the commands draw, not on pixels."""

import re

import numpy as np
import pytest

import mpc_share._forked as _forked
import mpc_share.plotting as plotting
from mpc_share.cli import main

PNG = b"\x89PNG\r\n\x1a\n"
UNIT = re.compile(r"\(.+\)")  # "speed (km/h)", "lag (s)", "autocorrelation (–)"


@pytest.fixture
def figures(monkeypatch):
    """The Figure objects drawn while the test runs (every PNG goes through figure_png)."""
    drawn = []
    original = plotting.figure_png

    def recording(figure, *args, **kwargs):
        drawn.append(figure)
        return original(figure, *args, **kwargs)

    monkeypatch.setattr(plotting, "figure_png", recording)
    # Figures drawn in a forked child would not reach this list: draw them all here.
    monkeypatch.setattr(_forked, "can_fork", lambda: False)
    return drawn


def _data_lines(ax):
    """Curves that carry data (more than the two points of an axhline/axvline)."""
    return [line for line in ax.get_lines() if len(np.atleast_1d(line.get_xdata())) > 2]


def _has_title(ax) -> bool:
    return any(ax.get_title(loc=loc) for loc in ("center", "left", "right"))


def assert_labelled(figure) -> None:
    """Units on every axis label, legends where needed, titles on panels or the figure."""
    axes = [ax for ax in figure.axes if ax.get_label() != "<colorbar>"]
    assert axes, "a figure without axes"
    suptitle = figure._suptitle.get_text() if figure._suptitle is not None else ""
    figure_legend = bool(figure.legends)
    for ax in axes:
        where = f"axes {ax.get_title() or ax.get_ylabel()!r}"
        assert UNIT.search(ax.get_ylabel()), f"{where}: y label {ax.get_ylabel()!r} has no unit"
        xlabels = [other.get_xlabel() for other in ax.get_shared_x_axes().get_siblings(ax)]
        assert any(UNIT.search(label) for label in xlabels), f"{where}: x label without unit"
        assert _has_title(ax) or suptitle, f"{where}: neither the panel nor the figure titled"
        curves = _data_lines(ax) + [c for c in ax.collections if c.get_label()[:1] != "_"]
        if len(curves) > 1:
            assert ax.get_legend() is not None or figure_legend, f"{where}: no legend"


def assert_pngs(paths) -> None:
    for path in paths:
        data = path.read_bytes()
        assert data[:8] == PNG and len(data) > 10_000, path


def test_analyze_plots(tmp_path, figures, capsys):
    code = main(["analyze", "--driver", "paper:S1", "--speed", "20", "--plots",
                 str(tmp_path / "an")])
    assert code == 0, capsys.readouterr().err
    assert sorted(p.name for p in (tmp_path / "an").iterdir()) == [
        "analyze_bend.png", "analyze_bode.png", "analyze_poles.png"]
    assert_pngs((tmp_path / "an").iterdir())
    assert len(figures) == 3
    for figure in figures:
        assert_labelled(figure)
    bode = figures[0]
    legends = " ".join(t.get_text() for ax in bode.axes if ax.get_legend()
                       for t in ax.get_legend().get_texts())
    assert "gain margin" in legends and "phase margin" in legends


def test_analyze_bend_response_against_an_independent_integrator(figures, tmp_path):
    """The bend-entry figure: its steady-state lines are the reference steady state in a
    200 m left bend at 18 m/s, and its curves match scipy's lsim of the same linear loop."""
    from scipy.signal import lsim

    from mpc_share.dynamics import linearize
    from mpc_share.params import load_driver, load_vehicle

    assert main(["analyze", "--speed", "18", "--plots", str(tmp_path), "-q"]) == 0
    bend = figures[2]
    steady = [[line.get_ydata()[0] for line in ax.get_lines() if line.get_linestyle() == "--"][0]
              for ax in bend.axes]
    np.testing.assert_allclose(steady, [0.1047, 0.2371, 2.0434], atol=1e-4)
    model = linearize(load_vehicle(), load_driver("paper:default"), 18.0)
    t = _data_lines(bend.axes[0])[0].get_xdata()
    u = np.zeros((t.size, 3))
    u[:, model.inputs.index("rho")] = 1 / 200
    _, y, x = lsim((model.A, model.B, model.C, model.D), u, t)
    drawn = [_data_lines(ax)[0].get_ydata() for ax in bend.axes]
    np.testing.assert_allclose(drawn[0], y[:, model.outputs.index("y_cg")], atol=1e-6)
    np.testing.assert_allclose(drawn[1], x[:, model.states.index("delta")], atol=1e-6)
    np.testing.assert_allclose(drawn[2], x[:, model.states.index("gamma_d")], atol=1e-5)


def test_simulate_plot(tmp_path, figures, capsys):
    target = tmp_path / "run.png"
    code = main(["simulate", "--track", "distraction", "--driver", "paper:S4", "--duration",
                 "16", "--distraction", "10:3", "--gust", "4:1:-1500", "--plot", str(target),
                 "-q"])
    assert code == 0
    assert capsys.readouterr() == ("", "")  # -q: nothing but errors
    assert_pngs([target])
    (figure,) = figures
    assert_labelled(figure)
    labels = [t.get_text() for legend in figure.legends for t in legend.get_texts()]
    assert any("lane margin" in text for text in labels)
    assert any("distraction" in text for text in labels)
    assert any("gust 1500 N to the right" in text for text in labels)
    assert any("curvature" in ax.get_ylabel() for ax in figure.axes)
    # At the scale of the whole track the lane edges coincide: an inset shows them apart,
    # around the largest offset, the lane at least a tenth of its side.
    from mpc_share.road import load_track

    main_map = next(ax for ax in figure.axes if ax.get_title().startswith("track and path"))
    (inset,) = main_map.child_axes
    assert inset.get_title().startswith("|y_cg| = ")
    assert UNIT.search(inset.get_xlabel()) and UNIT.search(inset.get_ylabel())
    lane = load_track("distraction").lane_width
    (x0, x1), (y0, y1) = inset.get_xlim(), inset.get_ylim()
    assert lane / (x1 - x0) >= 0.08 and lane / (y1 - y0) >= 0.08
    assert len(_data_lines(inset)) >= 3  # two edges and the path
    (mx0, mx1) = main_map.get_xlim()
    assert lane / (mx1 - mx0) < 0.02  # where the edges alone could not be told apart


def test_residual_legend_covers_no_panel(figures):
    lags = np.linspace(-5.0, 5.0, 201)
    auto = {o: (lags, np.exp(-3 * np.abs(lags))) for o in ("gamma_d", "delta_sw")}
    cross = {o: {n: (lags, 0.05 * np.sin(k * lags))
                 for k, n in enumerate(("theta_near", "theta_far", "gamma_s", "v"), 1)}
             for o in auto}
    figure = plotting.residual_figure(auto, cross, 0.03)
    plotting.figure_png(figure)
    assert_labelled(figure)
    assert all(ax.get_legend() is None for ax in figure.axes)
    (legend,) = figure.legends
    renderer = figure.canvas.get_renderer()
    box = legend.get_window_extent(renderer)
    for ax in figure.axes:
        assert not box.overlaps(ax.get_window_extent(renderer)), ax.get_title()
    assert [t.get_text() for t in legend.get_texts()] == ["theta_near", "theta_far",
                                                          "gamma_s", "v"]


def test_identification_figures_share_the_resolution_of_the_others():
    import inspect

    from mpc_share.identification import _report

    source = inspect.getsource(_report)
    assert "FIGURE_DPI" in source and ", 80)" not in source
    assert plotting.FIGURE_DPI == 130


def test_online_parameters_error_of_a_zero_true_value_is_in_its_unit(figures):
    from mpc_share.params import load_driver
    from mpc_share.plotting_adaptive import online_parameters_figure

    truth, prior = load_driver("paper:S4"), load_driver("paper:default")
    assert truth.tau_p == 0 and prior.tau_p > 0
    t = np.arange(0.0, 10.0, 0.5)
    log = {"t": t} | {f"param_{name}": np.full(t.size, getattr(prior, name))
                      for name in truth.names()}
    figure = online_parameters_figure(log, truth, prior)
    by_label = {ax.get_ylabel(): ax for ax in figure.axes}
    tau = by_label["tau_p error (s)"]
    # The prior's error in seconds (not in % of a typical size), the band in seconds.
    (prior_line,) = [line for line in tau.get_lines() if line.get_linestyle() == "--"]
    assert prior_line.get_ydata()[0] == pytest.approx(prior.tau_p)
    assert any("true value 0" in text.get_text() for text in tau.texts)
    kp = by_label["Kp error (%)"]
    (kp_prior,) = [line for line in kp.get_lines() if line.get_linestyle() == "--"]
    assert kp_prior.get_ydata()[0] == pytest.approx(100 * (prior.Kp - truth.Kp) / truth.Kp)
    labels = [t.get_text() for t in figure.legends[0].get_texts()]
    assert any("of the true value (of the typical size where it is 0)" in t for t in labels)


def test_simulate_plot_refuses_a_bad_extension(tmp_path, capsys):
    code = main(["simulate", "--duration", "2", "--plot", str(tmp_path / "run.jpg")])
    assert code == 2 and "--plot" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_compare_plots_on_a_time_axis(tmp_path, figures, capsys):
    code = main(["compare", "--scenarios", "distraction-arc", "--modes", "none,mpc-partner",
                 "--plots", str(tmp_path), "-q"])
    assert code == 0
    assert capsys.readouterr() == ("", "")
    assert_pngs([tmp_path / "distraction-arc.png"])
    (figure,) = figures
    assert_labelled(figure)
    assert figure.axes[-1].get_xlabel() == "time t (s)"
    # The distraction (10 s to 13 s) is shaded where it happened on that axis.
    spans = [p for p in figure.axes[0].patches if p.get_width() > 0]
    assert any(p.get_x() == pytest.approx(10.0) and p.get_width() == pytest.approx(3.0)
               for p in spans)
    assert len(figure.legends) == 1


def test_timing_histogram_is_a_density_with_its_context(tmp_path, figures):
    from mpc_share.experiments import save_histogram

    rng = np.random.default_rng(1)
    # Three C steps far below the others (a timer's tick): the axis must not reach them.
    c_steps = np.concatenate([rng.lognormal(3.6, 0.4, 3000), [0.03, 0.03, 0.04]])
    samples = {"python": rng.lognormal(5.2, 0.3, 3000), "c": c_steps,
               "peer": rng.lognormal(8.0, 0.2, 300)}
    report = {"cores": 1, "horizon": 50, "peer": {"every": 10}, "peer_ipopt": {"every": 10},
              "cpu": "Some CPU 3000", "load_average": {"start": [1.5, 1.0, 1.0],
                                                       "end": [2.5, 1.2, 1.0],
                                                       "online_cpus": 2},
              "settings": {"scheduling": "SCHED_OTHER"},
              "run": {"mode": "partner", "track": "meander", "speed_mps": 60 / 3.6}}
    save_histogram(samples, tmp_path / "h.png", report)
    assert_pngs([tmp_path / "h.png"])
    (figure,) = figures
    assert_labelled(figure)
    ax = figure.axes[0]
    title = ax.get_title()
    assert "1 pinned core" in title and "SCHED_OTHER" in title
    # N is the horizon in the title; the legend counts samples as n.
    assert "horizon N = 50" in title and "Some CPU 3000" in title
    assert "load average 1.5 at the start, 2.5 at the end" in title
    texts = [t.get_text() for t in ax.get_legend().get_texts()]
    assert any("n = 300, every 10th step" in t for t in texts)
    assert not any("N = " in t for t in texts)
    # The axis starts near the bulk of the samples, not at the outliers, and says so.
    assert ax.get_xlim()[0] > 5.0 and any("3 below" in t for t in texts)
    lo, hi = ax.get_xlim()
    assert hi >= 1.3e4  # the peer's samples reach the 10 ms deadline: it is drawn
    data = np.concatenate(list(samples.values()))
    inside = data[(data >= lo) & (data <= hi)]
    assert np.log10(inside.max() / inside.min()) > 0.7 * np.log10(hi / lo)
    # Densities over log10(time): each integrates to 1 whatever its sample count.
    steps = [p for p in ax.patches if hasattr(p, "get_data")]  # the StepPatch of each
    assert len(steps) == 3
    for patch in steps:
        density, edges, _ = patch.get_data()
        assert float(np.sum(density * np.diff(np.log10(edges)))) == pytest.approx(1.0, rel=1e-9)


def test_timing_axis_is_not_stretched_to_a_deadline_no_sample_nears(figures):
    qp_us = np.random.default_rng(2).lognormal(3.5, 0.5, 1500)  # 10–200 µs
    figure = plotting.timing_histogram({"solve": qp_us}, title="QP solve time",
                                       what="time per solve call")
    ax = figure.axes[0]
    lo, hi = ax.get_xlim()
    assert ax.get_title() == "QP solve time" and "solve call" in ax.get_xlabel()
    assert np.log10(qp_us.max() / qp_us.min()) > 0.7 * np.log10(hi / lo)
    assert hi < 1000.0  # neither deadline line stretches the axis: both are named
    notes = [t.get_text() for t in ax.texts]
    assert notes == ["no step near the 1, 10 ms deadlines →"]
    # With a sample close to 1 ms, that deadline is drawn, and the 10 ms one named.
    figure = plotting.timing_histogram({"solve": np.append(qp_us, 800.0)})
    notes = [t.get_text() for t in figure.axes[0].texts]
    assert " 1 ms" in notes and "no step near the 10 ms deadline →" in notes
    assert 1000.0 < figure.axes[0].get_xlim()[1] < 3000.0


@pytest.mark.slow
def test_demo_figures(tmp_path, figures, capsys):
    code = main(["demo", "--no-export", "--out-dir", str(tmp_path)])
    assert code == 0
    err = capsys.readouterr().err
    assert "[4/4]" in err and " s  done (total" in err
    for name in ("figure4_human_vs_model.png", "mpc_timing.png", "demo_distraction.png",
                 "identification_fit.png", "identification_residuals.png"):
        assert_pngs([tmp_path / name])
    for figure in figures:
        assert_labelled(figure)
    fig4 = next(f for f in figures if any(ax.get_title().startswith("A:") for ax in f.axes))
    titles = [ax.get_title() or ax.get_title(loc="left") for ax in fig4.axes]
    assert [t[:2] for t in titles[:3]] == ["A:", "B:", "C:"]
    # Speed is drawn once, as the input both were given, not as a human/model overlay.
    speed_axes = [ax for ax in fig4.axes if "speed" in ax.get_ylabel()]
    assert len(speed_axes) == 1 and len(_data_lines(speed_axes[0])) == 1
    assert "given to the model" in speed_axes[0].get_title(loc="left")


def test_warm_up_leaves_the_global_style_alone(figures):
    import matplotlib

    before = dict(matplotlib.rcParams)
    plotting.warm_up()
    assert dict(matplotlib.rcParams) == before  # the style applies only inside
    assert figures == []  # nothing of it reaches the callers' figures
