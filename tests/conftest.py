"""Shared pytest set-up: one compute thread per process (the machine is shared) and no hypothesis deadlines."""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import torch  # noqa: E402
from hypothesis import settings  # noqa: E402

torch.set_num_threads(1)

# A loaded 2-core machine makes wall-clock deadlines flaky; examples stay bounded by max_examples.
settings.register_profile("domino", deadline=None)
settings.load_profile("domino")
