"""Flutter-onset monitoring, ROS-free: estimators, warning logic, settings and the pipeline that runs them.

* :mod:`.model_estimator` — the reference paper's method (eigen-analysis of the model at the measured lambda);
* :mod:`.data_estimator` / :mod:`.identification` — modes from the measured states (streaming DMD);
* :mod:`.ssi` — output-only: modes and the orientation angle from sensor channels (streaming SSI-cov, SEREP);
* :mod:`.warnings` — OK / WARN / ERROR with hysteresis, and the combination of estimators;
* :mod:`.settings` — the monitor's settings (defaults, bounds, units);
* :mod:`.pipeline` — :class:`MonitorPipeline`: feeds states and flight condition to the estimators on a
  sim-time schedule; the ``monitor`` node and ``panel-flutter evaluate`` both drive it.
"""
