"""pimax: predictive-information maximisation in many MJX robot chains at once."""

import time as _time

__version__ = "0.1.0"
IMPORTED_AT = _time.perf_counter()  # when pimax was first imported: a run's timing counts its imports from here
