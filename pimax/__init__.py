"""pimax: predictive-information maximisation in many MJX robot chains at once."""

__version__ = "0.1.0"
