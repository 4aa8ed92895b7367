"""The evaluation report's figures: drawn by the worker from the states in memory, an
overview per bag, the flagged impacts by default and every impact on request."""

import json

import numpy as np

from brain_motion_node.evaluation.evaluate import evaluate
from brain_motion_node.core.pipeline import PipelineConfig
from brain_motion_node.evaluation.report import envelope

from rosenv import REPO


def test_envelope_keeps_every_peak():
    t = np.arange(200_000) * 2.5e-4
    y = np.sin(t)
    y[123_457] = 50.0     # a one-sample spike
    y[7] = -40.0
    t2, (y2,) = envelope(t, [y], 3000)
    assert len(t2) == len(y2) == 3000
    assert y2.max() == 50.0 and y2.min() == -40.0
    assert np.all(np.diff(t2) >= 0)
    t3, (y3,) = envelope(t[:100], [y[:100]], 3000)  # short: unchanged
    assert np.array_equal(y3, y[:100])


def test_flagged_impacts_by_default_all_on_request(tmp_path):
    demo = str(REPO / "bags" / "demo.mcap")
    s = evaluate(demo, str(tmp_path / "d"), PipelineConfig(), resume=False)
    b = s["bags"][0]
    flagged = {str(i["impact_id"]) for i in b["impacts"] if i["at_risk"]}
    assert flagged and len(flagged) < len(b["impacts"]), "demo should have flagged and unflagged impacts"
    assert set(b["figures"]["impacts"]) == flagged
    assert (tmp_path / "d" / "figures" / "demo_overview.png").stat().st_size > 10_000
    report = (tmp_path / "d" / "report.md").read_text()
    assert "demo_overview.png" in report and "--plot-impacts all" in report
    a = evaluate(demo, str(tmp_path / "a"), PipelineConfig(), resume=False, plot_impacts="all")
    figs = a["bags"][0]["figures"]["impacts"]
    assert set(figs) == {str(i["impact_id"]) for i in b["impacts"]}
    for png in figs.values():
        assert (tmp_path / "a" / "figures" / png.rsplit("/", 1)[-1]).stat().st_size > 10_000
    # evaluated without a report, then resumed with one: the figures are drawn then
    evaluate(demo, str(tmp_path / "r"), PipelineConfig(), report=False)
    r = evaluate(demo, str(tmp_path / "r"), PipelineConfig(), plot_impacts="all")
    assert r["skipped_already_evaluated"] == 1
    text = (tmp_path / "r" / "report.md").read_text()
    for k in figs:
        assert f"demo_impact{k}.png" in text and (tmp_path / "r" / "figures" / f"demo_impact{k}.png").exists()
    assert json.loads((tmp_path / "d" / "summary.json").read_text())["plot_impacts"] == "flagged"


def _pngs(d):
    return {p.name: p.read_bytes() for p in sorted((d / "figures").glob("*.png"))}


def test_the_figure_worker_draws_what_the_evaluating_process_draws(tmp_path, monkeypatch):
    # the figures and report.md drawn in the second process (figure_worker.py) are the
    # files the evaluating process draws itself; a worker that dies (killed at once) or
    # cannot start leaves nothing undrawn
    from brain_motion_node.evaluation import figure_worker

    demo = str(REPO / "bags" / "demo.mcap")
    started = []
    real_start = figure_worker.FigureWorker.start

    kinds = []

    def start():
        w = real_start()
        started.append(w)
        kinds.append(type(w._proc).__name__)
        return w

    monkeypatch.setattr(figure_worker.FigureWorker, "start", classmethod(lambda cls: start()))
    s_w = evaluate(demo, str(tmp_path / "w"), PipelineConfig(), resume=False, plot_impacts="all")
    assert started and started[0]._proc is None  # closed at the end
    monkeypatch.setattr(figure_worker.FigureWorker, "start",
                        classmethod(lambda cls: figure_worker.FigureWorker(None)))
    s_i = evaluate(demo, str(tmp_path / "i"), PipelineConfig(), resume=False, plot_impacts="all")

    def killed(cls):
        w = real_start()
        w._proc.kill()
        w._proc.wait()
        return w

    monkeypatch.setattr(figure_worker.FigureWorker, "start", classmethod(killed))
    s_k = evaluate(demo, str(tmp_path / "k"), PipelineConfig(), resume=False, plot_impacts="all")
    # the worker in a second interpreter (python -P -m), where it cannot be forked
    monkeypatch.setattr(figure_worker, "_fork_worker", lambda: None)
    monkeypatch.setattr(figure_worker.FigureWorker, "start", classmethod(lambda cls: start()))
    s_x = evaluate(demo, str(tmp_path / "x"), PipelineConfig(), resume=False, plot_impacts="all")
    assert kinds == ["_Forked", "Popen"]  # forked by default; the fallback ran
    pw, pi, pk, px = (_pngs(tmp_path / d) for d in "wikx")
    assert len(pw) == len(s_w["bags"][0]["impacts"]) + 2  # impacts, overview, distributions
    assert pw == pi == pk == px
    rw = (tmp_path / "w" / "report.md").read_text()
    assert all(rw == (tmp_path / d / "report.md").read_text() for d in "ikx")
    rel = lambda s, d: {k: v.replace(str(tmp_path / d), "") for k, v in s["bags"][0]["figures"]["impacts"].items()}  # noqa: E731
    assert rel(s_w, "w") == rel(s_i, "i") == rel(s_k, "k") == rel(s_x, "x")


def test_a_distributions_figure_drawn_ahead_is_used_only_for_its_own_impacts(tmp_path):
    # figure_worker draws the distributions figure of a single-bag run beside the bag's
    # figures; the report keeps it only if it was drawn from exactly the summary's values
    from brain_motion_node.evaluation import report

    demo = str(REPO / "bags" / "demo.mcap")
    s = evaluate(demo, str(tmp_path / "d"), PipelineConfig(), resume=False)
    png = tmp_path / "d" / "figures" / "distributions.png"
    thr = float(s["parameters"]["theta_threshold_rad"])
    key = report.distributions_key(s["impacts"], png, thr)
    png.unlink()
    report.write_evaluation_report(s, tmp_path / "d", distributions_drawn=key)
    assert not png.exists()  # taken as drawn: not drawn again
    other = report.distributions_key(s["impacts"][:-1], png, thr)
    report.write_evaluation_report(s, tmp_path / "d", distributions_drawn=other)
    assert png.stat().st_size > 10_000  # another bag's values: drawn for these
