"""Suite-wide settings.

One torch thread per test process: tests check behaviour, never speed, and on a 2-core machine a
second intra-op thread competing with another process spins instead of working (a MobileNet step
was measured at 0.11 s with one thread and 2-5 s with two on a loaded machine).
"""

import torch

torch.set_num_threads(1)
