"""The LiAISON estimator as a pipeline of stages, read top to bottom:

    settings.py   FilterConfig: what the stages need from a scenario
    bank.py       the MMAE bank of UKFs (or EKFs): steps, zonal and rotating, kernel and NumPy;
                  Bayes weights, fusion, Psi(t) refinement, the stop rule
    handover.py   when the bank gives way, and how the augmented filter starts
                  (the bank's weights, a batch fit, a re-run from t0)
    augmented.py  the augmented filter's stage over [x, J] to the end of the series
    gaussian.py   one Gaussian of it: coordinates (elements or Cartesian) and one step
    mixture.py    the Gaussian sum it becomes at a pass too curved for one Gaussian
    checks.py     batch fits of (x0, J), the pass check and the bank check on them
    smoother.py   the ground stage: the batch fit over the whole pass and its chi-square test
    results.py    what they take and give: Series, History, StageResult, EstimateResult
    pipeline.py   estimate(): the stages in order

The numerical parts they use are modules of their own: :mod:`liaison.ukf`, :mod:`liaison.ekf`,
:mod:`liaison.mmae`, :mod:`liaison.augmented` (the augmented UKF's math),
:mod:`liaison.smoother` (batch least squares) and :mod:`liaison.variational`. See
docs/pipeline.md for the picture, what each stage takes and gives, and where its tests are.
"""

from liaison.errors import Cancelled, DivergenceError
from liaison.estimator.bank import rotating_bank_step, rotating_bank_step_numpy
from liaison.estimator.pipeline import estimate
from liaison.estimator.results import EstimateResult, Series, StageResult
from liaison.estimator.settings import FilterConfig

__all__ = ["estimate", "FilterConfig", "EstimateResult", "StageResult", "Series", "Cancelled", "DivergenceError",
           "rotating_bank_step", "rotating_bank_step_numpy"]
