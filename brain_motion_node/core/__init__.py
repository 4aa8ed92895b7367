"""The per-sample core: what the live node and ``brain-motion evaluate`` both run.

``pipeline`` (one sample in, states and risk events out) built from ``estimation`` (the
Kalman filter of the skull's rotation, CG transfer, saturation), ``impacts`` (segmentation),
``risk`` (BrIC, DAMAGE, HIC15, the theta flag), ``uncertainty`` (theta variance) and
``kernels`` (the hottest arithmetic, compiled by Cython at set-up with the same numbers).
No rclpy here.
"""
