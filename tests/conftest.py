"""Session-wide test setup: one JAX persistent compilation cache per test session.

Several tests compile the same program in subprocesses (a run, its kill, its resume; the same
grid on one and on four fake devices). A cache in a fresh temporary folder, inherited by the
subprocesses through the environment, lets the later ones load what the first compiled.
Nothing outlives the session, so a test never sees an executable from another code version.
"""

import os
import tempfile

os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", tempfile.mkdtemp(prefix="pimax-test-jax-cache-"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "1")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")
