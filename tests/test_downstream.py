"""The downstream flag of a sensing diagnosis is the node's: the combined rotation of the
three planes, checked against the node's own per-sample pipeline on the same impact."""

from types import SimpleNamespace

import numpy as np

from brain_motion_node.core.estimation import EstimatorConfig
from brain_motion_node.core.pipeline import Pipeline, PipelineConfig
from brain_motion_node.identification.downstream import _combined_peaks
from brain_motion_node.model import load_params

G = 9.80665


def _impact(axis: int, peak_rad_s: float, fs=1000.0, n=400):
    """An ideal skull rotation about one head axis (half-sine rate pulse of 30 ms), at rest
    upright before (specific force +g along z), as six channels (N, 6)."""
    t = np.arange(n) / fs
    w = np.where((t >= 0.1) & (t < 0.13), peak_rad_s * np.sin(np.pi * (t - 0.1) / 0.03), 0.0)
    ch = np.zeros((n, 6))
    ch[:, axis] = w
    ch[:, 5] = G
    return t, ch


def _node_combined(t, ch) -> float:
    """The node's per-sample pipeline fed the same samples as a perfect IMU at the CG."""
    pipe = Pipeline(PipelineConfig())
    best = 0.0
    for k in range(t.size):
        _, risks = pipe.process(int(1e9 + t[k] * 1e9), "head", tuple(ch[k, :3]), tuple(ch[k, 3:]),
                                None, None)
        for r in risks or ():
            best = max(best, r.peak_theta_combined)
    for r in pipe.finish()[1] or ():
        best = max(best, r.peak_theta_combined)
    return best


def test_a_coronal_impact_is_flagged_downstream_as_the_node_flags_it():
    params = load_params("default")
    cfg = EstimatorConfig()
    for axis in (1, 0, 2):  # sagittal, coronal, axial
        t, ch = _impact(axis, 35.0)
        g = SimpleNamespace(dt_s=t[1] - t[0], names=["i"], n=np.array([t.size]))
        comb = _combined_peaks(g, ch[None], cfg, params)[0]
        node = _node_combined(t, ch)
        assert comb > 0.15, (axis, comb)  # a sagittal-only peak would be ~0 for axes x and z
        # the same planes and weights as the node; the inputs differ only by the smoother
        # (RTS here, the node's causal filter) and the gravity handling
        assert abs(comb - node) < 0.03 * node, (axis, comb, node)
