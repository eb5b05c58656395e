"""``steer-experiments``: the thesis reproduction and the accuracy studies behind ``report/``.

``steer_experiments.experiments`` -- the command and the report;
``steer_experiments.accuracy`` -- the Monte Carlo of both methods against
remnant and gusts and the Cramer-Rao bound of a drive (also used by
``bench/``); ``steer_experiments.sensitivity`` -- Sobol indices (thesis
section 3-3).
"""

__all__ = []
