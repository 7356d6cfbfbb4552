"""Parameter estimation, thesis ch. 7.2 (eqs. 7.59-7.91).

* :mod:`~hydraulic_ftc.estimation.filters`: the 3rd-order Butterworth state-variable filter
  bank (7.73)-(7.76) that gives filtered signals and their exact filtered derivatives;
* :mod:`~hydraulic_ftc.estimation.rls`: the compiled recursive-least-squares step with
  normalisation, forgetting, covariance resetting, projection and rate limits (7.84)-(7.91),
  and the information-weighted fusion of the shared θ5.

The regressors themselves (7.77)-(7.79) are formed by the controller code that calls these.
"""
