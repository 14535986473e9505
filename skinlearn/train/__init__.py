"""Learn the degree of curvature from PWM and raw skin strain with an LSTM (issue 6).

``config`` (every option and its default) → ``data`` (blocks, normalisation, batches) →
``model`` (dropout → LSTM → linear, with a deployment-style ``step``) → ``score``
(full-sequence and step-by-step predictions, RMSE in degrees) → ``baselines`` (the two
scikit-learn references) → ``loop`` (one model: Adam, α validation, early stopping, best kept
apart from last) → ``artifacts`` (``models/NAME/`` on disk) → ``evaluate`` (a saved model on a
dataset) and ``sweep`` (one model per hidden size, the baselines, the choice, saved). Each
module imports only modules listed before it: no import cycle. See ``docs/training.md``.
"""

from __future__ import annotations


class TrainError(ValueError):
    """Training or evaluation cannot proceed with these inputs; the message says why."""
