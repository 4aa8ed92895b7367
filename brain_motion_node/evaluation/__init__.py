"""Offline tools over bags: ``evaluate`` (the node's per-sample code without DDS),
``report`` (markdown reports with PNG figures) and ``synth`` (simulated impact bags).
Beside them: ``model/`` (the brain model), ``identification/`` (fit, diagnose) and
``importers/`` (measured data to contract bags).
"""
