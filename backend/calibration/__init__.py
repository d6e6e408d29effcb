"""3-D gaze calibration (paper 000): trajectory, collection, lag, GP model, baseline, scoring.

Modules (import from them; this package keeps imports light):

* ``trajectory``: ``calibration_trajectory``, ``validation_points``, ``validation_plan``;
* ``collection``: ``CalibrationCollector`` (incremental), ``collect_points`` (arrays);
* ``sync``: ``estimate_lag``, ``estimate_column_lags``;
* ``gp``: exact GP regression (Matérn ARD, marginal likelihood, L-BFGS) and its
  low-rank live form;
* ``geometry`` / ``features`` / ``drift`` / ``robust``: the physics the model is built on;
* ``baseline``: ``PolynomialCalibration``;
* ``model``: ``CalibrationModel``, ``fit_calibration``, ``fit_points``, ``load_model``;
* ``evaluation``: ``evaluate_split``, ``evaluate_fixations``;
* ``pipeline``: the console's fit-and-score step; ``report_plots``: its PNGs;
* ``cli``: ``vergence calibration fit|predict``; ``csvio``: their files.
"""
