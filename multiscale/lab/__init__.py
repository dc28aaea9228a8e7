"""Laboratory tests: read drained triaxial data, calibrate, extract dilatancy, predict (paper section 5.1).

* :mod:`.data`       reader (compression-positive percent files -> tension-positive SI);
* :mod:`.calibrate`  E, nu and the critical-state friction from one test (``multiscale lab-calibrate``);
* :mod:`.dilatancy`  each test's dilatancy from its own volumetric strain (beta for DP, psi for MN);
* :mod:`.laws`       stress-dilatancy laws for MN (eq. 2.14, fitted slope, Rowe, state-dependent) and
  their calibration on one test (docs/lab.md);
* :mod:`.predict`    prediction of a test with calibrated constants (``multiscale lab-predict``);
* :mod:`.scenario`   scenario kind ``lab_prediction`` (the ``make demo`` default).
"""
